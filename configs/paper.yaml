# The real datasets end to end: `gnss-outliers run configs/paper.yaml` (needs the data
# directory: --data-dir or GNSS_OUTLIERS_DATA). Each city trains every model on its own
# training block; the closed loop runs every localizer variant and every learned model x
# strategy on both cities: out of distribution (the model of the other city, all epochs)
# and in distribution (its own model, held-out block only). About an hour on 2 cores.
experiment: paper
description: UrbanNav Hong Kong TST and smartLoc Berlin, cross-city closed loop
datasets: [urbannav_hk_tst, smartloc_berlin]
seed: 0
stages:
  ingest: {elevation_mask_deg: 10.0, rss_window: 5}
  train:
    models: [cn0_threshold, svm_balanced, xgboost, lstm, te_lstm]
    split: [0.7, 0.15, 0.15]
    params:
      xgboost: {n_estimators: 300, max_depth: 4}
      lstm: {hidden: 64, max_epochs: 10}
      te_lstm: {max_epochs: 5}
  evaluate:
    train_sets: [urbannav_hk_tst, smartloc_berlin]
  localize:
    datasets: [urbannav_hk_tst, smartloc_berlin]
    variants: [gaussian,
               fair_95, fair_90, fair_85, fair_80, cauchy_95, cauchy_90, cauchy_85, cauchy_80,
               gm_95, gm_90, gm_85, gm_80, welsch_95, welsch_90, welsch_85, welsch_80,
               huber_95, huber_90, huber_85, huber_80, tukey_95, tukey_90, tukey_85, tukey_80,
               gmm, mhgmm, mhgmm_mpma]
    strategies: [exclude, inflate, correct, prior]
    strategy_base: cauchy_95
    prior_base: mhgmm_mpma
    online: true
    odometry: true
parallel: {backend: processes, n_jobs: 2}
lock_timeout_s: 0
