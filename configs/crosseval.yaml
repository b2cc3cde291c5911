# Cross-evaluation in and out of distribution (gnss-outliers evaluate configs/crosseval.yaml).
# Every model trained on each train set (time-block split below), scored on the held-out
# test block of its own dataset (ID) and on every other test set, whole (OOD).
experiment: crosseval
description: learned outlier models vs threshold baselines across receivers and cities
datasets: [urbannav_hk_tst, smartloc_berlin, synthetic_dense, synthetic_suburban]
seed: 0
stages:
  train:
    models: [svm, svm_balanced, xgboost, lstm, te_lstm]
    split: [0.7, 0.15, 0.15]
    # the paper's features, uncalibrated: the matrix of docs/learning.md as it was measured
    # (configs/real_labels.yaml evaluates both feature sets on the real labels)
    params:
      xgboost: {n_estimators: 300, max_depth: 4, learning_rate: 0.05, feature_set: paper,
                calibration: none}
      svm: {n_components: 300, feature_set: paper, calibration: none}
      svm_balanced: {n_components: 300, feature_set: paper, calibration: none}
      lstm: {window_length: 10, hidden: 32, max_epochs: 10, patience: 2, feature_set: paper,
             calibration: none}
      te_lstm: {window_length: 10, hidden: 32, d_model: 32, max_epochs: 10, patience: 2,
                feature_set: paper, calibration: none}
    register_models: false
  evaluate:
    # the baselines cn0_threshold and elevation_threshold are always added
    train_sets: [urbannav_hk_tst, smartloc_berlin, synthetic_dense, synthetic_suburban]
    test_sets: [urbannav_hk_tst, smartloc_berlin, synthetic_dense, synthetic_suburban]
    importance_repeats: 3
    importance_rows: 5000
parallel: {backend: processes, n_jobs: 2}
