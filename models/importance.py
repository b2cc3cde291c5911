"""Permutation feature importance for every model, deep ones included.

The model's encoded inputs (``model.encode``) are permuted, so each model sees exactly what
it would see on real data with one feature scrambled:

- ``table`` (N, F): feature f is permuted across rows;
- ``track_window`` (N, T, F): the whole window of feature f moves with one sample — sample i
  receives sample pi(i)'s sequence of f (mask and other features stay), so the temporal
  pattern is kept and only the link to the sample is broken;
- ``epoch_set`` (E, S, T, F): the same over all real (epoch, satellite) slots.

Importance = score(original) - score(permuted) for scores where higher is better
(``nlos_f1`` at the model's threshold by default; ``neg_rmse_m`` for the error), reported
as mean and standard deviation over ``n_repeats`` seeded permutations.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .base import LABEL_COLUMN, TARGET_COLUMN
from .metrics import classification_metrics, regression_metrics

SCORES = ("nlos_f1", "accuracy", "neg_rmse_m", "neg_mae_m")


def _score(name, y, e, p, ep, thr):
    if name in ("nlos_f1", "accuracy"):
        return classification_metrics(y, p >= thr)[name]
    r = regression_metrics(e, ep, bins=(-np.inf, np.inf))
    return -r["rmse_m"] if name == "neg_rmse_m" else -r["mae_m"]


def _permute_feature(arrays: dict, rows, j: int, rng) -> dict:
    out = dict(arrays)
    if "features" in arrays:
        x = arrays["features"].copy()
        x[:, j] = x[rng.permutation(len(x)), j]
        out["features"] = x
        return out
    x = arrays["x"].copy()
    if rows is None:  # (N, T, F)
        perm = rng.permutation(len(x))
        x[..., j] = x[perm][..., j]
        # keep padding zero where the receiving sample has no data
        x[..., j] *= arrays["mask"]
    else:  # (E, S, T, F): permute over real slots
        v = np.nonzero(rows >= 0)
        src = rng.permutation(len(v[0]))
        seq = x[v[0], v[1], :, j]
        x[v[0], v[1], :, j] = seq[src] * arrays["mask"][v[0], v[1]]
    out["x"] = x
    return out


def permutation_importance(model, df: pd.DataFrame, n_repeats: int = 5, seed: int = 0,
                           scores=("nlos_f1", "neg_rmse_m")) -> pd.DataFrame:
    """One row per (score, feature): ``baseline``, ``importance_mean``, ``importance_std``,
    ``n_repeats``. ``df`` is a labelled FEATURES table (use held-out rows)."""
    bad = [s for s in scores if s not in SCORES]
    if bad:
        raise ValueError(f"unknown score(s) {bad}; known: {list(SCORES)}")
    if n_repeats < 1:
        raise ValueError("n_repeats must be >= 1")
    y = df[LABEL_COLUMN].to_numpy(bool)
    e = df[TARGET_COLUMN].to_numpy(np.float64)
    thr = float(model.threshold_)
    arrays, rows = model.encode(df)
    p0, ep0 = model.predict_encoded(arrays, rows, len(df))
    base = {s: _score(s, y, e, p0, ep0, thr) for s in scores}
    rng = np.random.default_rng(seed)
    records = []
    drops = {(s, f): [] for s in scores for f in model.feature_names_}
    for _ in range(n_repeats):
        for j, f in enumerate(model.feature_names_):
            pa = _permute_feature(arrays, rows, j, rng)
            p, ep = model.predict_encoded(pa, rows, len(df))
            for s in scores:
                drops[(s, f)].append(base[s] - _score(s, y, e, p, ep, thr))
    for (s, f), d in drops.items():
        d = np.asarray(d)
        records.append({"score": s, "feature": f, "baseline": base[s],
                        "importance_mean": float(d.mean()),
                        "importance_std": float(d.std(ddof=1)) if len(d) > 1 else 0.0,
                        "n_repeats": int(n_repeats)})
    return pd.DataFrame.from_records(records)
