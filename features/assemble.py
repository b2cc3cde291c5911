"""The labelled feature table: observations (with least-squares residuals) joined with labels,
tagged with dataset and sequence, cleaned of rows a model cannot use."""

from __future__ import annotations

import numpy as np
import pandas as pd

from .feature_sets import INVARIANT_COLUMNS
from .invariant import InvariantFeatureState, invariant_features
from .labels import error_statistics
from .schemas import FEATURE_NAMES, FEATURES, LABELS, OBSERVATIONS
from .sequences import assign_sequences

_KEYS = ["time_gps_s", "sv_id"]
_CARRIED = ("true_nlos", "true_pr_error_m")


#: dataset properties a features table may carry (one value per dataset)
PROPERTIES = ("receiver", "place", "city", "drive")


def build_features(observations: pd.DataFrame, labels: pd.DataFrame, dataset: str,
                   sequences=None, relative_to: float | None = None,
                   properties: dict | None = None, positions: pd.DataFrame | None = None,
                   invariant_state: InvariantFeatureState | None = None) -> pd.DataFrame:
    """FEATURES table from ``observations`` (needs ``residual_ls_m``, ``rss_ls_m``) and
    ``labels`` (LABELS schema), joined on (time_gps_s, sv_id).

    The receiver-invariant columns (``features.invariant``) are computed from every
    observation of the receiver, labelled or not, epoch by epoch; ``positions`` (the WLS
    table) gives the direction of travel; ``invariant_state`` continues the state of the
    previous time chunk of the same drive.
    ``sequences``: named windows for :func:`assign_sequences` (None: every row in ``'all'``).
    ``properties``: the dataset's ``receiver`` / ``place`` / ``city`` (columns of every row).
    Carries ``true_nlos``, ``true_pr_error_m`` and the given ``nlos`` (as ``nlos_given``) when
    present. Rows without a label or with a non-finite feature are dropped; the counts are in
    ``attrs["report"]``. Sorted by time, then satellite.
    """
    missing = [c for c in ("residual_ls_m", "rss_ls_m") if c not in observations.columns]
    if missing:
        raise ValueError(f"observations lack {missing}: run the least-squares step first")
    obs = OBSERVATIONS.validate(observations, where="build_features: observations")
    lab = LABELS.validate(labels, where="build_features: labels")

    cols = _KEYS + ["gnss", *[c for c in FEATURE_NAMES if c not in _KEYS]]
    cols += [c for c in _CARRIED if c in obs.columns]
    left = obs[cols].copy()
    inv = invariant_features(obs, positions, state=invariant_state)
    for c in INVARIANT_COLUMNS:
        left[c] = inv[c].to_numpy()
    if "nlos" in obs.columns:
        left["nlos_given"] = obs["nlos"].astype(np.int8)
    right = lab[_KEYS + ["pr_error_m", "is_nlos", "label_rule"]]
    merged = left.merge(right, on=_KEYS, how="left", validate="one_to_one", indicator=True)
    has_label = (merged.pop("_merge") == "both").to_numpy()

    checked = (*FEATURE_NAMES, *INVARIANT_COLUMNS)
    feat = merged[list(checked)].to_numpy(dtype=np.float64)
    finite = np.isfinite(feat)
    bad_feature = ~finite.all(axis=1) & has_label
    keep = has_label & ~bad_feature
    report = {
        "rows_in": int(len(obs)),
        "rows_out": int(keep.sum()),
        "dropped_unlabelled": int((~has_label).sum()),
        "dropped_nonfinite_feature": int(bad_feature.sum()),
        "nonfinite_by_feature": {name: int((~finite[has_label, j]).sum())
                                 for j, name in enumerate(checked)},
        "labels_without_observation": int(len(lab) - has_label.sum()),
    }
    out = merged[keep].copy()
    out["is_nlos"] = out["is_nlos"].astype(bool)
    out["dataset"] = str(dataset)
    out["sequence"] = assign_sequences(out["time_gps_s"].to_numpy(), sequences,
                                       relative_to=relative_to)
    for key, value in (properties or {}).items():
        if key not in PROPERTIES:
            raise ValueError(f"unknown dataset property '{key}' (known: {list(PROPERTIES)})")
        out[key] = str(value)
    order = [c for c in FEATURES.names if c in out.columns]
    out = out[order].sort_values(_KEYS, kind="stable").reset_index(drop=True)
    out = FEATURES.validate(out, where=f"build_features({dataset})")
    out.attrs["report"] = report
    return out


def feature_summary(features: pd.DataFrame) -> dict:
    """Counts and label / error statistics of a FEATURES table (for reports and manifests)."""
    f = features
    summary = {
        "epochs": int(f["time_gps_s"].nunique()),
        "sat_epochs": int(len(f)),
        "satellites": int(f["sv_id"].nunique()),
        "nlos_fraction": float(f["is_nlos"].mean()) if len(f) else float("nan"),
        "by_rule": {str(k): int(v) for k, v in f["label_rule"].value_counts().sort_index().items()},
        "by_sequence": {str(k): int(v)
                        for k, v in f["sequence"].value_counts().sort_index().items()},
        "datasets": sorted(map(str, f["dataset"].unique())),
        "error": error_statistics(f["pr_error_m"].to_numpy(), f["gnss"].to_numpy(),
                                  is_nlos=f["is_nlos"].to_numpy()),
    }
    for key in PROPERTIES:
        if key in f.columns:
            summary[key] = sorted(map(str, f[key].unique()))
    if "true_nlos" in f.columns and len(f):
        summary["true_nlos_fraction"] = float(f["true_nlos"].mean())
    return summary
