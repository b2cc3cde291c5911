"""GTSAM factor graphs: pseudorange, clock, motion and odometry factors, robust kernels,
mixture noise models, hypothesis selection, batch and incremental solvers, and the
predictor that reads an exported model artifact (onnxruntime only)."""
