# configs/paper.yaml's closed loop with the sliding-window online solver (see the README's
# "Online by sliding window"): `gnss-outliers run configs/paper_window.yaml`. The strategies
# run on the window's best static kernel (one-sided Cauchy 50 %).
experiment: paper_window
description: cross-city closed loop, sliding-window online solver
datasets: [urbannav_hk_tst, smartloc_berlin]
seed: 0
stages:
  ingest: {elevation_mask_deg: 10.0, rss_window: 5}
  train:
    models: [cn0_threshold, xgboost, lstm, te_lstm]
    split: [0.7, 0.15, 0.15]
    # the paper's features and uncalibrated probabilities, so that its tables reproduce
    params:
      xgboost: {n_estimators: 300, max_depth: 4, feature_set: paper, calibration: none}
      lstm: {hidden: 64, max_epochs: 10, feature_set: paper, calibration: none}
      te_lstm: {max_epochs: 5, feature_set: paper, calibration: none}
  evaluate:
    train_sets: [urbannav_hk_tst, smartloc_berlin]
  localize:
    datasets: [urbannav_hk_tst, smartloc_berlin]
    variants: [gaussian, cauchy_90, lcauchy_80, lcauchy_50, mhgmm_mpma]
    strategies: [exclude, inflate, correct, prior]
    strategy_base: auto
    prior_base: mhgmm_mpma
    online: true
    odometry: true
    localizer: {online_solver: window, window_s: 30.0, window_iterations: 1}
parallel: {backend: processes, n_jobs: 2}
lock_timeout_s: 0
