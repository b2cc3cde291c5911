"""Outlier predictions from an exported model artifact, with onnxruntime alone.

The artifact (format, manifest, checksums and the ONNX session: ``features/artifact.py``,
the one owner, also read by ``models/export.py``) is verified before use; a missing or altered
file is refused with an :class:`ArtifactError` naming it. The graph takes raw-unit features
in the manifest's order (normalisation is inside it) in one of three layouts: ``table`` (N, F), ``track_window`` (N, T, F) + mask,
``epoch_set`` (E, S, T, F) + mask; windows are built by ``features.windows``.

- :class:`ArtifactPredictor` predicts a whole FEATURES table.
- :class:`OnlinePredictor` takes one epoch at a time and keeps each satellite's recent
  history, so the prediction at t uses data up to t only; it matches the offline windows.
  :meth:`OnlinePredictor.update_observations` takes the epoch's *observations* instead and
  computes the receiver-invariant columns the artifact reads (``features.invariant``, the
  same state the features stage runs), so an online consumer needs no features table.
- :func:`predictions_frame` builds a PREDICTIONS table; :func:`gnssfgo_csv` renders the
  ``tow,prn,isLOS`` CSV the gnssFGO C++ estimator reads.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from gnss_outliers.features.artifact import Artifact, open_artifact
from gnss_outliers.features.feature_sets import INVARIANT_COLUMNS, feature_set_name
from gnss_outliers.features.invariant import InvariantFeatureState
from gnss_outliers.features.schemas import PREDICTIONS
from gnss_outliers.features.windows import epoch_sets, track_windows

SECONDS_PER_WEEK = 604800.0


class ArtifactPredictor:
    """Predict ``(p_nlos, pr_error_pred_m)`` for FEATURES tables from an artifact (a folder,
    verified here, or an already verified :class:`~features.artifact.Artifact`)."""

    def __init__(self, artifact: Artifact | str | Path, intra_op_threads: int = 1):
        self.artifact = open_artifact(artifact)
        self.path = self.artifact.path
        self.manifest = self.artifact.manifest
        # the session is built from the bytes that were hashed, not by re-reading the file
        self.session = self.artifact.session(intra_op_threads)
        art = self.artifact
        self.feature_names = art.feature_names
        # artifacts written before feature sets were named read the paper's columns
        self.feature_set = art.feature_set or feature_set_name(self.feature_names)
        self.layout = art.layout
        self.window_length = art.window_length
        self.max_gap_s = art.max_gap_s
        self.threshold = float(self.manifest["label"]["decision_threshold"])
        self.model_kind = art.model_kind
        self._outputs = art.outputs

    @property
    def model_id(self) -> str:
        """``<kind>-<first 12 hex of the ONNX file's sha256>``."""
        return self.artifact.model_id

    def check_features(self, df: pd.DataFrame) -> None:
        missing = [c for c in (*self.feature_names, "time_gps_s", "sv_id") if c not in df.columns]
        if missing:
            raise ValueError(f"features table lacks column(s) {missing} required by the "
                             f"artifact {self.path} (features {list(self.feature_names)})")
        for c in self.feature_names:
            if not np.all(np.isfinite(df[c].to_numpy(np.float64))):
                raise ValueError(f"feature column '{c}' holds NaN or infinite values")

    def run(self, feeds: dict) -> tuple[np.ndarray, np.ndarray]:
        """Run the graph on encoded inputs; returns its two outputs as float64."""
        p, e = self.session.run(self._outputs, feeds)
        return p.astype(np.float64), e.astype(np.float64)

    def predict(self, features_df: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
        """``(p_nlos, pr_error_pred_m)`` (N,) in the row order of ``features_df``."""
        self.check_features(features_df)
        n = len(features_df)
        if n == 0:
            return np.zeros(0), np.zeros(0)
        names, t, g = list(self.feature_names), self.window_length, self.max_gap_s
        if self.layout == "table":
            return self.run({"features": features_df.loc[:, names].to_numpy(np.float32)})
        if self.layout == "track_window":
            x, m = track_windows(features_df, t, names, g)
            return self.run({"x": x, "mask": m})
        es = epoch_sets(features_df, t, names, g)
        p, e = self.run({"x": es.x, "mask": es.mask})
        v = es.valid
        out_p, out_e = np.empty(n), np.empty(n)
        out_p[es.rows[v]] = p[v]
        out_e[es.rows[v]] = e[v]
        return out_p, out_e


class OnlinePredictor:
    """Epoch-by-epoch prediction with per-satellite history (causal by construction).

    ``update(time_gps_s, sv_ids, features)`` takes the satellites of one epoch and their
    feature matrix (S, F) in the artifact's feature order and raw units, and returns
    ``(p_nlos, pr_error_pred_m)`` (S,). A satellite's history restarts after a gap larger than
    the artifact's ``max_gap_s`` (or a non-increasing time), as in ``features.windows``.
    """

    def __init__(self, artifact, intra_op_threads: int = 1):
        self.predictor = (artifact if isinstance(artifact, ArtifactPredictor)
                          else ArtifactPredictor(artifact, intra_op_threads))
        p = self.predictor
        self.t, self.f = p.window_length, len(p.feature_names)
        self._buf: dict[str, np.ndarray] = {}    # sv -> (T, F) ring, newest last
        self._len: dict[str, int] = {}           # valid entries in the ring
        self._last: dict[str, float] = {}        # last time seen
        self.needs_invariant = any(c in INVARIANT_COLUMNS for c in p.feature_names)
        self._invariant = InvariantFeatureState()

    def reset(self) -> None:
        self._buf.clear()
        self._len.clear()
        self._last.clear()
        self._invariant = InvariantFeatureState()

    def update_observations(self, time_gps_s: float, epoch: dict,
                            receiver_xyz=None) -> tuple[np.ndarray, np.ndarray]:
        """``(p_nlos, pr_error_pred_m)`` (S,) for one epoch given as observation columns
        (``epoch``: a mapping of OBSERVATIONS column -> array over its S satellites, with
        ``sv_id``, ``gnss``, ``cn0_dbhz``, ``el_deg``, ``az_deg``, ``residual_ls_m``,
        ``rss_ls_m`` and, when present, ``freq_hz``, ``pseudorange_m``, ``doppler_hz``).

        The invariant columns are computed from every satellite of the epoch; satellites
        with a non-finite feature get NaN and do not enter the history (as the features
        table drops such rows). ``receiver_xyz``: the epoch's position (the WLS), for the
        direction of travel."""
        sv = [str(x) for x in epoch["sv_id"]]
        cols = dict(epoch)
        if self.needs_invariant:
            f = self._invariant.update(
                time_gps_s, sv, epoch["gnss"], epoch["cn0_dbhz"], epoch["el_deg"],
                epoch["az_deg"], epoch["residual_ls_m"], epoch["rss_ls_m"],
                epoch.get("freq_hz"), epoch.get("pseudorange_m"), epoch.get("doppler_hz"),
                receiver_xyz)
            cols.update(f)
        missing = [c for c in self.predictor.feature_names if c not in cols]
        if missing:
            raise ValueError(f"epoch {time_gps_s}: observations lack {missing} required by "
                             f"the artifact {self.predictor.path}")
        x = np.column_stack([np.asarray(cols[c], np.float64)
                             for c in self.predictor.feature_names]).reshape(len(sv), self.f)
        ok = np.isfinite(x).all(axis=1)
        p_out, e_out = np.full(len(sv), np.nan), np.full(len(sv), np.nan)
        if ok.any():
            p_out[ok], e_out[ok] = self.update(time_gps_s, [s for s, k in zip(sv, ok) if k],
                                               x[ok])
        return p_out, e_out

    def update(self, time_gps_s: float, sv_ids, features) -> tuple[np.ndarray, np.ndarray]:
        feats = np.asarray(features, dtype=np.float32).reshape(len(sv_ids), self.f)
        if not np.all(np.isfinite(feats)):
            raise ValueError(f"epoch {time_gps_s}: features hold NaN or infinite values")
        s, t = len(sv_ids), self.t
        x = np.zeros((s, t, self.f), np.float32)
        m = np.zeros((s, t), bool)
        for i, sv in enumerate(sv_ids):  # one epoch: a handful of satellites
            last = self._last.get(sv)
            if last is None or time_gps_s - last > self.predictor.max_gap_s or \
                    time_gps_s <= last:
                buf, n = np.zeros((t, self.f), np.float32), 0
            else:
                buf, n = self._buf[sv], self._len[sv]
            buf = np.roll(buf, -1, axis=0)
            buf[-1] = feats[i]
            n = min(n + 1, t)
            self._buf[sv], self._len[sv], self._last[sv] = buf, n, float(time_gps_s)
            x[i] = buf
            m[i, t - n:] = True
        x[~m] = 0.0
        if s == 0:
            return np.zeros(0), np.zeros(0)
        layout = self.predictor.layout
        if layout == "table":
            return self.predictor.run({"features": x[:, -1]})
        if layout == "track_window":
            return self.predictor.run({"x": x, "mask": m})
        order = np.argsort(np.asarray(sv_ids, dtype=str), kind="stable")
        p, e = self.predictor.run({"x": x[order][None], "mask": m[order][None]})
        out_p, out_e = np.empty(s), np.empty(s)
        out_p[order], out_e[order] = p[0], e[0]
        return out_p, out_e


def predictions_frame(features_df: pd.DataFrame, p_nlos, err, model_id: str) -> pd.DataFrame:
    """A PREDICTIONS table (``time_gps_s, sv_id, p_nlos, pr_error_pred_m, model_id``)."""
    p = np.asarray(p_nlos, np.float64).reshape(-1)
    e = np.asarray(err, np.float64).reshape(-1)
    if len(p) != len(features_df) or len(e) != len(features_df):
        raise ValueError(f"{len(features_df)} feature rows but {len(p)} p_nlos and {len(e)} "
                         f"errors")
    out = pd.DataFrame({
        "time_gps_s": features_df["time_gps_s"].to_numpy(np.float64),
        "sv_id": features_df["sv_id"].astype(str).to_numpy(object),
        "p_nlos": p, "pr_error_pred_m": e,
        "model_id": np.full(len(p), str(model_id), dtype=object),
    })
    return PREDICTIONS.validate(out, where="predictions_frame")


def gnssfgo_csv(predictions: pd.DataFrame, threshold: float = 0.5,
                prn_style: str = "sv_id") -> str:
    """CSV text ``tow,prn,isLOS``: GPS time of week (s), the satellite and 1 for LOS
    (``p_nlos < threshold``) / 0 for NLOS, sorted by time then satellite.

    ``prn_style``: ``"sv_id"`` writes ``G05``; ``"number"`` writes the bare PRN ``5``
    (ambiguous across constellations).
    """
    if prn_style not in ("sv_id", "number"):
        raise ValueError(f"prn_style must be 'sv_id' or 'number', got {prn_style!r}")
    df = predictions.sort_values(["time_gps_s", "sv_id"], kind="stable")
    tow = np.mod(df["time_gps_s"].to_numpy(np.float64), SECONDS_PER_WEEK)
    sv = df["sv_id"].astype(str)
    prn = sv.str[1:].astype(int).astype(str) if prn_style == "number" else sv
    is_los = (df["p_nlos"].to_numpy(np.float64) < threshold).astype(int)
    lines = ["tow,prn,isLOS"]
    lines += [f"{t:.3f},{p},{v}" for t, p, v in zip(tow, prn, is_los)]
    return "\n".join(lines) + "\n"
