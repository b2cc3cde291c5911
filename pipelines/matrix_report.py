"""The cross-evaluation matrix read off: the NLOS F1 table (rows model x train set, columns
test sets; ID cells marked), the headline figures per trained model, the matrix's figures
(confusion grids, predicted-vs-true error scatter, permutation importance, the F1 heat map),
and the Markdown of the matrix part of the evaluate report (the fold part is
``fold_report``'s)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from . import plots
from .reports import cell, markdown_table
from .training import BASELINES, train_set


def nlos_f1_table(matrix: pd.DataFrame, label_source: str = "label") -> pd.DataFrame:
    """NLOS F1 with rows (model, train set) and columns test sets, plus a same-shape frame of
    booleans marking the ID cells."""
    m = matrix[(matrix["class"] == "NLOS") & (matrix["label_source"] == label_source)]
    f1 = m.pivot_table(index=["model", "train_set"], columns="test_set", values="f1",
                       aggfunc="first", sort=True)
    kind = m.pivot_table(index=["model", "train_set"], columns="test_set",
                         values="test_kind", aggfunc="first", sort=True)
    return f1, kind.reindex_like(f1) == "ID"


def headline_numbers(matrix: pd.DataFrame) -> dict:
    """Per ``model@train_set``: NLOS F1 on its ID test (mean over its datasets) and mean over
    the OOD test sets (``nlos_f1_id``, ``nlos_f1_ood``), and the same for the C/N0 baseline
    trained on the same set."""
    out = {}
    m = matrix[(matrix["class"] == "NLOS") & (matrix["label_source"] == "label")]
    for (model, train), g in m.groupby(["model", "train_set"], sort=True):
        idf = g[g["test_kind"] == "ID"]["f1"]
        oodf = g[g["test_kind"] == "OOD"]["f1"]
        reg = matrix[(matrix["model"] == model) & (matrix["train_set"] == train)
                     & (matrix["label_source"] == "label") & (matrix["class"] == "NLOS")]
        out[f"{model}@{train}"] = {
            "nlos_f1_id": float(idf.mean()) if len(idf) else float("nan"),
            "nlos_f1_ood": float(oodf.mean()) if len(oodf) else float("nan"),
            "rmse_m_id": float(reg[reg["test_kind"] == "ID"]["rmse_m"].mean()),
            "rmse_m_ood": float(reg[reg["test_kind"] == "OOD"]["rmse_m"].mean())
            if (reg["test_kind"] == "OOD").any() else float("nan")}
    return out


# --------------------------------------------------------------------------- figures

def _safe(s: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in s)


def make_figures(results, matrix, importance, specs) -> dict[str, bytes]:
    figs = {}
    kinds = list(dict.fromkeys(s.label for s in specs))
    trains = list(dict.fromkeys(s.train_name for s in specs))
    tests = list(dict.fromkeys(n for s in specs for n in (*s.train_set, *s.test_sets)))
    by_job = {(r["kind"], r["train_set"]): r for r in results}
    for t in trains:
        counts = {(k, ts): np.array(by_job[(k, t)]["confusion"][ts]["label"])
                  for k in kinds for ts in tests if ts in by_job[(k, t)]["confusion"]}
        figs[f"confusion_{_safe(t)}.png"] = plots.confusion_grid_png(
            counts, kinds, tests, f"trained on {t}")
    for k in kinds:
        panels = []
        for t in trains:
            r = by_job[(k, t)]
            for ts, (e, ep) in r["scatter"].items():
                if ts in train_set(t):
                    panels.append((f"{t} (ID)", e, ep))
        figs[f"error_scatter_{_safe(k)}.png"] = plots.scatter_grid_png(
            panels, f"{k}: predicted vs true pseudorange error")
    if len(importance):
        imp = importance[importance["score"] == "nlos_f1"]
        for k in imp["model"].unique():
            g = imp[imp["model"] == k]
            table = {}
            agg = g.groupby(["train_set", "test_kind", "feature"], sort=True).agg(
                mean=("importance_mean", "mean"), std=("importance_std", "mean"))
            for (t, tk, f), row in agg.iterrows():
                table[(f"{t} {tk}", f)] = (row["mean"], row["std"])
            groups = list(dict.fromkeys(grp for grp, _ in table))
            feats = list(dict.fromkeys(g["feature"]))
            figs[f"importance_{_safe(k)}.png"] = plots.importance_grid_png(
                table, feats, groups, f"{k}: permutation importance (ID and OOD tests)")
    f1, is_id = nlos_f1_table(matrix)
    figs["nlos_f1_heatmap.png"] = plots.heatmap_png(
        f1.to_numpy(), [f"{a} | {b}" for a, b in f1.index], list(f1.columns),
        "NLOS F1, rows: model | train set; framed: in distribution", highlight=is_id.to_numpy())
    return figs


# --------------------------------------------------------------------------- report

def findings(matrix: pd.DataFrame, headline: dict) -> list[str]:
    """Sentences read off the numbers: what held out of distribution and what did not."""
    out = []
    m = matrix[(matrix["class"] == "NLOS") & (matrix["label_source"] == "label")]
    learned = m[~m["model"].isin(BASELINES)]
    base = m[m["model"] == "cn0_threshold"].set_index(["train_set", "test_set"])["f1"]
    if len(learned):
        idf = learned[learned["test_kind"] == "ID"]
        oodf = learned[learned["test_kind"] == "OOD"]
        if len(idf) and len(oodf):
            out.append(f"Averaged over the learned models and train sets, NLOS F1 is "
                       f"{idf['f1'].mean():.2f} in distribution and {oodf['f1'].mean():.2f} "
                       f"out of distribution (C/N0 baseline: "
                       f"{m[(m['model'] == 'cn0_threshold') & (m['test_kind'] == 'ID')]['f1'].mean():.2f}"
                       f" and "
                       f"{m[(m['model'] == 'cn0_threshold') & (m['test_kind'] == 'OOD')]['f1'].mean():.2f}).")
        # per model: ID vs OOD and wins against the C/N0 rule trained on the same data
        for model, g in learned.groupby("model", sort=True):
            gi, go = g[g["test_kind"] == "ID"], g[g["test_kind"] == "OOD"]
            b = np.array([base.get((t, s), np.nan) for t, s in zip(g["train_set"], g["test_set"])])
            beats = g["f1"].to_numpy() > b + 0.01
            ood_mask = (g["test_kind"] == "OOD").to_numpy()
            out.append(f"`{model}`: ID {gi['f1'].mean():.2f}, OOD {go['f1'].mean():.2f} "
                       f"(ratio {go['f1'].mean() / gi['f1'].mean() if gi['f1'].mean() > 0 else float('nan'):.2f}); "
                       f"beats the C/N0 rule of its train set in {int(beats[~ood_mask].sum())}/"
                       f"{int((~ood_mask).sum())} ID and {int(beats[ood_mask].sum())}/"
                       f"{int(ood_mask.sum())} OOD cells.")
        if len(oodf):
            held = oodf.merge(idf[["model", "train_set", "f1"]].groupby(
                ["model", "train_set"], as_index=False).mean(), on=["model", "train_set"],
                suffixes=("", "_id"))
            held["ratio"] = held["f1"] / held["f1_id"].where(held["f1_id"] > 0)
            good = held.sort_values("ratio", ascending=False).head(3)
            bad = held.sort_values("ratio").head(3)
            out.append("Held best out of distribution: " + "; ".join(
                f"{r.model} {r.train_set}→{r.test_set} {r.f1:.2f} (ID {r.f1_id:.2f})"
                for r in good.itertuples()) + ".")
            out.append("Dropped most: " + "; ".join(
                f"{r.model} {r.train_set}→{r.test_set} {r.f1:.2f} (ID {r.f1_id:.2f})"
                for r in bad.itertuples()) + ".")
    r = matrix[(matrix["class"] == "NLOS") & (matrix["label_source"] == "label")
               & (matrix["test_kind"] == "ID")]
    parts, worst = [], None
    for lo, hi, text in (("-inf", "-30", "below -30 m"), ("-30", "-10", "from -30 to -10 m"),
                         ("10", "30", "from +10 to +30 m"), ("30", "inf", "above +30 m")):
        col, ncol = f"rmse_bin_{lo}_{hi}", f"n_bin_{lo}_{hi}"
        if col in r.columns and ncol in r.columns and r[ncol].sum() > 0:
            w = r[ncol].to_numpy(np.float64)
            v = r[col].to_numpy(np.float64)
            ok = w > 0
            rms = float(np.sqrt(np.sum(w[ok] * v[ok] ** 2) / np.sum(w[ok])))
            parts.append(f"{text} {rms:.1f} m")
            if worst is None or rms > worst[1]:
                worst = (text, rms)
    if parts:
        out.append("Error regression on the ID tests (all cells pooled), RMSE by true error: "
                   + ", ".join(parts) + f"; {r['rmse_m'].mean():.1f} m over all rows. The "
                   f"worst predicted are the errors {worst[0]}.")
    if "dataset" in set(matrix["label_source"]) or "synthetic_truth" in set(
            matrix["label_source"]):
        n = matrix[matrix["class"] == "NLOS"].pivot_table(
            index=["model", "train_set", "test_set"], columns="label_source", values="f1",
            aggfunc="first")
        for ref, thr in (("dataset", "threshold_given_rows"), ("synthetic_truth", "threshold")):
            if ref in n.columns and thr in n.columns:
                d = (n[thr] - n[ref]).dropna()
                if len(d):
                    out.append(f"Scored against threshold labels instead of "
                               f"{ref.replace('_', ' ')} labels, NLOS F1 changes by "
                               f"{d.mean():+.2f} on average (range {d.min():+.2f} to "
                               f"{d.max():+.2f}, {len(d)} cells).")
    return out


def render_report(cfg, matrix, importance, agreement, receivers, headline, figures,
                  results) -> list[str]:
    """The markdown lines of the matrix part of the report."""
    f1, is_id = nlos_f1_table(matrix)
    f1_show = f1.copy()
    f1_show.columns = [str(c) for c in f1_show.columns]
    f1_show = f1_show.reset_index()
    for c in f1.columns:
        f1_show[str(c)] = [f"**{v:.2f}**" if flag else cell(v) for v, flag in
                           zip(f1[c].to_numpy(), is_id[c].to_numpy())]
    lines = ["## The in/out-of-distribution matrix", "",
             f"{len(results)} jobs (train set × model): ID = the test block of a dataset "
             f"recorded on a training drive (its own or a sibling receiver's), OOD = a whole "
             f"dataset of another drive.", "",
             "### What held out of distribution", ""]
    lines += [f"- {s}" for s in findings(matrix, headline)]
    lines += ["", "### NLOS F1 (training labels; bold = in distribution)", "",
              markdown_table(f1_show), "", "![NLOS F1 heat map](figures/nlos_f1_heatmap.png)", ""]
    m = matrix[matrix["label_source"] == "label"]
    per_class = m.pivot_table(index=["model", "train_set", "test_set"], columns="class",
                              values=["precision", "recall", "f1"], aggfunc="first")
    per_class.columns = [f"{cls} {met}" for met, cls in per_class.columns]
    per_class = per_class[[c for c in ("LOS precision", "LOS recall", "LOS f1", "NLOS precision",
                                       "NLOS recall", "NLOS f1") if c in per_class.columns]]
    acc = m[m["class"] == "NLOS"].set_index(["model", "train_set", "test_set"])
    per_class["accuracy"] = acc["accuracy"]
    per_class["rmse_m"] = acc["rmse_m"]
    lines += ["### Per-class metrics and error RMSE", "", markdown_table(per_class.reset_index()), ""]
    other = matrix[(matrix["label_source"] != "label") & (matrix["class"] == "NLOS")]
    lines += ["### Other labels", "",
              "The same predictions scored against threshold labels (|error| above the label "
              "threshold), synthetic truth and the dataset's own NLOS labels where present:", ""]
    if len(other):
        t = other.pivot_table(index=["model", "train_set"], columns=["test_set", "label_source"],
                              values="f1", aggfunc="first")
        t.columns = [f"{a} [{b}]" for a, b in t.columns]
        lines += [markdown_table(t.reset_index()), ""]
    lines += ["How the labels disagree (threshold labels scored against the reference labels):",
              ""]
    for name, d in agreement.items():
        for k, a in d.items():
            parts = ", ".join(f"{kk} {(cell(vv) if isinstance(vv, float) else vv)}"
                              for kk, vv in a.items() if not isinstance(vv, (dict, list)))
            lines.append(f"- {name}, {k.replace('_', ' ')}: {parts}")
    if not agreement:
        lines.append("- no test set carries labels other than threshold labels")
    lines += ["", "### Receivers and normalisation", "",
              "| dataset | rows | NLOS rate | C/N0 median | LOS median | high-LOS median |",
              "|---|---|---|---|---|---|"]
    for name, r in receivers.items():
        lines.append(f"| {name} | {r['rows']} | {cell(r['nlos_fraction'])} | "
                     f"{cell(r['cn0_median_dbhz'], 1)} | {cell(r['cn0_los_median_dbhz'], 1)} | "
                     f"{cell(r['cn0_high_los_median_dbhz'], 1)} |")
    lines += ["",
              "C/N0 scales differ across receivers (antenna gain, front end, the estimator of "
              "the tracking loop), so the same dB-Hz value means different signal quality on "
              "different data. Nothing is normalised per receiver here: the SVM and the deep "
              "models standardise every feature with the mean and standard deviation of their "
              "*training* rows, and those statistics travel inside the exported ONNX graph, so a "
              "deployed model needs no statistics of the data it is applied to (online use "
              "has none at the start). The price is visible above: a receiver whose C/N0 reads "
              "lower looks like an NLOS-heavy drive to a model trained elsewhere, which is part "
              "of the OOD drop; the C/N0 rule, tuned on the training set, suffers the same "
              "shift. Residual features (`residual_ls_m`, `rss_ls_m`) are in metres and "
              "receiver-independent.", ""]
    if len(importance):
        imp = importance[importance["score"] == "nlos_f1"]
        t = imp.groupby(["model", "test_kind", "feature"], sort=True)["importance_mean"].mean()
        t = t.unstack("feature")
        lines += ["### Permutation importance (drop in NLOS F1, mean over train and test sets)",
                  "", markdown_table(t.reset_index(), digits=3), ""]
        lines += [f"![{k}](figures/{k})" for k in figures if k.startswith("importance_")]
        lines.append("")
    lines += ["### Figures", ""]
    lines += [f"![{k}](figures/{k})" for k in figures
              if k.startswith(("confusion_", "error_scatter_"))]
    lines += ["", "### Training time (s)", "",
              "| model | train set | train s | threshold |", "|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r['kind']} | {r['train_set']} | {r['train_s']:.2f} | "
                     f"{r['threshold']:.3f} |")
    return lines + [""]
