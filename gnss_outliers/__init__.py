"""gnss-outliers: learned GNSS outlier prediction and robust factor-graph localization.

The Python API (``gnss_outliers.api``, imported on first use so that ``import gnss_outliers``
stays light)::

    import gnss_outliers as go
    ds = go.load_dataset("synthetic_dense")            # a catalog dataset (or your own catalog)
    feats = go.build_features(ds)                       # labelled per-satellite features
    model = go.train(feats, model="xgboost")            # time-block split, tuned threshold
    art = go.export(model, "xgb_dense")                 # ONNX artifact + checksummed manifest
    res = go.localize(ds, variant="cauchy_95", model=art, strategy="exclude")
    res.summary["err2d_mean_m"], res.trajectory, res.events

Sub-packages (one per room): ``features`` (data layer), ``estimation`` (GTSAM graphs),
``models`` (outlier predictors), ``pipelines`` (stages, CLI, tracking).
"""

from __future__ import annotations

from gnss_outliers.features.lazy import lazy_module

__version__ = "0.1.0"

#: the Python API, loaded on first use of one of its names
api = lazy_module("gnss_outliers.api")

#: the names of the top-level API (defined in ``gnss_outliers.api``)
__all__ = ["Dataset", "LocalizationResult", "load_dataset", "list_datasets", "build_features",
           "train", "export", "load_model", "list_models", "model_card", "predict", "localize",
           "load_config", "evaluate", "compare", "run", "leaderboard",
           # the errors the API raises for bad input (each names the file, line or field)
           "ConfigError", "InputFileError", "MissingDataError", "SchemaError", "ArtifactError"]


def __getattr__(name: str):
    if name in __all__:
        return getattr(api, name)
    raise AttributeError(f"module 'gnss_outliers' has no attribute '{name}'")


def __dir__():
    return sorted([*globals(), *__all__])
