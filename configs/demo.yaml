# The one-command demo: every stage on two generated drives, no real data needed.
# `gnss-outliers run configs/demo.yaml` (or `make demo`); about a minute on 2 cores.
experiment: demo
description: >-
  synthetic dense (Hong Kong-like) and suburban (Berlin-like) drives, 600 s at 1 Hz:
  train C/N0 threshold, XGBoost and LSTM on each, cross-evaluate, then run the localizer
  baselines and the learned exclude/inflate strategies in and out of distribution
datasets: [synthetic_dense, synthetic_suburban]
seed: 0
stages:
  ingest: {elevation_mask_deg: 10.0, rss_window: 5}
  train:
    models: [cn0_threshold, xgboost, lstm]
    split: [0.7, 0.15, 0.15]
    params:
      xgboost: {n_estimators: 100, max_depth: 4}
      lstm: {hidden: 16, max_epochs: 3, window_length: 5, batch_size: 256}
  evaluate:
    train_sets: [synthetic_dense, synthetic_suburban]
    models: [xgboost]
    importance_repeats: 1
    importance_rows: 2000
    scatter_points: 500
  localize:
    datasets: [synthetic_dense, synthetic_suburban]
    variants: [gaussian, cauchy_95, gm_90, mhgmm_mpma]
    strategies: [exclude, inflate]
    strategy_base: cauchy_95
    online: true
    odometry: true
parallel: {backend: processes, n_jobs: 2}
lock_timeout_s: 0
