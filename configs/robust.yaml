# The paper's robust-localizer tables on our data: `gnss-outliers compare configs/robust.yaml`.
# Table 1: kernel x efficiency x sequence, mean 2-D error (the paper's six kernels and our
# one-sided Cauchy); table 2: gaussian, the best M-estimator (by table 1), the best one-sided
# Cauchy, gmm, mhgmm, mhgmm_mpma, mm_vbi, msm_vbi x 2-D error and ms per epoch.
experiment: robust
description: robust M-estimators and Gaussian-mixture noise models, no learned predictions
datasets: [urbannav_hk_tst, smartloc_berlin, synthetic_dense]
stages:
  ingest: {elevation_mask_deg: 10.0, rss_window: 5}
  localize:
    datasets: [urbannav_hk_tst, smartloc_berlin, synthetic_dense]
    variants: [gaussian,
               fair_95, fair_90, fair_85, fair_80, cauchy_95, cauchy_90, cauchy_85, cauchy_80,
               gm_95, gm_90, gm_85, gm_80, welsch_95, welsch_90, welsch_85, welsch_80,
               huber_95, huber_90, huber_85, huber_80, tukey_95, tukey_90, tukey_85, tukey_80,
               lcauchy_80, lcauchy_70, lcauchy_60, lcauchy_50,
               gmm, mhgmm, mhgmm_mpma, mm_vbi, msm_vbi]
    online: true
    batch: true
    odometry: true
parallel: {backend: processes, n_jobs: 2}
