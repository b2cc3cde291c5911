# The mixtures against Gaussian and the one-sided Cauchy online on the eight UrbanNav Hong
# Kong 2021 drives (u-blox F9P, Xiaomi Mi 8, NovAtel; Tsim Sha Tsui, Whampoa, Mongkok) and
# smartLoc Berlin from its raw files, with the localizer's defaults:
# `gnss-outliers compare configs/mixtures_hk2021.yaml` (needs the data directory).
experiment: mixtures_hk2021
description: self-tuning and per-satellite mixtures on the real-label drives, online
datasets: [urbannav_hk2021_tst_ublox, urbannav_hk2021_tst_xiaomi, urbannav_hk2021_tst_novatel,
           urbannav_hk2021_wp_ublox, urbannav_hk2021_wp_xiaomi, urbannav_hk2021_wp_novatel,
           urbannav_hk2021_mk_xiaomi, urbannav_hk2021_mk_novatel, smartloc_berlin_full]
stages:
  localize:
    variants: [gaussian, lcauchy_50, gmm, mhgmm, mhgmm_mpma, mm_vbi, msm_vbi]
    online: true
    batch: false
    odometry: true
parallel: {backend: processes, n_jobs: 2}
