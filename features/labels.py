"""NLOS / outlier labels per satellite-epoch, and statistics to report how labels stand.

Rule per row, first that applies:

1. ``'dataset'``: the observations carry the dataset's own label (``nlos`` in {0, 1}; -1 or
   missing means unknown and falls through).
2. ``'synthetic_truth'``: a synthetic drive carries ``true_nlos``.
3. ``'threshold_<X>m'``: ``|pr_error_m| > X``, where ``pr_error_m`` is the measured minus the
   modelled pseudorange from the reference solution (receiver clock removed).

Rows that no rule can decide (no given label and no finite ``pr_error_m``) are dropped and
counted in ``labels.attrs["report"]``.

Why the default threshold is 15 m
---------------------------------
Only a few files carry real NLOS labels, so most labels come from thresholding the error of
each pseudorange against the reference solution. The threshold should sit well above the
error of line-of-sight signals, give NLOS rates near those of city-model labels, and above
all agree with real labels where they exist.

- Line-of-sight noise: with the C/N0 variance model fitted on UrbanNav TST,
  sigma^2 = 1 + 5.6e4 * 10^(-C/N0/10) m^2, a 40 dB-Hz signal has sigma = 2.6 m and a 35 dB-Hz
  one 4.3 m: 15 m is 5.8 and 3.5 sigma. The reference solution itself is good to a few metres
  in the canyon; a threshold of a few metres turns that into label noise.
- Rates: on TST 29 % of pseudoranges are off by more than 10 m and 12 % by more than 30 m;
  on Berlin 45-51 % and 22-25 %. The paper's Hong Kong labels are 39 % NLOS, Aachen 22 %.
  Any threshold from 10 to 30 m lands in that range.
- Agreement with real labels: on the smartLoc raw excerpt (493 city-model labels, 45 % NLOS,
  joined onto the libRSF pseudoranges; errors against ground truth with a per-epoch median
  clock per constellation) threshold labels score, as threshold -> agreement / Cohen's kappa /
  F1 / precision / recall: 5 m 0.60/0.21/0.62/0.54/0.73; 10 m 0.73/0.46/0.68/0.74/0.64;
  15 m 0.80/0.59/0.74/0.92/0.62; 20 m 0.82/0.62/0.75/0.97/0.61; 30 m 0.82/0.61/0.74/1.00/0.59.
  Kappa rises steeply up to 15 m and is flat beyond: 15 m is the knee. About 40 % of the
  city-model NLOS signals are within a few metres (no threshold finds them), while below
  15 m LOS signals with a biased clock start to count as NLOS.

So ``threshold_m = 15``: the smallest threshold on the agreement plateau, keeping the most
recall of moderately reflected signals. The sample is small (31 epochs of one street) and
the clock there is a median, not the reference solution; the rule is kept in every row and
:func:`label_agreement` reports the figures again wherever real labels exist.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from .schemas import LABELS

DEFAULT_THRESHOLD_M = 15.0


@dataclass(frozen=True)
class LabelSettings:
    """How labels are decided.

    ``threshold_m``: |pr_error_m| above which a pseudorange counts as NLOS (m).
    ``source``: ``'auto'`` (dataset, then synthetic truth, then threshold) or
    ``'threshold'`` (ignore given and synthetic labels).
    """

    threshold_m: float = DEFAULT_THRESHOLD_M
    source: str = "auto"

    def __post_init__(self):
        if not (np.isfinite(self.threshold_m) and self.threshold_m > 0):
            raise ValueError(f"threshold_m must be a positive number, got {self.threshold_m}")
        if self.source not in ("auto", "threshold"):
            raise ValueError(f"source must be 'auto' or 'threshold', got {self.source!r}")

    @property
    def threshold_rule(self) -> str:
        return f"threshold_{self.threshold_m:g}m"


def threshold_labels(pr_error_m, threshold_m: float = DEFAULT_THRESHOLD_M) -> np.ndarray:
    """``|pr_error_m| > threshold_m`` as bool (NaN gives False; callers drop NaN rows)."""
    e = np.asarray(pr_error_m, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return np.abs(e) > threshold_m


def make_labels(observations: pd.DataFrame, pr_error_m, settings: LabelSettings | None = None
                ) -> pd.DataFrame:
    """Labels table (LABELS schema) for ``observations``.

    ``pr_error_m``: array-like aligned row by row with ``observations`` (m), or ``None`` to use
    an ``observations['pr_error_m']`` column. The returned frame keeps the observations' row
    order; undecidable rows are dropped and counted in ``attrs["report"]``.
    """
    settings = settings or LabelSettings()
    n = len(observations)
    if pr_error_m is None:
        if "pr_error_m" not in observations.columns:
            raise ValueError("pr_error_m not given and observations have no 'pr_error_m' column")
        err = observations["pr_error_m"].to_numpy(dtype=np.float64)
    else:
        err = np.asarray(pr_error_m, dtype=np.float64).reshape(-1)
    if err.shape[0] != n:
        raise ValueError(f"pr_error_m has {err.shape[0]} values for {n} observations")

    is_nlos = threshold_labels(err, settings.threshold_m)
    rule = np.full(n, settings.threshold_rule, dtype=object)
    decided = np.isfinite(err)

    if settings.source == "auto":
        if "true_nlos" in observations.columns:
            t = observations["true_nlos"]
            has = t.notna().to_numpy()
            is_nlos = np.where(has, t.fillna(False).astype(bool).to_numpy(), is_nlos)
            rule[has] = "synthetic_truth"
            decided |= has
        if "nlos" in observations.columns:
            g = pd.to_numeric(observations["nlos"], errors="coerce").to_numpy(dtype=np.float64)
            has = (g == 0) | (g == 1)
            is_nlos = np.where(has, g == 1, is_nlos)
            rule[has] = "dataset"
            decided |= has

    out = pd.DataFrame({
        "time_gps_s": observations["time_gps_s"].to_numpy(dtype=np.float64),
        "sv_id": observations["sv_id"].to_numpy(dtype=object),
        "pr_error_m": err,
        "is_nlos": is_nlos.astype(bool),
        "label_rule": rule,
    })
    out = out[decided].reset_index(drop=True)
    out = LABELS.validate(out, where="make_labels")
    rules, counts = np.unique(out["label_rule"].to_numpy(dtype=str), return_counts=True)
    out.attrs["report"] = {
        "rows_in": int(n),
        "rows_labelled": int(len(out)),
        "rows_undecided": int(n - len(out)),
        "by_rule": {str(r): int(c) for r, c in zip(rules, counts)},
        "threshold_m": float(settings.threshold_m),
        "nlos_fraction": float(out["is_nlos"].mean()) if len(out) else float("nan"),
    }
    return out


def label_agreement(is_nlos_a, is_nlos_b) -> dict:
    """How labels ``a`` (e.g. threshold) agree with reference labels ``b`` (e.g. the dataset's).

    Returns confusion counts with ``b`` as the truth (tp: both NLOS, fp: a NLOS, b LOS, ...),
    ``agreement`` (fraction equal), Cohen's ``kappa``, and ``precision``, ``recall``, ``f1`` of
    ``a``'s NLOS class. Undefined ratios (0/0) are NaN.
    """
    a = np.asarray(is_nlos_a).astype(bool).reshape(-1)
    b = np.asarray(is_nlos_b).astype(bool).reshape(-1)
    if a.shape != b.shape:
        raise ValueError(f"label arrays differ in length: {a.size} vs {b.size}")
    n = a.size
    tp = int(np.sum(a & b))
    fp = int(np.sum(a & ~b))
    fn = int(np.sum(~a & b))
    tn = int(np.sum(~a & ~b))

    def ratio(num, den):
        return float(num) / den if den else float("nan")

    po = ratio(tp + tn, n)
    pe = ratio((tp + fp) * (tp + fn) + (fn + tn) * (fp + tn), n * n)
    kappa = ratio(po - pe, 1.0 - pe) if n and pe != 1.0 else float("nan")
    precision = ratio(tp, tp + fp)
    recall = ratio(tp, tp + fn)
    f1 = ratio(2 * tp, 2 * tp + fp + fn)
    return {"n": n, "tp": tp, "fp": fp, "fn": fn, "tn": tn, "agreement": po, "kappa": kappa,
            "precision": precision, "recall": recall, "f1": f1,
            "positive_rate_a": ratio(tp + fp, n), "positive_rate_b": ratio(tp + fn, n)}


def _stats(err: np.ndarray, nlos: np.ndarray) -> dict:
    a = np.abs(err)
    n = a.size
    if n == 0:
        nan = float("nan")
        return {"n": 0, "nlos_fraction": nan, "pr_error_abs_p50_m": nan,
                "pr_error_abs_p95_m": nan, "fraction_abs_error_gt_10m": nan,
                "fraction_abs_error_gt_30m": nan}
    return {
        "n": int(n),
        "nlos_fraction": float(np.mean(nlos)),
        "pr_error_abs_p50_m": float(np.percentile(a, 50)),
        "pr_error_abs_p95_m": float(np.percentile(a, 95)),
        "fraction_abs_error_gt_10m": float(np.mean(a > 10.0)),
        "fraction_abs_error_gt_30m": float(np.mean(a > 30.0)),
    }


def error_statistics(pr_error_m, gnss, is_nlos=None,
                     threshold_m: float = DEFAULT_THRESHOLD_M) -> dict:
    """Pseudorange-error statistics, overall and per constellation (``per_gnss``).

    NaN errors are left out. ``nlos_fraction`` is the share of ``is_nlos`` when given, else of
    ``|pr_error_m| > threshold_m``.
    """
    err = np.asarray(pr_error_m, dtype=np.float64).reshape(-1)
    g = np.asarray(gnss, dtype=object).reshape(-1)
    if g.shape != err.shape:
        raise ValueError(f"gnss has {g.size} values for {err.size} errors")
    nlos = (threshold_labels(err, threshold_m) if is_nlos is None
            else np.asarray(is_nlos).astype(bool).reshape(-1))
    if nlos.shape != err.shape:
        raise ValueError(f"is_nlos has {nlos.size} values for {err.size} errors")
    ok = np.isfinite(err)
    out = _stats(err[ok], nlos[ok])
    out["n_nan"] = int(np.sum(~ok))
    out["per_gnss"] = {str(k): _stats(err[ok & (g == k)], nlos[ok & (g == k)])
                       for k in sorted(set(g[ok].tolist()), key=str)}
    return out
