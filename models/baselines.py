"""Threshold baselines: NLOS when C/N0 (or elevation) is at or below a threshold.

The threshold is tuned on the *training* rows to maximise NLOS F1. ``p_nlos`` is a soft
score ``sigmoid((thr - x) / softness)``, so ``p_nlos >= 0.5`` exactly when ``x <= thr``.
The error prediction is the training median of ``pr_error_m`` in the predicted class.
"""

from __future__ import annotations

import numpy as np
from onnx import TensorProto

from .base import LABEL_COLUMN, TARGET_COLUMN, OutlierModel
from .export import GraphBuilder, table_io
from .metrics import tune_threshold


class _ThresholdModel(OutlierModel):
    column: str = ""
    DEFAULTS = {"softness": 1.0, "tune_threshold": False}

    def _validate(self, params):
        if params["softness"] <= 0:
            raise ValueError(f"model '{self.kind}': parameter 'softness' must be > 0")
        if self.column not in params["feature_names"]:
            raise ValueError(f"model '{self.kind}': parameter 'feature_names' must include "
                             f"'{self.column}'")

    def _fit(self, train, val):
        x = train[self.column].to_numpy(np.float64)
        y = train[LABEL_COLUMN].to_numpy(bool)
        c, _ = tune_threshold(y, -x)  # predict NLOS when -x >= c, i.e. x <= -c
        self.feature_threshold_ = float(-c)
        e = train[TARGET_COLUMN].to_numpy(np.float64)
        nl = x <= self.feature_threshold_
        self.error_nlos_m_ = float(np.median(e[nl])) if nl.any() else float(np.median(e))
        self.error_los_m_ = float(np.median(e[~nl])) if (~nl).any() else float(np.median(e))

    def _col(self):
        return list(self.feature_names_).index(self.column)

    def _predict_arrays(self, arrays):
        x = arrays["features"][:, self._col()].astype(np.float64)
        p = 1.0 / (1.0 + np.exp(-(self.feature_threshold_ - x) / self.params["softness"]))
        e = np.where(x <= self.feature_threshold_, self.error_nlos_m_, self.error_los_m_)
        return p, e

    def native_state(self):
        return {"feature_threshold": self.feature_threshold_, "error_nlos_m": self.error_nlos_m_,
                "error_los_m": self.error_los_m_}, {}

    def restore_native(self, state, files):
        self.feature_threshold_ = float(state["feature_threshold"])
        self.error_nlos_m_ = float(state["error_nlos_m"])
        self.error_los_m_ = float(state["error_los_m"])

    def onnx_model(self):
        b = GraphBuilder(self.kind)
        xd = b.op("Cast", "features", to=TensorProto.DOUBLE)
        x = b.op("Gather", xd, b.const(self._col(), np.int64), axis=1)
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
