# The real datasets end to end: `gnss-outliers run configs/paper.yaml` (needs the data
# directory: --data-dir or GNSS_OUTLIERS_DATA). Each city trains every model on its own
# training block; the closed loop runs every localizer variant and every learned model x
# strategy on both cities: out of distribution (the model of the other city, all epochs)
# and in distribution (its own model, held-out block only). About 15 minutes on 2 cores.
experiment: paper
description: UrbanNav Hong Kong TST and smartLoc Berlin, cross-city closed loop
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
    # each M-estimator at its best efficiency by `compare configs/robust.yaml` (online mean
    # over its datasets, summary.json's best_per_kernel: picked with these drives' truth, so
    # those rows are oracle rows), the mixtures, and every learned model x strategy; the
    # strategies run on the static kernel that does best on each model's own training drive
    # outside its test block (strategy_base: auto), chosen before the test runs
    variants: [gaussian, fair_95, cauchy_90, gm_95, welsch_90, huber_85, tukey_90, lcauchy_80,
               gmm, mhgmm, mhgmm_mpma]
    strategies: [exclude, inflate, correct, prior]
    strategy_base: auto
    prior_base: mhgmm_mpma
    online: true
    odometry: true
parallel: {backend: processes, n_jobs: 2}
lock_timeout_s: 0
