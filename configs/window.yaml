# The sliding-window online solver, the localizer's default, its settings spelled out:
# `gnss-outliers compare configs/window.yaml` (tables as for robust.yaml), or
# `gnss-outliers localize --config configs/window.yaml --dataset smartloc_berlin --variant msm_vbi`.
# Every epoch re-linearises and solves the last window_s seconds (older epochs leave a
# marginal prior); docs/localizer.md has the measured choice of these settings.
experiment: window
description: robust localizer variants with the sliding-window online solver
datasets: [urbannav_hk_tst, smartloc_berlin, synthetic_dense]
stages:
  ingest: {elevation_mask_deg: 10.0, rss_window: 5}
  localize:
    datasets: [urbannav_hk_tst, smartloc_berlin, synthetic_dense]
    variants: [gaussian, cauchy_90, huber_95, lcauchy_80, lcauchy_60, lcauchy_50, gmm, mhgmm,
               mhgmm_mpma, mm_vbi, msm_vbi]
    online: true
    batch: true
    odometry: true
    localizer: {online_solver: window, window_s: 30.0, window_iterations: 2}
parallel: {backend: processes, n_jobs: 2}
