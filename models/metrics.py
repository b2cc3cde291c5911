"""Classification and regression metrics for outlier predictors, and threshold tuning.

Classification: per class (LOS = negative, NLOS = positive) precision, recall and F1, plus
accuracy. A class never predicted has precision 0 (as in the paper's SVM row: NLOS recall
0.01). Regression: RMSE and MAE of the pseudorange error in metres, and the RMSE within bins
of the *true* error, so that a model that misses large negative errors shows it.
"""

from __future__ import annotations

import numpy as np

DEFAULT_ERROR_BINS_M = (-np.inf, -30.0, -10.0, -3.0, 3.0, 10.0, 30.0, np.inf)


def _prf(tp: int, fp: int, fn: int):
    p = tp / (tp + fp) if tp + fp else 0.0
    r = tp / (tp + fn) if tp + fn else 0.0
    f = 2 * p * r / (p + r) if p + r else 0.0
    return p, r, f


def classification_metrics(y_true, y_pred) -> dict:
    """Per-class precision/recall/F1/support and accuracy for boolean NLOS labels.

    Keys: ``los_precision``, ``los_recall``, ``los_f1``, ``nlos_precision``, ``nlos_recall``,
    ``nlos_f1``, ``accuracy``, ``n_los``, ``n_nlos``.
    """
    y = np.asarray(y_true, bool).reshape(-1)
    yp = np.asarray(y_pred, bool).reshape(-1)
    if y.shape != yp.shape:
        raise ValueError(f"y_true {y.shape} and y_pred {yp.shape} differ in length")
    tp = int(np.sum(y & yp))
    tn = int(np.sum(~y & ~yp))
    fp = int(np.sum(~y & yp))
    fn = int(np.sum(y & ~yp))
    out = {}
    for name, (a, b, c) in (("nlos", (tp, fp, fn)), ("los", (tn, fn, fp))):
        p, r, f = _prf(a, b, c)
        out[f"{name}_precision"], out[f"{name}_recall"], out[f"{name}_f1"] = p, r, f
    out["accuracy"] = (tp + tn) / len(y) if len(y) else 0.0
    out["n_los"], out["n_nlos"] = tn + fp, tp + fn
    return out


def average_precision(y_true, p) -> float:
    """Area under the NLOS precision-recall curve, as average precision (the mean of the
    precision at each NLOS row's rank); NaN without NLOS rows."""
    y = np.asarray(y_true, bool).reshape(-1)
    p = np.asarray(p, np.float64).reshape(-1)
    order = np.argsort(-p, kind="stable")
    ys = y[order]
    n_pos = int(ys.sum())
    if not n_pos:
        return float("nan")
    precision = np.cumsum(ys) / np.arange(1, len(ys) + 1)
    return float(np.sum(precision[ys]) / n_pos)


def regression_metrics(err_true, err_pred, bins=DEFAULT_ERROR_BINS_M) -> dict:
    """RMSE and MAE (m) overall and RMSE per true-error bin.

    Bin keys read ``rmse_bin_<lo>_<hi>`` (``-inf``/``inf`` at the ends) with ``n_bin_...``
    counts; an empty bin gives NaN.
    """
    e = np.asarray(err_true, np.float64).reshape(-1)
    ep = np.asarray(err_pred, np.float64).reshape(-1)
    if e.shape != ep.shape:
        raise ValueError(f"err_true {e.shape} and err_pred {ep.shape} differ in length")
    d = ep - e
    out = {"rmse_m": float(np.sqrt(np.mean(d ** 2))) if len(d) else float("nan"),
           "mae_m": float(np.mean(np.abs(d))) if len(d) else float("nan")}
    b = np.asarray(bins, np.float64)
    which = np.searchsorted(b, e, side="right") - 1
    for i in range(len(b) - 1):
        sel = which == i
        key = f"{_fmt(b[i])}_{_fmt(b[i + 1])}"
        out[f"rmse_bin_{key}"] = float(np.sqrt(np.mean(d[sel] ** 2))) if sel.any() else float("nan")
        out[f"n_bin_{key}"] = int(sel.sum())
    return out


def _fmt(v: float) -> str:
    if np.isinf(v):
        return "inf" if v > 0 else "-inf"
    return f"{v:g}"


def tune_threshold(y_true, p, metric: str = "nlos_f1", n_grid: int = 201):
    """The decision threshold on ``p`` maximising ``metric`` (a key of
    :func:`classification_metrics`) over a grid of quantiles of ``p`` and [0, 1].

    Returns ``(threshold, best_value)``. Ties go to the threshold nearest 0.5.
    """
    y = np.asarray(y_true, bool).reshape(-1)
    p = np.asarray(p, np.float64).reshape(-1)
    if not len(p):
        return 0.5, float("nan")
    cand = np.unique(np.concatenate([np.quantile(p, np.linspace(0, 1, n_grid)),
                                     np.linspace(0.0, 1.0, 101)]))
    if metric == "nlos_f1":  # vectorised F1 over all candidates
        order = np.argsort(-p)
        ps, ys = p[order], y[order]
        tp_cum = np.cumsum(ys)
        n_pos = int(y.sum())
        # number predicted positive at threshold c: count of p >= c
        k = np.searchsorted(-ps, -cand, side="right")
        tp = np.where(k > 0, tp_cum[np.maximum(k - 1, 0)], 0)
        prec = np.divide(tp, k, out=np.zeros(len(k)), where=k > 0)
        rec = tp / n_pos if n_pos else np.zeros(len(k))
        vals = np.divide(2 * prec * rec, prec + rec, out=np.zeros(len(k)), where=prec + rec > 0)
    else:
        vals = np.array([classification_metrics(y, p >= c)[metric] for c in cand])
    best = vals.max()
    ties = cand[np.isclose(vals, best, rtol=0, atol=1e-12)]
    thr = float(ties[np.argmin(np.abs(ties - 0.5))])
    return thr, float(best)


def evaluate(y_true, p, err_true, err_pred, threshold: float = 0.5) -> dict:
    """All metrics at ``threshold`` in one flat dict (plus ``threshold``)."""
    out = classification_metrics(y_true, np.asarray(p) >= threshold)
    out.update(regression_metrics(err_true, err_pred))
    out["threshold"] = float(threshold)
    return out
