# Closed loop with models trained on real labels, out of distribution:
# `gnss-outliers run configs/real_labels_closed_loop.yaml` (needs the data directory).
# Every model trains on all the real-label drives of the other places (leave one place out:
# Tsim Sha Tsui, Whampoa, Mongkok, Berlin) and runs, online, on every receiver of the place
# it never saw, excluding or inflating the satellites it flags, on top of a base kernel
# chosen before the test: per train set, the static kernel (Gaussian or an M-estimator at any
# efficiency) with the lowest mean online error on that train set's own drives. The reported
# row is the pre-registered one (XGBoost, inflate); the best static kernel and the best
# learned row of each test drive, picked with its ground truth, are shown as oracle rows.
# learned_vs_static.md says whether learning beats the static base there.
experiment: real_labels_closed_loop
description: real-label models in the localizer, leave one place out
datasets: [urbannav_hk2021_tst_ublox, urbannav_hk2021_tst_xiaomi, urbannav_hk2021_tst_novatel,
           urbannav_hk2021_wp_ublox, urbannav_hk2021_wp_xiaomi, urbannav_hk2021_wp_novatel,
           urbannav_hk2021_mk_xiaomi, urbannav_hk2021_mk_novatel, smartloc_berlin_full]
seed: 0
stages:
  train:
    models: [xgboost, lstm]
    train_sets:
      # all but Tsim Sha Tsui
      - urbannav_hk2021_wp_ublox+urbannav_hk2021_wp_xiaomi+urbannav_hk2021_wp_novatel+urbannav_hk2021_mk_xiaomi+urbannav_hk2021_mk_novatel+smartloc_berlin_full
      # all but Whampoa
      - urbannav_hk2021_tst_ublox+urbannav_hk2021_tst_xiaomi+urbannav_hk2021_tst_novatel+urbannav_hk2021_mk_xiaomi+urbannav_hk2021_mk_novatel+smartloc_berlin_full
      # all but Mongkok
      - urbannav_hk2021_tst_ublox+urbannav_hk2021_tst_xiaomi+urbannav_hk2021_tst_novatel+urbannav_hk2021_wp_ublox+urbannav_hk2021_wp_xiaomi+urbannav_hk2021_wp_novatel+smartloc_berlin_full
      # all but Berlin
      - urbannav_hk2021_tst_ublox+urbannav_hk2021_tst_xiaomi+urbannav_hk2021_tst_novatel+urbannav_hk2021_wp_ublox+urbannav_hk2021_wp_xiaomi+urbannav_hk2021_wp_novatel+urbannav_hk2021_mk_xiaomi+urbannav_hk2021_mk_novatel
    split: [0.7, 0.15, 0.15]
    params:
      xgboost: {n_estimators: 300, max_depth: 4, learning_rate: 0.05}
      lstm: {window_length: 10, hidden: 32, max_epochs: 8, patience: 2}
      te_lstm: {window_length: 10, hidden: 32, d_model: 32, max_epochs: 8, patience: 2}
    register_models: false
  localize:
    # the static kernels the base is chosen among (and the tables' static rows): the
    # Gaussian, each M-estimator at 95 % and 80 % efficiency, the one-sided Cauchy at 80 / 50 %
    variants: [gaussian, fair_95, fair_80, cauchy_95, cauchy_80, gm_95, gm_80, welsch_95,
               welsch_80, huber_95, huber_80, tukey_95, tukey_80, lcauchy_80, lcauchy_50]
    strategies: [exclude, inflate]
    strategy_base: auto
    preregistered: {model: xgboost, strategy: inflate}
    groups: [OOD]
    online: true
    odometry: true
parallel: {backend: processes, n_jobs: 2}
