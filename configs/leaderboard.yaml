# The leaderboard's settings (`gnss-outliers leaderboard --config leaderboard --out DIR`) and
# the models its benchmark trains and registers before it runs the board
# (`python benchmarks/bench_leaderboard.py`): XGBoost, the default family, on the
# receiver-invariant features, with the real-label folds' parameters (configs/real_labels.yaml),
# each registered in the workspace's MLflow registry as leaderboard-xgboost-<train set>.
# The localizer board is online, with odometry where a drive has it; the closed loop's base is
# chosen per model on its own training drives.
experiment: leaderboard
description: the leaderboard over every labelled drive and every drive with ground truth
datasets: [urbannav_hk2021_tst_ublox]
seed: 0
stages:
  train:
    models: [xgboost]
    split: [0.7, 0.15, 0.15]
    params:
      xgboost: {n_estimators: 300, max_depth: 4, learning_rate: 0.05}
    register_models: true
  localize:
    online: true
    odometry: true
parallel: {backend: sequential, n_jobs: 1}
