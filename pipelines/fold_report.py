"""The out-of-distribution fold report: Markdown sections and figures from the tables of
``pipelines.folds`` (no job runs here)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from gnss_outliers.features.feature_sets import feature_set
from gnss_outliers.features.lazy import lazy_module

from .folds import (BEST_ORACLE, DECISIONS, ORACLE, PROBE, aims, generalisation_statement,
                    model_label, per_dataset_ood, pooled_ood)

plots = lazy_module("gnss_outliers.pipelines.plots")  # matplotlib, for the figures only


def fold_figures(tables: dict[str, pd.DataFrame]) -> dict[str, bytes]:
    """A heat map of OOD F1 per fold and the reliability diagrams (ID and OOD, pooled over
    the folds) per model."""
    figs = {}
    pooled = pooled_ood(tables["folds"])
    if len(pooled):
        pooled = pooled.assign(label=[model_label(m, f) for m, f in
                                      zip(pooled["model"], pooled["feature_set"])],
                               fold=pooled["axis"] + "=" + pooled["held_out"])
        pooled = pooled[pooled["model"] != BEST_ORACLE]
        t = pooled.pivot_table(index="label", columns="fold", values="f1", aggfunc="first")
        figs["fold_ood_f1.png"] = plots.heatmap_png(
            t.to_numpy(), list(t.index), list(t.columns),
            "NLOS F1 on the held-out group (rows: model [feature set])")
    rel = tables["reliability"]
    if len(rel):
        for model, g in rel.groupby("model", sort=True):
            curves = {}
            for (fs, kind), h in g.groupby(["feature_set", "test_kind"], sort=True):
                agg = h.groupby("bin")[["count", "sum_p", "sum_nlos"]].sum()
                ok = agg["count"] > 0
                curves[f"{fs} {kind}"] = (
                    (agg["sum_p"][ok] / agg["count"][ok]).to_numpy(),
                    (agg["sum_nlos"][ok] / agg["count"][ok]).to_numpy(),
                    agg["count"][ok].to_numpy())
            figs[f"reliability_{model}.png"] = plots.reliability_png(
                curves, f"{model}: reliability, pooled over the folds")
    return figs


def _md(df: pd.DataFrame, nd: int = 3) -> str:
    def cell(v):
        if isinstance(v, (float, np.floating)):
            return "n/a" if not np.isfinite(v) else f"{v:.{nd}f}"
        return str(v)
    cols = [str(c) for c in df.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(cell(v) for v in r) + " |" for r in df.itertuples(index=False)]
    return "\n".join(lines)


def fold_report(tables: dict[str, pd.DataFrame], figures: dict[str, bytes]) -> list[str]:
    """The markdown lines of the out-of-distribution part of the report."""
    pooled = pooled_ood(tables["folds"])
    if pooled.empty:
        return []
    lines = ["## Out of distribution: receiver, place, city, and cells", "",
             generalisation_statement(pooled), ""]
    lines += _fold_sets(tables)
    lines += _cells(tables, pooled)
    for column, how in DECISIONS.items():
        lines += [f"### Aims, deciding at {how}", ""]
        lines += _aim_lines(aims(pooled, column, tables["folds"])) + [""]
    lines += _fold_tables(pooled, tables, figures)
    return lines


def _fold_sets(tables: dict) -> list[str]:
    fs = tables.get("fold_sets", pd.DataFrame())
    if fs.empty:
        return []
    show = fs.assign(fold=fs["axis"] + "=" + fs["held_out"])[
        ["fold", "held_out_datasets", "train_datasets", "excluded_datasets"]]
    return ["### The folds: what each trains and tests on", "",
            "No training dataset shares a drive with a held-out one: `excluded_datasets` are "
            "those of another group left out because they do (a cell also leaves out every "
            "dataset of its receiver). Every drive is cut by time: training, validation (the "
            "threshold and calibration), test (the ID scores), with a guard gap between.", "",
            _md(show.replace("", "-")), ""]


def _cells(tables: dict, pooled: pd.DataFrame) -> list[str]:
    cells = pooled[pooled["axis"] == "cell"]
    if cells.empty:
        return []
    pre = cells[cells["preregistered"].astype(bool)]
    if pre.empty:
        return []
    label = model_label(pre["model"].iloc[0], pre["feature_set"].iloc[0])
    col = lambda model, c="f1": cells[cells["model"] == model].set_index("held_out")[c]
    t = pd.DataFrame({"cell (held-out dataset)": pre["held_out"].to_numpy()})
    idx = pre["held_out"].to_numpy()
    t[f"{label}"] = pre["f1"].to_numpy()
    t[f"{label}, adaptive"] = pre["f1_adaptive"].to_numpy()
    t["seeds"] = pre["n_seeds"].to_numpy()
    t["C/N0 rule (training)"] = col("cn0_threshold").reindex(idx).to_numpy()
    t["C/N0+el rule (training)"] = col("cn0_elevation_threshold").reindex(idx).to_numpy()
    t["C/N0 rule on its labels (oracle)"] = col(ORACLE).reindex(idx).to_numpy()
    t["el/az 1-NN (leak probe)"] = col(PROBE).reindex(idx).to_numpy()
    best = cells[cells["model"] == BEST_ORACLE].set_index("held_out")
    t["best learned (oracle)"] = best["f1"].reindex(idx).to_numpy()
    t["which"] = best["feature_set"].reindex(idx).to_numpy()
    mean = {c: (t[c].mean() if t[c].dtype.kind == "f" else "") for c in t.columns}
    mean["cell (held-out dataset)"] = "**mean**"
    t = pd.concat([t, pd.DataFrame([mean])], ignore_index=True)
    return ["### Cells: a receiver and a drive the model never saw", "",
            f"NLOS F1 of the pre-registered `{label}` on each dataset, trained on every "
            "dataset of another receiver and another drive; beside it the rules tuned on the "
            "same training datasets, the C/N0 rule tuned on the cell's own labels (an oracle: "
            "it needs the target's labels), the leak probe and the best learned row picked "
            "with the cell's labels (an oracle too).", "", _md(t), ""]


def _aim_lines(a: dict) -> list[str]:
    if not a:
        return ["- no pre-registered learned configuration ran"]
    label = a["preregistered"]
    lines = []
    c = a.get("cells")
    if c:
        margins = ", ".join(f"{h} {m:+.3f}" for h, m in c["margin_over_oracle"].items())
        lines.append(
            f"- `{label}` in the cells: mean F1 {c['mean_f1']:.3f} vs the oracle rule's "
            f"{c['mean_oracle_f1']:.3f} (margin {c['mean_margin']:+.3f}; per cell {margins}): "
            f"reaches the oracle in every cell — "
            f"{'reached' if c['reaches_oracle_in_every_cell'] else 'NOT reached'}; beats it by "
            f">= 0.05 on average — "
            f"{'reached' if c['beats_oracle_by_0.05_on_average'] else 'NOT reached'}.")
    r = a["ood_over_id"]
    lines.append(f"- `{label}` OOD / ID per distinct fold: mean {r['mean_ratio']:.2f}, least "
                 f"{r['min_ratio']:.2f} (aim >= 0.90 in every fold: "
                 f"{'reached' if r['at_least_0.9_in_every_fold'] else 'NOT reached'}).")
    for axis, d in a["axes"].items():
        lines.append(f"- axis `{axis}` ({d['folds']} folds), mean F1: `{label}` {d[label]:.3f}; "
                     f"C/N0 rule {d['cn0_threshold']:.3f}; C/N0+el rule "
                     f"{d['cn0_elevation_threshold']:.3f}; oracle rule {d[ORACLE]:.3f}; leak "
                     f"probe {d[PROBE]:.3f}; best learned per fold (oracle) {d[BEST_ORACLE]:.3f}.")
    leak = a["leak_probe"]
    lines.append(f"- leak probe: the elevation/azimuth nearest neighbour beats the oracle rule "
                 f"in {len(leak['folds_where_probe_beats_oracle'])} folds"
                 + (f" ({', '.join(leak['folds_where_probe_beats_oracle'])})"
                    if leak["folds_where_probe_beats_oracle"] else "")
                 + f"; largest probe − oracle {leak['max_probe_minus_oracle']:+.3f}.")
    for fs, d in a.get("te_lstm_minus_xgboost", {}).items():
        seeds = ", ".join(f"seed {k} {v:+.3f}" for k, v in d["per_seed"].items())
        lines.append(f"- TE-LSTM vs XGBoost on `{fs}` ({d['folds']} folds x {d['seeds']} "
                     f"seeds): {d['mean_ood_f1_te_lstm']:.3f} vs {d['mean_ood_f1_xgboost']:.3f}, "
                     f"difference {d['difference']:+.3f} (spread over folds "
                     f"{d['spread_over_folds']:.3f}, over seeds {d['mean_spread_over_seeds']:.3f}; "
                     f"{seeds}): the paper's +0.05 "
                     f"{'holds' if d['holds'] else 'does NOT hold'}.")
    for name, d in a.get("regression", {}).items():
        lines.append(f"- error regression, `{name}`: RMSE {d.get('rmse_m', np.nan):.1f} m; on "
                     f"|error| > 10 m RMSE {d.get('rmse_m_large', np.nan):.1f} m, sign right "
                     f"{d.get('sign_accuracy_large', np.nan):.2f} (negative errors "
                     f"{d.get('sign_accuracy_large_neg', np.nan):.2f}), magnitude within half "
                     f"{d.get('magnitude_accuracy_large', np.nan):.2f}.")
    return lines


def _fold_tables(pooled: pd.DataFrame, tables: dict, figures: dict) -> list[str]:
    lines = []
    show = pooled.assign(model=[model_label(m, f) + (" (oracle)" if o and m != BEST_ORACLE
                                                     else "")
                                + (" **pre-registered**" if pr else "")
                                for m, f, o, pr in zip(pooled["model"], pooled["feature_set"],
                                                       pooled["oracle"],
                                                       pooled["preregistered"])])
    for axis, g in show.groupby("axis", sort=False):
        lines += [f"### Held out by {axis} (pooled over the held-out datasets)", "",
                  "OOD scores at the model's own threshold (mean over seeds; `sd` the spread "
                  "over seeds); `f1_adaptive` with the causal, label-free adaptive threshold; "
                  "`best_f1` at the best threshold for the held-out labels (a ranking "
                  "diagnostic); `f1_id` on the training drives' test blocks; `rmse_m` the "
                  "pseudorange-error regression.", "",
                  _md(g[["held_out", "model", "n_rows", "nlos_fraction", "precision", "recall",
                         "f1", "f1_seed_std", "f1_adaptive", "best_f1", "pr_auc", "ece",
                         "f1_id", "ece_id", "rmse_m"]].rename(columns={"f1_seed_std": "sd"})),
                  ""]
    per = per_dataset_ood(tables["folds"])
    if len(per):
        per = per.assign(model=[model_label(m, f) for m, f in zip(per["model"],
                                                                  per["feature_set"])])
        t = per.pivot_table(index="model", columns="test_set", values="f1", aggfunc="mean")
        lines += ["### OOD NLOS F1 per held-out dataset (mean over the folds holding it out)",
                  "", _md(t.reset_index()), ""]
    if "fold_ood_f1.png" in figures:
        lines += ["![OOD F1 per fold](figures/fold_ood_f1.png)", ""]
    imp = tables["importance"]
    if len(imp):
        t = imp.groupby(["model", "feature_set", "feature"])["importance_mean"].mean()
        lines += ["### Permutation importance on the held-out rows (drop in NLOS F1, mean "
                  "over the folds)", ""]
        for fs, g in t.groupby(level="feature_set"):
            u = g.droplevel("feature_set").unstack("feature")
            order = ([c for c in feature_set(fs).columns if c in u.columns] if fs
                     else list(u.columns))
            lines += [f"`{fs or 'the models own'}` features:", "", _md(u[order].reset_index()),
                      ""]
    abl = tables["ablation"]
    if len(abl):
        t = abl.groupby(["model", "feature_set", "feature"], sort=False)[
            ["f1_without", "f1_all_features", "f1_gain_from_feature"]].mean().reset_index()
        lines += ["### OOD F1 with and without each feature (refitted; mean over the "
                  "ablation folds)", "", _md(t), ""]
    rel = [k for k in figures if k.startswith("reliability_")]
    if rel:
        lines += ["### Calibration", "",
                  "ECE over 10 equal-width bins; probabilities calibrated on the training "
                  "drives' validation blocks. Reliability diagrams pooled over the folds:", ""]
        lines += [f"![{k}](figures/{k})" for k in rel] + [""]
    tr = tables["training"]
    if len(tr):
        t = tr[tr["drop"] == ""].groupby(["model", "feature_set"])[
            ["n_train_rows", "train_s"]].mean().reset_index()
        lines += ["### Training cost per fold (mean; shared 2-core machine)", "", _md(t, 1), ""]
    return lines
