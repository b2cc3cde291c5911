# The pretrained outlier predictors the package ships (`pretrained:NAME`):
# `gnss-outliers run configs/pretrained.yaml` rebuilds them from the shared data (needs
# --data-dir or GNSS_OUTLIERS_DATA). Every entry trains on all nine labelled
# real drives (the eight UrbanNav Hong Kong 2021 datasets on three drives and smartLoc Berlin,
# every row with the dataset's own 3-D-map / city-model NLOS label), each drive cut by time
# (the validation block calibrates and tunes the threshold). The model cards' scores come from
# the honest protocol of `real_labels.yaml` (its out-of-distribution folds, which never train
# on a test drive; reused when it already ran in the workspace); its model parameters must be
# these. `pretrained:default` is the entry with the best mean out-of-distribution F1 there.
# They are written to <workspace>/pretrained/pretrained/ (or `stages.pretrained.out`): copy
# its folders and index.json into gnss_outliers/pretrained/ of a source checkout to ship them;
# `make rebuild-check` holds a rebuild of the default to the shipped one.
experiment: pretrained
description: pretrained predictors on every labelled real drive, with model cards
datasets: [urbannav_hk2021_tst_ublox, urbannav_hk2021_tst_xiaomi, urbannav_hk2021_tst_novatel,
           urbannav_hk2021_wp_ublox, urbannav_hk2021_wp_xiaomi, urbannav_hk2021_wp_novatel,
           urbannav_hk2021_mk_xiaomi, urbannav_hk2021_mk_novatel, smartloc_berlin_full]
seed: 0
stages:
  train:
    models: [svm, xgboost, lstm, te_lstm]
    train_sets: [urbannav_hk2021_tst_ublox+urbannav_hk2021_tst_xiaomi+urbannav_hk2021_tst_novatel+urbannav_hk2021_wp_ublox+urbannav_hk2021_wp_xiaomi+urbannav_hk2021_wp_novatel+urbannav_hk2021_mk_xiaomi+urbannav_hk2021_mk_novatel+smartloc_berlin_full]
    split: [0.7, 0.15, 0.15]
    params:
      xgboost: {n_estimators: 300, max_depth: 4, learning_rate: 0.05}
      svm: {n_components: 300}
      lstm: {window_length: 10, hidden: 32, max_epochs: 8, patience: 2}
      te_lstm: {window_length: 10, hidden: 32, d_model: 32, max_epochs: 8, patience: 2}
    register_models: false
  pretrained:
    protocol: real_labels
    default: auto
    models:
      xgboost-invariant:
        model: xgboost
        failure_modes: &common
          - "a receiver's C/N0 envelope is learnt online: the first minutes of a drive (or after a long outage) read against a cold envelope"
          - "NovAtel-grade receivers: their 3-D-map labels barely follow C/N0 (even the C/N0 rule tuned on their own labels scores F1 0.2-0.6)"
          - "phones: trained on one phone (Xiaomi Mi 8, GPS only); other phones' C/N0 and duty cycling are unseen"
          - "two cities (Hong Kong, Berlin): other street geometries are out of distribution"
      svm-invariant: {model: svm, failure_modes: *common}
      lstm-invariant: {model: lstm, failure_modes: *common}
      te-lstm-invariant: {model: te_lstm, failure_modes: *common}
  localize:
    variants: []
parallel: {backend: processes, n_jobs: 2}
