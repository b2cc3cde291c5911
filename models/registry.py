"""The registry of outlier-model kinds: one entry per kind, naming the class that implements it.

Light on purpose (no numpy, no torch): config validation and the command line's choices read
it without importing a training framework; :func:`model_class` imports the one module asked for.
A new model is a class keeping the contract of ``models/base.py`` plus one entry here.
"""

from __future__ import annotations

import importlib
from typing import NamedTuple


class ModelSpec(NamedTuple):
    module: str          # module of this package that defines the class
    cls: str             # the class
    description: str     # one line for --help and reports


MODELS: dict[str, ModelSpec] = {
    "cn0_threshold": ModelSpec("baselines", "CN0ThresholdModel",
                               "NLOS when C/N0 is below a threshold tuned on the training block"),
    "elevation_threshold": ModelSpec("baselines", "ElevationThresholdModel",
                                     "NLOS when the elevation is below a tuned threshold"),
    "cn0_elevation_threshold": ModelSpec("baselines", "CN0ElevationThresholdModel",
                                         "NLOS when C/N0 is below a threshold linear in "
                                         "elevation, both tuned on the training block"),
    "svm": ModelSpec("svm", "SVMModel", "RBF support-vector machine (Nystroem + linear SVM)"),
    "svm_balanced": ModelSpec("svm", "BalancedSVMModel",
                              "SVM with class weights balancing LOS and NLOS (the paper's SVM*)"),
    "xgboost": ModelSpec("xgb", "XGBoostModel", "gradient-boosted trees (XGBoost, hist)"),
    "lstm": ModelSpec("deep", "LSTMModel", "LSTM over each satellite's recent track"),
    "te_lstm": ModelSpec("deep", "TELSTMModel",
                         "transformer encoder across the epoch's satellites + LSTM per track"),
}

MODEL_KINDS: tuple[str, ...] = tuple(MODELS)
#: the kind a user gets without naming one (training, the Python API, the folds' reported
#: configuration; the command line and the API read it): chosen by the out-of-distribution
#: folds (docs/real_labels.md)
DEFAULT_MODEL = "xgboost"


def model_class(kind: str):
    """The class registered under ``kind`` (imports its module)."""
    if kind not in MODELS:
        raise ValueError(f"unknown model kind '{kind}'; known: {list(MODEL_KINDS)}")
    spec = MODELS[kind]
    return getattr(importlib.import_module(f"{__package__}.{spec.module}"), spec.cls)
