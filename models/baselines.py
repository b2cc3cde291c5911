"""Threshold baselines: NLOS when C/N0 (or elevation) is at or below a threshold.

The threshold is tuned on the *training* rows to maximise NLOS F1. ``p_nlos`` is a soft
score ``sigmoid((thr - x) / softness)``, so ``p_nlos >= 0.5`` exactly when ``x <= thr``.
The C/N0 + elevation rule lets the C/N0 threshold change linearly with elevation,
``x = C/N0 - slope * elevation``, with the slope (dB-Hz per degree, a grid from -0.5 to 0.5
in steps of 0.025) tuned together with the threshold: on real drives the best slope is often
negative (NLOS is commoner low, so a higher threshold there pays). The error prediction is the training median of
``pr_error_m`` in the predicted class.
"""

from __future__ import annotations

import numpy as np
from onnx import TensorProto

from .base import LABEL_COLUMN, TARGET_COLUMN, OutlierModel
from .export import GraphBuilder, table_io
from .metrics import tune_threshold


class _ThresholdModel(OutlierModel):
    column: str = ""
    slopes: tuple = (0.0,)            # candidate dB-Hz (or deg) per degree of elevation
    # rules read raw units and decide at p = 0.5: no calibration, the paper's columns
    DEFAULTS = {"softness": 1.0, "tune_threshold": False, "calibration": "none"}
    default_feature_set = "paper"

    def _validate(self, params):
        if params["softness"] <= 0:
            raise ValueError(f"model '{self.kind}': parameter 'softness' must be > 0")
        for col in {self.column, "el_deg"}:
            if col not in params["feature_names"]:
                raise ValueError(f"model '{self.kind}': parameter 'feature_names' must "
                                 f"include '{col}'")

    def _fit(self, train, val):
        raw = train[self.column].to_numpy(np.float64)
        el = train["el_deg"].to_numpy(np.float64)
        y = train[LABEL_COLUMN].to_numpy(bool)
        best = None
        for slope in sorted(self.slopes, key=abs):   # ties: the flattest
            c, f1 = tune_threshold(y, -(raw - slope * el))  # NLOS when x <= -c
            if best is None or f1 > best[2] + 1e-12:
                best = (float(slope), float(-c), f1)
        self.elevation_slope_, self.feature_threshold_ = best[0], best[1]
        x = self._score(raw, el)
        e = train[TARGET_COLUMN].to_numpy(np.float64)
        nl = x <= self.feature_threshold_
        self.error_nlos_m_ = float(np.median(e[nl])) if nl.any() else float(np.median(e))
        self.error_los_m_ = float(np.median(e[~nl])) if (~nl).any() else float(np.median(e))

    def _score(self, raw, el):
        return raw - self.elevation_slope_ * el if self.elevation_slope_ else raw

    def _col(self, name=None):
        return list(self.feature_names_).index(name or self.column)

    def _predict_arrays(self, arrays):
        f = arrays["features"].astype(np.float64)
        x = self._score(f[:, self._col()], f[:, self._col("el_deg")])
        p = 1.0 / (1.0 + np.exp(-(self.feature_threshold_ - x) / self.params["softness"]))
        e = np.where(x <= self.feature_threshold_, self.error_nlos_m_, self.error_los_m_)
        return p, e

    def native_state(self):
        return {"feature_threshold": self.feature_threshold_, "error_nlos_m": self.error_nlos_m_,
                "error_los_m": self.error_los_m_, "elevation_slope": self.elevation_slope_}, {}

    def restore_native(self, state, files):
        self.elevation_slope_ = float(state.get("elevation_slope", 0.0))
        self.feature_threshold_ = float(state["feature_threshold"])
        self.error_nlos_m_ = float(state["error_nlos_m"])
        self.error_los_m_ = float(state["error_los_m"])

    def onnx_model(self):
        b = GraphBuilder(self.kind)
        xd = b.op("Cast", "features", to=TensorProto.DOUBLE)
        x = b.op("Gather", xd, b.const(self._col(), np.int64), axis=1)
        if self.elevation_slope_:
            el = b.op("Gather", xd, b.const(self._col("el_deg"), np.int64), axis=1)
            x = b.op("Sub", x, b.op("Mul", el, b.const(self.elevation_slope_)))
        thr = b.const(self.feature_threshold_)
        z = b.op("Div", b.op("Sub", thr, x), b.const(self.params["softness"]))
        b.op("Cast", b.op("Sigmoid", z), to=TensorProto.FLOAT, out="p_nlos")
        e = b.op("Where", b.op("LessOrEqual", x, thr), b.const(self.error_nlos_m_),
                 b.const(self.error_los_m_))
        b.op("Cast", e, to=TensorProto.FLOAT, out="pr_error_pred_m")
        return b.model(*table_io(len(self.feature_names_)))


class CN0ThresholdModel(_ThresholdModel):
    """NLOS when ``cn0_dbhz <= feature_threshold_`` (dB-Hz); ``softness`` in dB-Hz."""

    kind = "cn0_threshold"
    column = "cn0_dbhz"


class ElevationThresholdModel(_ThresholdModel):
    """NLOS when ``el_deg <= feature_threshold_`` (deg); ``softness`` in degrees."""

    kind = "elevation_threshold"
    column = "el_deg"


class CN0ElevationThresholdModel(_ThresholdModel):
    """NLOS when ``cn0_dbhz - elevation_slope_ * el_deg <= feature_threshold_``: a C/N0
    threshold linear in elevation, slope and threshold tuned on the training rows."""

    kind = "cn0_elevation_threshold"
    column = "cn0_dbhz"
    slopes = tuple(float(s) for s in np.round(np.linspace(-0.5, 0.5, 41), 3))
