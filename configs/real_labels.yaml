# Learned outlier predictors on the real-label datasets, in and out of distribution:
# `gnss-outliers evaluate configs/real_labels.yaml` (needs the data directory: --data-dir or
# GNSS_OUTLIERS_DATA). The eight UrbanNav Hong Kong 2021 datasets (u-blox F9P, Xiaomi Mi 8,
# NovAtel on one car at Tsim Sha Tsui, Whampoa, Mongkok: three drives) and smartLoc Berlin
# from its raw files (u-blox M8T), every row with the dataset's own 3-D-map / city-model NLOS
# label.
# - out of distribution along receiver, place and city (hold one value out) and per dataset
#   (`cell`: a receiver and a drive never seen); no fold trains on a dataset of a held-out
#   drive (the receivers of one car are one drive: features.splits);
# - every drive cut by time: train / validation / test, 20 s guard gaps, test last;
# - the reported figure of every fold is the pre-registered configuration below, fixed before
#   any fold runs; the other families and feature sets are shown beside it, the best per fold
#   (picked with the held-out labels) as an oracle row;
# - baselines in every fold: the C/N0 rule and the C/N0 + elevation rule tuned on the
#   training folds, the C/N0 rule tuned on the held-out dataset's own labels (oracle), and a
#   leak probe (a nearest neighbour on elevation and azimuth alone);
# - every learned model on the paper's features (one seed) and on the receiver-invariant ones
#   (three seeds); XGBoost also refitted without each feature on the receiver folds;
# - the in/out-of-distribution matrix: one training drive per receiver, every test set (a
#   sibling receiver of a training drive is scored as in distribution, on its test block).
experiment: real_labels
description: real-label datasets, leave one receiver / place / city out
datasets: [urbannav_hk2021_tst_ublox, urbannav_hk2021_tst_xiaomi, urbannav_hk2021_tst_novatel,
           urbannav_hk2021_wp_ublox, urbannav_hk2021_wp_xiaomi, urbannav_hk2021_wp_novatel,
           urbannav_hk2021_mk_xiaomi, urbannav_hk2021_mk_novatel, smartloc_berlin_full]
seed: 0
stages:
  train:
    models: [svm, xgboost, lstm, te_lstm]
    # `gnss-outliers run` trains every model on all nine drives together
    train_sets: [urbannav_hk2021_tst_ublox+urbannav_hk2021_tst_xiaomi+urbannav_hk2021_tst_novatel+urbannav_hk2021_wp_ublox+urbannav_hk2021_wp_xiaomi+urbannav_hk2021_wp_novatel+urbannav_hk2021_mk_xiaomi+urbannav_hk2021_mk_novatel+smartloc_berlin_full]
    split: [0.7, 0.15, 0.15]
    params:
      xgboost: {n_estimators: 300, max_depth: 4, learning_rate: 0.05}
      svm: {n_components: 300}
      lstm: {window_length: 10, hidden: 32, max_epochs: 8, patience: 2}
      te_lstm: {window_length: 10, hidden: 32, d_model: 32, max_epochs: 8, patience: 2}
    register_models: false
  evaluate:
    leave_one_out: [receiver, place, city, cell]
    preregistered: {model: xgboost, feature_set: invariant}
    seeds: [0, 1, 2]
    seeded_feature_sets: [invariant]
    feature_sets: [paper, invariant]
    ablation_models: [xgboost]
    ablation_axes: [receiver]
    train_sets: [urbannav_hk2021_wp_ublox, urbannav_hk2021_mk_xiaomi, urbannav_hk2021_mk_novatel,
                 smartloc_berlin_full]
    test_sets: [urbannav_hk2021_tst_ublox, urbannav_hk2021_tst_xiaomi, urbannav_hk2021_tst_novatel,
                urbannav_hk2021_wp_ublox, urbannav_hk2021_wp_xiaomi, urbannav_hk2021_wp_novatel,
                urbannav_hk2021_mk_xiaomi, urbannav_hk2021_mk_novatel, smartloc_berlin_full]
    importance_repeats: 2
    importance_rows: 4000
  localize:
    variants: [gaussian]
parallel: {backend: processes, n_jobs: 2}
