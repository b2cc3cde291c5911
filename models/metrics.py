"""Classification and regression metrics for outlier predictors, and threshold tuning.

Classification: per class (LOS = negative, NLOS = positive) precision, recall and F1, plus
accuracy. A class never predicted has precision 0 (as in the paper's SVM row: NLOS recall
0.01). Ranking: the area under the NLOS precision-recall curve (average precision).
Calibration: the expected calibration error over equal-width probability bins and the
reliability curve behind it. Regression: RMSE and MAE of the pseudorange error in metres, and
the RMSE within bins of the *true* error, so that a model that misses large negative errors
shows it.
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


def reliability_curve(y_true, p, n_bins: int = 10) -> dict:
    """Per equal-width bin of ``p`` over [0, 1]: ``count``, ``mean_p`` (the mean predicted
    probability) and ``frac_nlos`` (the observed NLOS fraction); NaN in empty bins."""
    y = np.asarray(y_true, bool).reshape(-1)
    p = np.asarray(p, np.float64).reshape(-1)
    if y.shape != p.shape:
        raise ValueError(f"y_true {y.shape} and p {p.shape} differ in length")
    if n_bins < 1:
        raise ValueError(f"n_bins must be >= 1, got {n_bins}")
    idx = np.clip((p * n_bins).astype(np.int64), 0, n_bins - 1)
    count = np.bincount(idx, minlength=n_bins).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_p = np.bincount(idx, p, minlength=n_bins) / count
        frac = np.bincount(idx, y.astype(np.float64), minlength=n_bins) / count
    return {"edges": np.linspace(0.0, 1.0, n_bins + 1), "count": count.astype(np.int64),
            "mean_p": mean_p, "frac_nlos": frac}


def expected_calibration_error(y_true, p, n_bins: int = 10) -> float:
    """Sum over equal-width bins of (rows in bin / rows) x |observed NLOS fraction - mean
    predicted probability|; 0 for perfectly calibrated probabilities, NaN without rows."""
    r = reliability_curve(y_true, p, n_bins)
    n = r["count"].sum()
    if not n:
        return float("nan")
    ok = r["count"] > 0
    return float(np.sum(r["count"][ok] * np.abs(r["frac_nlos"][ok] - r["mean_p"][ok])) / n)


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


def large_error_metrics(err_true, err_pred, large_m: float = 10.0) -> dict:
    """How a regression does on the large errors (``|err_true| > large_m``): the fraction
    with the right sign (``sign_accuracy_large``), within half the true magnitude of it
    (``magnitude_accuracy_large``: ``||pred| - |true|| <= |true| / 2``), their RMSE, each for
    the large positive and negative errors too, and their count. NaN where none."""
    e = np.asarray(err_true, np.float64).reshape(-1)
    ep = np.asarray(err_pred, np.float64).reshape(-1)
    out = {}
    for tag, sel in (("large", np.abs(e) > large_m), ("large_pos", e > large_m),
                     ("large_neg", e < -large_m)):
        n = int(sel.sum())
        out[f"n_{tag}"] = n
        if not n:
            out.update({f"sign_accuracy_{tag}": float("nan"),
                        f"magnitude_accuracy_{tag}": float("nan"),
                        f"rmse_m_{tag}": float("nan")})
            continue
        t, q = e[sel], ep[sel]
        out[f"sign_accuracy_{tag}"] = float(np.mean(np.sign(q) == np.sign(t)))
        out[f"magnitude_accuracy_{tag}"] = float(np.mean(np.abs(np.abs(q) - np.abs(t))
                                                         <= 0.5 * np.abs(t)))
        out[f"rmse_m_{tag}"] = float(np.sqrt(np.mean((q - t) ** 2)))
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


def expected_f1_threshold(p) -> tuple[float, float]:
    """``(threshold, expected F1)``: the decision threshold that maximises the F1 expected
    when ``p`` are calibrated probabilities of NLOS, without labels: predicting the k most
    probable rows NLOS gives E[TP] = the sum of their p and E[positives] = the sum of all p,
    so E[F1] ~ 2 E[TP] / (k + E[positives]). (NaN, NaN) without rows."""
    p = np.sort(np.asarray(p, np.float64).reshape(-1))[::-1]
    if not len(p):
        return float("nan"), float("nan")
    tp = np.cumsum(p)
    f1 = 2.0 * tp / (np.arange(1, len(p) + 1) + tp[-1])
    i = int(np.argmax(f1))
    return float(p[i]), float(f1[i])


def causal_thresholds(time_gps_s, p, initial: float, window_rows: int = 5000,
                      min_rows: int = 500) -> np.ndarray:
    """Per row, the :func:`expected_f1_threshold` of the predictions of the same receiver
    up to and including its epoch (at most the last ``window_rows``), or ``initial`` (the
    model's own threshold) until ``min_rows`` predictions have been seen: a decision
    threshold that follows the target's NLOS rate without its labels, causally."""
    t = np.asarray(time_gps_s, np.float64).reshape(-1)
    p = np.asarray(p, np.float64).reshape(-1)
    order = np.argsort(t, kind="stable")
    ts, ps = t[order], p[order]
    out = np.full(len(p), float(initial))
    bounds = np.flatnonzero(np.r_[True, ts[1:] != ts[:-1], True]) if len(ts) else [0]
    for a, b in zip(bounds[:-1], bounds[1:]):
        if b >= min_rows:
            out[order[a:b]] = expected_f1_threshold(ps[max(0, b - window_rows):b])[0]
    return out


def evaluate(y_true, p, err_true, err_pred, threshold: float = 0.5) -> dict:
    """All metrics at ``threshold`` in one flat dict (plus ``threshold``), with the NLOS
    PR-AUC (``nlos_pr_auc``) and the expected calibration error (``ece``) of ``p``."""
    out = classification_metrics(y_true, np.asarray(p) >= threshold)
    out["nlos_pr_auc"] = average_precision(y_true, p)
    out["ece"] = expected_calibration_error(y_true, p)
    out.update(regression_metrics(err_true, err_pred))
    out["threshold"] = float(threshold)
    return out
