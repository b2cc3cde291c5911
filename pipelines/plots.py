"""PNG figures of the training and evaluation stages (matplotlib, non-interactive Agg backend).

Every function returns the PNG bytes, so callers write them atomically and log them.
Conventions for every figure: axis labels carry units in brackets, legends sit outside the
data (:func:`legend_outside`), and a localizer variant has one colour and line style in every
figure (:func:`variant_style`).
"""

from __future__ import annotations

import hashlib
import io
import re

import numpy as np

from gnss_outliers.features.lazy import lazy_module

# matplotlib loads with the first figure; pyplot after the backend is chosen (pyplot())
matplotlib = lazy_module("matplotlib")
plt_module = lazy_module("matplotlib.pyplot")
patches = lazy_module("matplotlib.patches")
ticker = lazy_module("matplotlib.ticker")

#: one colour per noise-model family (tab10 / tab20 entries), the same in every figure
FAMILY_COLOURS = {
    "gaussian": "#7f7f7f", "fair": "#1f77b4", "cauchy": "#ff7f0e", "gm": "#2ca02c",
    "welsch": "#d62728", "huber": "#9467bd", "tukey": "#8c564b", "lcauchy": "#e377c2",
    "gmm": "#17becf", "mhgmm": "#bcbd22", "mhgmm_mpma": "#aec7e8", "msm_vbi": "#98df8a",
    "mm_vbi": "#ffbb78",
}
#: learned models: one colour per model kind; the strategy sets the line style
MODEL_COLOURS = {
    "cn0_threshold": "#393b79", "elevation_threshold": "#637939", "svm": "#8c6d31",
    "svm_balanced": "#843c39", "xgboost": "#7b4173", "lstm": "#3182bd", "te_lstm": "#e6550d",
}
STRATEGY_STYLES = {"exclude": "-", "inflate": "--", "correct": ":", "prior": "-."}
GROUND_TRUTH_STYLE = {"color": "black", "linewidth": 2.0, "linestyle": "-"}


def _shade(hex_colour: str, factor: float) -> str:
    """``hex_colour`` mixed towards white by ``1 - factor`` (1: unchanged)."""
    rgb = np.array([int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)], float)
    rgb = 255 - (255 - rgb) * factor
    return "#" + "".join(f"{int(round(c)):02x}" for c in rgb)


def variant_style(label: str) -> dict:
    """Matplotlib line style of a localizer variant label (``gaussian``, ``cauchy_95``,
    ``xgboost:exclude/lcauchy_50``): the same in every figure. Kernels share their family's
    colour, lighter for lower efficiency; learned rows take their model's colour and their
    strategy's dash pattern."""
    if ":" in label:
        model, rest = label.split(":", 1)
        strategy = rest.split("/", 1)[0]
        colour = MODEL_COLOURS.get(model.split("@")[0].split("-")[0], _hashed(model))
        return {"color": colour, "linestyle": STRATEGY_STYLES.get(strategy, "-")}
    if label in FAMILY_COLOURS:
        return {"color": FAMILY_COLOURS[label], "linestyle": "-"}
    m = re.fullmatch(r"([a-z]+)_(\d+)", label)
    if m and m.group(1) in FAMILY_COLOURS:
        eff = int(m.group(2))
        return {"color": _shade(FAMILY_COLOURS[m.group(1)], 1.0 - (95 - eff) / 100.0),
                "linestyle": "-"}
    return {"color": _hashed(label), "linestyle": "-"}


def _hashed(label: str) -> str:
    """A stable colour for a label no table names (same label, same colour)."""
    palette = list(FAMILY_COLOURS.values()) + list(MODEL_COLOURS.values())
    return palette[int(hashlib.sha256(label.encode()).hexdigest(), 16) % len(palette)]


def legend_outside(ax, fontsize: int = 7, **kw) -> None:
    """A legend to the right of the axes, clear of the data."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0,
              fontsize=fontsize, frameon=False, **kw)


def pyplot():
    """matplotlib's pyplot on the file-only Agg backend (chosen before pyplot loads)."""
    matplotlib.use("Agg", force=True)
    return plt_module


def _error_scatter(ax, e, ep) -> None:
    """Predicted vs true error (m) with the identity line, axes from the 0.5-99.5 %
    range of both, at least +-10 m."""
    ax.scatter(e, ep, s=3, alpha=0.3, linewidths=0)
    if len(e):
        lo, hi = np.nanpercentile(np.concatenate([e, ep]), [0.5, 99.5])
        lo, hi = min(lo, -10.0), max(hi, 10.0)
        ax.plot([lo, hi], [lo, hi], "k--", lw=0.8)
        ax.set_xlim(lo, hi)
        ax.set_ylim(lo, hi)


def png_bytes(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight", metadata={"Software": None})
    pyplot().close(fig)
    return buf.getvalue()


def confusion_counts(y_true, y_pred) -> np.ndarray:
    """2x2 counts, rows true (LOS, NLOS), columns predicted (LOS, NLOS)."""
    y = np.asarray(y_true, bool)
    yp = np.asarray(y_pred, bool)
    return np.array([[np.sum(~y & ~yp), np.sum(~y & yp)],
                     [np.sum(y & ~yp), np.sum(y & yp)]], dtype=np.int64)


def confusion_png(y_true, y_pred, title: str) -> bytes:
    plt = pyplot()
    cm = confusion_counts(y_true, y_pred)
    fig, ax = plt.subplots(figsize=(3.4, 3.0))
    rows = cm.sum(axis=1, keepdims=True)
    frac = np.divide(cm, rows, out=np.zeros(cm.shape), where=rows > 0)
    ax.imshow(frac, cmap="Blues", vmin=0, vmax=1)
    for i in range(2):
        for j in range(2):
            ax.text(j, i, f"{cm[i, j]}\n{frac[i, j]:.2f}", ha="center", va="center",
                    color="white" if frac[i, j] > 0.6 else "black", fontsize=9)
    ax.set_xticks([0, 1], ["LOS", "NLOS"])
    ax.set_yticks([0, 1], ["LOS", "NLOS"])
    ax.set_xlabel("predicted class")
    ax.set_ylabel("labelled class")
    ax.set_title(title, fontsize=9)
    return png_bytes(fig)


def error_scatter_png(err_true_m, err_pred_m, title: str, max_points: int = 20000,
                      seed: int = 0) -> bytes:
    """Predicted vs true pseudorange error (m) with the identity line."""
    plt = pyplot()
    e = np.asarray(err_true_m, np.float64)
    ep = np.asarray(err_pred_m, np.float64)
    if len(e) > max_points:
        idx = np.sort(np.random.default_rng(seed).choice(len(e), max_points, replace=False))
        e, ep = e[idx], ep[idx]
    fig, ax = plt.subplots(figsize=(3.8, 3.4))
    _error_scatter(ax, e, ep)
    ax.set_xlabel("true pseudorange error [m]")
    ax.set_ylabel("predicted error [m]")
    ax.set_title(title, fontsize=9)
    return png_bytes(fig)


def importance_png(names, means, stds, title: str) -> bytes:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(4.2, 0.35 * len(names) + 1.0))
    y = np.arange(len(names))
    ax.barh(y, means, xerr=stds, color="tab:blue", alpha=0.8)
    ax.set_yticks(y, list(names))
    ax.invert_yaxis()
    ax.axvline(0, color="k", lw=0.6)
    ax.set_xlabel("drop in NLOS F1 when permuted [-]")
    ax.set_title(title, fontsize=9)
    return png_bytes(fig)


def heatmap_png(values: np.ndarray, row_labels, col_labels, title: str,
                cbar_label: str = "NLOS F1", highlight=None) -> bytes:
    """Values in [0, 1] as a heat map; cells where ``highlight`` is True get a red frame
    (the in-distribution cells)."""
    plt = pyplot()
    v = np.asarray(values, np.float64)
    fig, ax = plt.subplots(figsize=(1.3 * v.shape[1] + 2.5, 0.42 * v.shape[0] + 1.4))
    im = ax.imshow(v, cmap="viridis", vmin=0, vmax=1, aspect="auto")
    if highlight is not None:
        for i, j in zip(*np.nonzero(np.asarray(highlight, bool))):
            ax.add_patch(patches.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, ec="red", lw=1.5))
    for i in range(v.shape[0]):
        for j in range(v.shape[1]):
            if np.isfinite(v[i, j]):
                ax.text(j, i, f"{v[i, j]:.2f}", ha="center", va="center", fontsize=8,
                        color="white" if v[i, j] < 0.55 else "black")
    ax.set_xticks(np.arange(v.shape[1]), list(col_labels), rotation=30, ha="right", fontsize=8)
    ax.set_yticks(np.arange(v.shape[0]), list(row_labels), fontsize=8)
    ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax, label=cbar_label, fraction=0.05)
    return png_bytes(fig)


def curves_png(history: dict[str, list[float]], title: str) -> bytes:
    """Per-epoch training curves (losses unitless, error metrics in metres), integer epochs."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(4.6, 3.0))
    for k, vals in history.items():
        ax.plot(np.arange(1, len(vals) + 1), vals, marker="o", ms=2.5, label=k)
    ax.xaxis.set_major_locator(ticker.MaxNLocator(integer=True))
    ax.set_xlabel("training epoch [-]")
    ax.set_ylabel("value [-] (loss), [m] (error)")
    legend_outside(ax)
    ax.set_title(title, fontsize=9)
    return png_bytes(fig)


def confusion_grid_png(counts: dict, rows, cols, title: str) -> bytes:
    """A grid of small confusion matrices: ``counts[(row, col)]`` is a 2x2 array (true x
    predicted, LOS then NLOS); missing cells stay blank."""
    plt = pyplot()
    fig, axes = plt.subplots(len(rows), len(cols), figsize=(1.7 * len(cols) + 1.2,
                                                            1.5 * len(rows) + 0.8),
                             squeeze=False)
    for i, r in enumerate(rows):
        for j, c in enumerate(cols):
            ax = axes[i][j]
            ax.set_xticks([])
            ax.set_yticks([])
            cm = counts.get((r, c))
            if cm is not None:
                cm = np.asarray(cm)
                tot = cm.sum(axis=1, keepdims=True)
                frac = np.divide(cm, tot, out=np.zeros(cm.shape), where=tot > 0)
                ax.imshow(frac, cmap="Blues", vmin=0, vmax=1)
                for a in range(2):
                    for b in range(2):
                        ax.text(b, a, f"{frac[a, b]:.2f}", ha="center", va="center", fontsize=7,
                                color="white" if frac[a, b] > 0.6 else "black")
            if i == 0:
                ax.set_title(str(c), fontsize=7)
            if j == 0:
                ax.set_ylabel(str(r), fontsize=7)
    fig.suptitle(title + "  (rows: label LOS/NLOS, columns: predicted LOS/NLOS)", fontsize=8)
    return png_bytes(fig)


def scatter_grid_png(panels, title: str) -> bytes:
    """Predicted vs true error panels: ``panels`` is a list of (title, e_true, e_pred)."""
    plt = pyplot()
    n = max(len(panels), 1)
    fig, axes = plt.subplots(1, n, figsize=(3.0 * n, 3.0), squeeze=False)
    for ax, (t, e, ep) in zip(axes[0], panels):
        e, ep = np.asarray(e, np.float64), np.asarray(ep, np.float64)
        _error_scatter(ax, e, ep)
        ax.set_title(t, fontsize=8)
        ax.set_xlabel("true pseudorange error [m]", fontsize=8)
    axes[0][0].set_ylabel("predicted error [m]", fontsize=8)
    fig.suptitle(title, fontsize=9)
    return png_bytes(fig)


def importance_grid_png(table, features, groups, title: str) -> bytes:
    """Grouped horizontal bars: ``table[(group, feature)] = (mean, std)``."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 0.5 * len(features) * max(len(groups), 1) ** 0.5 + 1.5))
    h = 0.8 / max(len(groups), 1)
    y = np.arange(len(features))
    for k, g in enumerate(groups):
        m = [table.get((g, f), (np.nan, 0.0))[0] for f in features]
        s = [table.get((g, f), (np.nan, 0.0))[1] for f in features]
        ax.barh(y + k * h, m, height=h, xerr=s, label=str(g), alpha=0.85)
    ax.set_yticks(y + 0.4 - h / 2, list(features), fontsize=8)
    ax.invert_yaxis()
    ax.axvline(0, color="k", lw=0.6)
    ax.set_xlabel("drop in NLOS F1 when permuted [-]")
    legend_outside(ax, fontsize=6)
    ax.set_title(title, fontsize=9)
    return png_bytes(fig)


def reliability_png(curves: dict, title: str) -> bytes:
    """Reliability diagram: per curve ``(mean_p, frac_nlos, count)`` over probability bins,
    the observed NLOS fraction against the mean predicted probability (marker area by the
    bin's rows); the diagonal is perfect calibration."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    ax.plot([0, 1], [0, 1], color="black", lw=0.8, ls=":", label="calibrated")
    for i, (label, (mp, fr, n)) in enumerate(curves.items()):
        n = np.asarray(n, np.float64)
        size = 8 + 120 * n / max(n.max(), 1)
        line = ax.plot(mp, fr, lw=1.2, ls="--" if label.endswith("OOD") else "-",
                       label=label)[0]
        ax.scatter(mp, fr, s=size, color=line.get_color(), alpha=0.6)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("mean predicted p_nlos [-]")
    ax.set_ylabel("observed NLOS fraction [-]")
    ax.grid(alpha=0.3)
    legend_outside(ax)
    ax.set_title(title, fontsize=9)
    return png_bytes(fig)
