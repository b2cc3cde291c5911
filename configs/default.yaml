# Stage settings used by the single-stage commands (ingest, reference, features, train,
# localize) unless --config names another experiment config.
experiment: default
description: defaults for single-stage commands
datasets: [synthetic_dense]
stages:
  ingest: {elevation_mask_deg: 10.0, rss_window: 5}
  reference: {kernel: lower_cauchy, kernel_k: 0.5, kernel_k_short: 0.65, gt_sigma_m: 0.05}
  labels: {threshold_m: 15.0}
