"""The contract every outlier model keeps, the registry, and time-block splits.

Contract
--------
- ``Model(**params)``: keyword hyper-parameters, as in scikit-learn. The constructor only
  stores them, merged over the class's ``DEFAULTS`` and validated (unknown name or wrong type
  -> ValueError naming it); nothing is learned or computed there. ``get_params()`` returns
  them exactly as given (scikit-learn's ``clone`` relies on it), ``set_params(**p)`` changes
  them, and ``params`` holds the resolved values (the feature set's columns filled in) that
  the model runs with and the artifact records.
- Inputs: ``feature_set`` names a registered feature set (``features/feature_sets.py``:
  ``paper`` = el_deg, az_deg, cn0_dbhz, residual_ls_m, rss_ls_m; ``invariant``, the default
  (the class's ``default_feature_set``), = the receiver-invariant causal columns), or
  ``feature_names`` lists the columns (the set is then the registered one with exactly those
  columns, else ``custom``); both given must agree.
- ``fit(train, val=None) -> self``: ``train`` and ``val`` are frames in the FEATURES schema
  (``features/schemas.py``): the input columns, the labels ``is_nlos`` and ``pr_error_m``,
  the keys ``time_gps_s``, ``sv_id`` and ``dataset``/``sequence``. ``val`` serves early
  stopping, the calibration of ``p_nlos`` (``params["calibration"]``: ``none``, ``platt``,
  ``isotonic``; ``models/calibration.py``) and then the decision threshold on the calibrated
  probability (``tune_threshold``); the caller splits by time blocks
  (``features.splits.TimeSplit``: per drive, in time order), never by shuffled rows.
  Learned state ends in ``_``: ``feature_names_``, ``threshold_``, ``calibrator_``,
  ``training_data_sha256_``, ``label_rule_``, ``n_train_rows_`` and the model's own.
- Predictions, one value per row of ``df`` in its order, with scikit-learn's meanings where
  its names are used: ``predict(df) -> is_nlos (N,) bool`` (the decision at ``threshold_``),
  ``predict_proba(df) -> (N, 2)`` (columns: LOS, NLOS; calibrated). Under names of their own:
  ``predict_p_nlos(df) -> (N,)`` (the NLOS column), ``predict_error(df) -> pr_error_pred_m
  (N,)`` (metres, measured minus modelled) and ``predict_outputs(df)`` giving
  ``(p_nlos, pr_error_pred_m)`` at once (the artifact's two outputs). ``df`` must hold every
  column in ``feature_names_``, numeric and finite; otherwise a ValueError names the column.
- ``save(dir)`` writes a data-only artifact folder (manifest, ONNX graph, native parameters;
  see ``models/export.py``); ``Model.load(dir)`` (or :func:`load_model`) verifies the
  checksums and restores a model that predicts the same values.
- Normalisation: models that need it (SVM, deep nets) standardise each feature with the mean
  and standard deviation of the *training* rows; the statistics travel in the manifest and
  inside the ONNX graph, so consumers feed raw units; so does the calibration. Nothing is
  fitted on the data a model is applied to: what is receiver-specific (the C/N0 envelope,
  the residual spread) is computed causally from the receiver's own past by the features,
  without labels. Trees and thresholds use raw units.
- Inputs are encoded by ``encode(df)`` into the arrays the ONNX graph takes (layout
  ``table``: ``features`` (N, F); ``track_window``: ``x`` (N, T, F) + ``mask`` (N, T);
  ``epoch_set``: ``x`` (E, S, T, F) + ``mask`` (E, S, T)) and ``predict_encoded`` maps them
  back to rows; permutation importance permutes these arrays.
"""

from __future__ import annotations

import hashlib
from typing import ClassVar

import numpy as np
import pandas as pd

from gnss_outliers.features.feature_sets import (CUSTOM, DEFAULT_FEATURE_SET, feature_set,
                                                 feature_set_name)

from gnss_outliers.features.artifact import open_artifact
from gnss_outliers.features.lazy import lazy_module

from .calibration import CALIBRATIONS, Calibrator, fit_calibrator
from .metrics import tune_threshold
from .registry import model_class

# ONNX graph building and artifact writing, loaded when a model is saved or loaded
export = lazy_module("gnss_outliers.models.export")

LABEL_COLUMN = "is_nlos"
TARGET_COLUMN = "pr_error_m"

COMMON_DEFAULTS = {
    "feature_set": None,        # None: the class's default_feature_set (or from feature_names)
    "feature_names": (),        # empty: the columns of ``feature_set``
    "calibration": "platt",
    "seed": 0,
    "tune_threshold": True,
}


def build_model(kind: str, params: dict | None = None):
    """A new, unfitted model of ``kind`` with ``params`` (a mapping of keyword
    hyper-parameters) over its defaults."""
    return model_class(kind)(**(params or {}))


def load_model(path):
    """Load any saved model folder or verified artifact (the kind is read from its manifest,
    parsed and verified once)."""
    art = open_artifact(path)
    return model_class(art.model_kind).load(art)


def frame_sha256(df: pd.DataFrame, columns) -> str:
    """SHA-256 over the values of ``columns`` of ``df`` (row order matters)."""
    h = hashlib.sha256()
    for c in columns:
        if c not in df.columns:
            continue
        h.update(c.encode())
        h.update(pd.util.hash_pandas_object(df[c], index=False).to_numpy().tobytes())
    return h.hexdigest()


def subsample_epochs(df: pd.DataFrame, max_rows: int, n_chunks: int = 10) -> pd.DataFrame:
    """At most about ``max_rows`` rows as ``n_chunks`` runs of consecutive epochs spread over
    the span (runs keep the track history a sequence model reads)."""
    if len(df) <= max_rows:
        return df
    t = df["time_gps_s"].to_numpy(np.float64)
    epochs = np.unique(t)
    keep_frac = max_rows / len(df)
    chunks = np.array_split(epochs, n_chunks)
    chosen = np.concatenate([c[:max(1, int(len(c) * keep_frac))] for c in chunks if len(c)])
    return df[np.isin(t, chosen)]


def _check_type(kind: str, name: str, value, default):
    if default is None or isinstance(default, str) and name in ("pos_weight",):
        return
    if isinstance(default, bool):
        ok = isinstance(value, (bool, np.bool_))
    elif isinstance(default, int):
        ok = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
    elif isinstance(default, float):
        ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    elif isinstance(default, tuple):
        ok = isinstance(value, (tuple, list)) and all(isinstance(v, str) for v in value)
    elif isinstance(default, str):
        ok = isinstance(value, str)
    else:
        ok = True
    if not ok:
        raise ValueError(f"model '{kind}': parameter '{name}' must be like {default!r}, "
                         f"got {value!r}")


class OutlierModel:
    """Base class implementing the shared half of the contract (see module docstring)."""

    kind: ClassVar[str] = ""
    version: ClassVar[str] = "1"
    layout: ClassVar[str] = "table"
    DEFAULTS: ClassVar[dict] = {}
    #: the feature set used when neither ``feature_set`` nor ``feature_names`` is given
    default_feature_set: ClassVar[str] = DEFAULT_FEATURE_SET

    def __init__(self, **params):
        self._configure(params)

    @classmethod
    def defaults(cls) -> dict:
        """Every hyper-parameter of the class with its default."""
        return {**COMMON_DEFAULTS, **cls.DEFAULTS}

    def _configure(self, given: dict) -> None:
        defaults = self.defaults()
        unknown = sorted(set(given) - set(defaults))
        if unknown:
            raise ValueError(f"model '{self.kind}': unknown parameter(s) {unknown}; "
                             f"known: {sorted(defaults)}")
        for k, v in given.items():
            _check_type(self.kind, k, v, defaults[k])
        raw = {**defaults, **given}
        merged = dict(raw)
        self._resolve_features(merged)
        if merged["calibration"] not in CALIBRATIONS:
            raise ValueError(f"model '{self.kind}': parameter 'calibration' must be one of "
                             f"{list(CALIBRATIONS)}, got {merged['calibration']!r}")
        self._validate(merged)
        # the values as given (scikit-learn's clone checks that it gets these very objects
        # back) and the resolved ones the model runs with
        self._given_params = raw
        self.params = merged

    def get_params(self, deep: bool = True) -> dict:
        """The hyper-parameters as given (defaults filled in), scikit-learn style."""
        return dict(self._given_params)

    def set_params(self, **params):
        """Change hyper-parameters (validated as in the constructor); returns self."""
        self._configure({**self._given_params, **params})
        return self

    def _resolve_features(self, merged: dict) -> None:
        """``feature_names`` from ``feature_set`` or ``feature_set`` from ``feature_names``."""
        names = tuple(merged["feature_names"])
        name = merged["feature_set"]
        if not names:
            try:
                names = feature_set(name or self.default_feature_set).columns
                name = name or self.default_feature_set
            except ValueError as exc:
                raise ValueError(f"model '{self.kind}': parameter 'feature_set': {exc}") from None
        elif name is not None and name != CUSTOM and feature_set(name).columns != names:
            raise ValueError(f"model '{self.kind}': parameter 'feature_names' {list(names)} "
                             f"differ from feature set '{name}' {list(feature_set(name).columns)}")
        else:
            name = feature_set_name(names)
        merged["feature_names"], merged["feature_set"] = names, name

    def _validate(self, params: dict) -> None:
        """Per-model checks of parameter values (raise ValueError naming the parameter)."""

    def __repr__(self):
        given = {k: v for k, v in self._given_params.items() if v != self.defaults()[k]}
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in given.items())})"

    # ------------------------------------------------------------------ fitting
    def fit(self, train: pd.DataFrame, val: pd.DataFrame | None = None):
        names = tuple(self.params["feature_names"])
        self.check_features(train, names, labels=True)
        if val is not None:
            self.check_features(val, names, labels=True)
        self.feature_names_ = names
        self.n_train_rows_ = int(len(train))
        self.training_data_sha256_ = frame_sha256(
            train, ["time_gps_s", "sv_id", *names, LABEL_COLUMN, TARGET_COLUMN])
        rules = sorted(map(str, pd.unique(train["label_rule"]))) if "label_rule" in train else []
        self.label_rule_ = ",".join(rules)
        self.threshold_ = 0.5
        self.calibrator_ = Calibrator()
        self._fit(train, val)
        if val is not None and len(val):
            y_val = val[LABEL_COLUMN].to_numpy(bool)
            self.calibrator_ = fit_calibrator(self.params["calibration"], y_val,
                                              self.predict_p_nlos(val))
            if self.params["tune_threshold"]:
                self.threshold_ = float(tune_threshold(y_val, self.predict_p_nlos(val))[0])
        return self

    def _fit(self, train: pd.DataFrame, val: pd.DataFrame | None) -> None:
        raise NotImplementedError

    # ------------------------------------------------------------------ predicting
    @staticmethod
    def check_features(df: pd.DataFrame, names, labels: bool = False) -> None:
        """Raise ValueError naming any missing, non-numeric or non-finite feature column."""
        need = list(names) + ([LABEL_COLUMN, TARGET_COLUMN] if labels else [])
        need += ["time_gps_s", "sv_id"]
        missing = [c for c in need if c not in df.columns]
        if missing:
            raise ValueError(f"features table lacks column(s) {missing} "
                             f"(model features: {list(names)})")
        for c in names:
            s = df[c]
            if not pd.api.types.is_numeric_dtype(s) or pd.api.types.is_bool_dtype(s):
                raise ValueError(f"feature column '{c}' must be numeric, has dtype {s.dtype}")
            if not np.all(np.isfinite(s.to_numpy(np.float64))):
                raise ValueError(f"feature column '{c}' holds NaN or infinite values")

    def require_fitted(self):
        """RuntimeError unless the model was fitted (or loaded)."""
        if not hasattr(self, "feature_names_"):
            raise RuntimeError(f"model '{self.kind}' is not fitted")

    def encode(self, df: pd.DataFrame):
        """``(arrays, rows)``: the ONNX input arrays for ``df`` and, for epoch sets, the
        (E, S) row index of each slot (None otherwise)."""
        self.require_fitted()
        self.check_features(df, self.feature_names_)
        return self._encode(df)

    def _encode(self, df):
        x = df.loc[:, list(self.feature_names_)].to_numpy(np.float32)
        return {"features": x}, None

    def predict_encoded(self, arrays: dict, rows=None, n_rows: int | None = None):
        """``(p_nlos, pr_error_pred_m)`` per row (float64, ``p_nlos`` calibrated) from encoded
        arrays."""
        p, e = self._predict_arrays(arrays)
        p = self.calibrator_.apply(np.asarray(p, np.float64))
        e = np.asarray(e, np.float64)
        if rows is None:
            return p.reshape(-1), e.reshape(-1)
        valid = rows >= 0
        out_p = np.empty(n_rows, np.float64)
        out_e = np.empty(n_rows, np.float64)
        out_p[rows[valid]] = p[valid]
        out_e[rows[valid]] = e[valid]
        return out_p, out_e

    def _predict_arrays(self, arrays: dict):
        raise NotImplementedError

    def predict_outputs(self, df: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
        """``(p_nlos, pr_error_pred_m)`` (N,) float64 each, in ``df``'s row order: the
        calibrated NLOS probability and the predicted pseudorange error (m)."""
        arrays, rows = self.encode(df)
        return self.predict_encoded(arrays, rows, len(df))

    def predict_p_nlos(self, df: pd.DataFrame) -> np.ndarray:
        """The calibrated NLOS probability (N,)."""
        return self.predict_outputs(df)[0]

    def predict_error(self, df: pd.DataFrame) -> np.ndarray:
        """The predicted pseudorange error (N,), metres, measured minus modelled."""
        return self.predict_outputs(df)[1]

    def predict_proba(self, df: pd.DataFrame) -> np.ndarray:
        """Class probabilities (N, 2), columns LOS then NLOS (``classes_``), scikit-learn
        style."""
        p = self.predict_p_nlos(df)
        return np.column_stack([1.0 - p, p])

    def predict(self, df: pd.DataFrame) -> np.ndarray:
        """The NLOS decision (N,) bool at ``threshold_``, scikit-learn style."""
        return self.predict_p_nlos(df) >= self.threshold_

    #: the labels of predict_proba's columns (False: LOS, True: NLOS)
    classes_ = np.array([False, True])

    # ------------------------------------------------------------------ persistence
    def window_length(self) -> int:
        return 1

    def normalisation(self) -> dict | None:
        """Feature standardisation the model applies (mean/std per feature), or None."""
        return None

    def native_state(self) -> tuple[dict, dict[str, bytes]]:
        """``(json_state, files)``: learned state as JSON-able values plus native files."""
        raise NotImplementedError

    def restore_native(self, state: dict, files: dict[str, bytes]) -> None:
        raise NotImplementedError

    def onnx_model(self):
        """The ``onnx.ModelProto`` computing ``(p_nlos, pr_error_pred_m)`` from raw inputs,
        ``p_nlos`` before calibration (the exporter appends the calibration)."""
        raise NotImplementedError

    def save(self, path, metrics: dict | None = None, mlflow_run_id: str | None = None,
             overwrite: bool = True, training: dict | None = None, card: dict | None = None):
        """Write the artifact folder (see ``models/export.py``); returns its path."""
        return export.export_artifact(self, path, metrics=metrics, mlflow_run_id=mlflow_run_id,
                                      overwrite=overwrite, training=training, card=card)

    @classmethod
    def load(cls, path):
        return export.load_artifact(cls, path)
