# Learned outlier predictors on the real-label datasets, in and out of distribution:
# `gnss-outliers evaluate configs/real_labels.yaml` (needs the data directory: --data-dir or
# GNSS_OUTLIERS_DATA). The eight UrbanNav Hong Kong 2021 drives (u-blox F9P, Xiaomi Mi 8,
# NovAtel at Tsim Sha Tsui, Whampoa, Mongkok) and smartLoc Berlin from its raw files (u-blox
# M8T), every row with the dataset's own 3-D-map / city-model NLOS label.
# - leave one out along receiver, place and city: train on the other groups (their time
#   blocks: train / validation / test), test on every row of the held-out group;
# - baselines in every fold: the C/N0 rule and the C/N0 + elevation rule tuned on the
#   training folds, and the C/N0 rule tuned on the held-out dataset's own labels (oracle);
# - every learned model on the paper's features and on the receiver-invariant ones;
#   XGBoost also refitted without each feature on the leave-one-receiver-out folds;
# - the in/out-of-distribution matrix: one training drive per receiver, every test set.
# About an hour on 2 cores.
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
    leave_one_out: [receiver, place, city]
    feature_sets: [paper, invariant]
    ablation_models: [xgboost]
    ablation_axes: [receiver]
    train_sets: [urbannav_hk2021_wp_ublox, urbannav_hk2021_mk_xiaomi, urbannav_hk2021_mk_novatel,
                 smartloc_berlin_full]
    test_sets: [urbannav_hk2021_tst_ublox, urbannav_hk2021_tst_xiaomi, urbannav_hk2021_tst_novatel,
                urbannav_hk2021_wp_ublox, urbannav_hk2021_wp_xiaomi, urbannav_hk2021_wp_novatel,
                urbannav_hk2021_mk_xiaomi, urbannav_hk2021_mk_novatel, smartloc_berlin_full]
    importance_repeats: 3
    importance_rows: 5000
  localize:
    variants: [gaussian]
parallel: {backend: processes, n_jobs: 2}
