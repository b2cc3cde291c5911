"""The closed-loop comparison: robust baselines and learned predictions inside the localizer.

For each dataset of ``stages.localize.datasets``:

- OOD: models trained on train sets that do not contain the dataset, scored on all its
  epochs;
- ID: models trained on a train set that contains it, scored only on its held-out block
  (the last split block of every sequence: epochs no model saw in training).

Rows of each group: gaussian, each M-estimator kernel at its best efficiency (lowest mean
2-D error on that dataset among the variants run), gmm, mhgmm, mhgmm_mpma, and every
learned model x strategy (on ``strategy_base``; ``prior`` on ``prior_base``). Columns: 2-D
error mean/std/p95 (m), availability, diverged epochs, ms per epoch. One localizer run per
(dataset, variant, model, strategy) serves both groups; the groups only score different
epochs. Figures (Agg PNGs): trajectories in local ENU over ground truth, 2-D error CDFs and
error over time with the sequences shaded.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import pandas as pd

from gnss_outliers.estimation.evaluation import ground_truth_at, summarize
from gnss_outliers.features import schemas as S
from gnss_outliers.features.geometry import ecef_to_enu
from gnss_outliers.features.strict_json import to_strict
from gnss_outliers.features.tables import read_table

from .config import ExperimentConfig
from .context import PipelineContext
from .plots import GROUND_TRUTH_STYLE, legend_outside, png_bytes, pyplot, variant_style
from .localize import LocalizeJob, heldout_times, run_jobs, table_row
from .reports import (KERNEL_ROWS, best_per_kernel, kernel_table, markdown_table, noise_table,
                      text_table)
from .runner import StageOutput, commit_outputs
from .stages import absolute_sequences, dataset_context, features, ingest

log = logging.getLogger("gnss_outliers")

TABLE_COLUMNS = ("dataset", "group", "train_set", "variant", "err2d_mean_m", "err2d_std_m",
                 "err2d_p95_m", "availability", "diverged_epochs", "ms_per_epoch")


def _contains(train_set: str, dataset: str) -> bool:
    return dataset in train_set.split("+")


def closed_loop_jobs(cfg: ExperimentConfig, datasets, trained: list[dict]) -> list[LocalizeJob]:
    """Baseline jobs per dataset and variant, learned jobs per dataset, trained model and
    strategy. trained: dicts with ``train_set``, ``kind`` and ``artifact`` (folder)."""
    st = cfg.stages.localize
    jobs = []
    for d in datasets:
        for v in st.variants:
            jobs.append(LocalizeJob(d, v))
        for t in trained:
            group = "ID" if _contains(t["train_set"], d) else "OOD"
            if group not in st.groups:
                continue
            for s in st.strategies:
                base = st.prior_base if s == "prior" else st.strategy_base
                jobs.append(LocalizeJob(d, base, s, model=str(t["artifact"]),
                                        model_label=t["kind"], group=group,
                                        train_set=t["train_set"]))
    return jobs


def _score(traj: pd.DataFrame, gt: pd.DataFrame | None, seqs: dict, mode: str) -> dict:
    if gt is None or traj.empty:
        return {"overall": {}}
    return summarize(traj, gt, seqs)


def _pick_rows(results: list[dict], dataset: str, also=()) -> list[dict]:
    """The baseline rows of the table: gaussian, best efficiency per kernel, mixtures, and
    the bases of the strategies (``also``) so each learned row has its bare counterpart."""
    base = [r for r in results if r["dataset"] == dataset and not r.get("strategy")]
    best = best_per_kernel(base, dataset)
    order = list(dict.fromkeys(["gaussian", *best.values(), *also, "gmm", "mhgmm",
                                "mhgmm_mpma"]))
    keep = set(order)
    rows = [r for r in base if r["variant"] in keep]
    return sorted(rows, key=lambda r: order.index(r["variant"]))


LEARNED_STRATEGIES = ("exclude", "inflate")


def learned_against_static(rows: list[dict], strategy_base: str) -> dict:
    """For one dataset and group: the best static M-estimator (gaussian or a kernel, the
    lowest online mean 2-D error among those run: a choice made with ground truth), the
    strategies' bare base, and the best learned ``exclude`` / ``inflate`` row."""
    def err(r):
        e = r["err2d_mean_m"]
        return e if e is not None and math.isfinite(e) else math.inf

    static = [r for r in rows if r["variant"] in ("gaussian", *KERNEL_ROWS)]
    learned = [r for r in rows if ":" in r["variant"]
               and r["variant"].split(":", 1)[1].split("/", 1)[0] in LEARNED_STRATEGIES]
    base = [r for r in rows if r["variant"] == strategy_base]
    if not static or not learned:
        return {}
    s, lr = min(static, key=err), min(learned, key=err)
    out = {"best_static": s["variant"], "best_static_m": err(s),
           "best_learned": lr["variant"], "best_learned_m": err(lr),
           "train_set": lr["train_set"], "beats_best_static": err(lr) < err(s)}
    if base:
        out.update({"strategy_base": strategy_base, "strategy_base_m": err(base[0]),
                    "beats_base": err(lr) < err(base[0])})
    return out


def closed_loop(ctx: PipelineContext, trained: list[dict], force=(),
                out_dir: str | Path | None = None) -> dict:
    """Run every job (cached), score the groups, write tables, figures and summary.json
    into ``out_dir`` (default ``<experiment>/closed_loop``)."""
    cfg = ctx.config
    st = cfg.stages.localize
    datasets = st.datasets or cfg.datasets
    for d in datasets:  # upstream stages once, in this process, before the fan-out
        # (forcing them is the caller's business: experiment.prepare_datasets)
        dctx = dataset_context(ctx, d)
        ingest(dctx)
        if any(_contains(t["train_set"], d) for t in trained):
            features(dctx)
    jobs = closed_loop_jobs(cfg, datasets, trained)
    results = run_jobs(ctx, jobs, force=tuple(f for f in force if f == "localize"),
                       desc="closed loop")
    out_dir = Path(out_dir) if out_dir else ctx.experiment_dir / "closed_loop"
    mode = "online" if st.online else "batch"
    rows, text, files, versus = [], [], {}, []
    summary: dict = {"mode": mode, "datasets": {}}
    for d in datasets:
        dctx = dataset_context(ctx, d)
        ing = ingest(dctx)
        outs = ing.manifest["outputs"]
        gt = ing.table("ground_truth", S.GROUND_TRUTH) if "ground_truth.parquet" in outs else None
        t_first = float(ing.table("wls", S.WLS)["time_gps_s"].min())
        seqs = absolute_sequences(dctx.entry, t_first)
        res_d = [r for r in results if r["dataset"] == d]
        groups = []
        if any(r.get("group") == "OOD" for r in res_d) or not any(
                r.get("group") == "ID" for r in res_d):
            groups.append("OOD")
        if any(r.get("group") == "ID" for r in res_d):
            groups.append("ID")
        held = heldout_times(dctx) if "ID" in groups else None
        baselines = _pick_rows(results, d, (st.strategy_base, st.prior_base))
        d_sum = {"best_per_kernel": best_per_kernel(res_d, d), "groups": {}}
        trajs: dict[str, dict[str, pd.DataFrame]] = {}
        for g in groups:
            chosen = baselines + [r for r in res_d if r.get("group") == g]
            g_rows, g_traj = [], {}
            for r in chosen:
                traj = read_table(Path(r["out_dir"]) / "trajectory.parquet", S.TRAJECTORY)
                if g == "ID":
                    traj = traj[np.isin(traj["time_gps_s"].to_numpy(), held)]
                stats = _score(traj, gt, seqs, mode)
                row = table_row(stats["overall"], mode) if stats["overall"] else dict(r["row"])
                label = r["label"]
                g_traj[label] = traj
                g_rows.append({"dataset": d, "group": g, "train_set": r.get("train_set", ""),
                               "variant": label, **{k: row[k] for k in
                                                    ("err2d_mean_m", "err2d_std_m",
                                                     "err2d_p95_m", "availability",
                                                     "diverged_epochs")},
                               "ms_per_epoch": row["solve_ms_mean"],
                               "sequences": stats if g == "ID" else r.get("sequences"),
                               "events": r.get("events", [])[:10]})
            rows += g_rows
            trajs[g] = g_traj
            d_sum["groups"][g] = to_strict([{k: v for k, v in x.items()} for x in g_rows])
            aim = learned_against_static(g_rows, st.strategy_base)
            if aim:
                d_sum.setdefault("learned_vs_static", {})[g] = to_strict(aim)
                versus.append({"dataset": d, "place": dctx.entry.place, "group": g, **aim})
            df = pd.DataFrame([{k: x[k] for k in TABLE_COLUMNS} for x in g_rows])
            title = (f"== {d} [{g}] closed loop, {mode}, "
                     f"{'held-out block' if g == 'ID' else 'all epochs'}")
            text += [title, text_table(df.drop(columns=["dataset", "group"])), ""]
            stem = f"{d}_{g}"
            files[f"{stem}.csv"] = df.to_csv(index=False).encode()
            files[f"{stem}.md"] = markdown_table(df).encode()
            if gt is not None:
                for name, png in figures(g_traj, gt, seqs, f"{d} [{g}]").items():
                    files[f"{stem}_{name}.png"] = png
        # the paper's robust tables from the same baseline runs
        kt = kernel_table(results, d)
        nt = noise_table(results, d)
        if not kt.empty:
            files[f"{d}_kernels.md"] = markdown_table(kt).encode()
            files[f"{d}_kernels.csv"] = kt.to_csv(index=False).encode()
        if not nt.empty:
            files[f"{d}_noise_models.md"] = markdown_table(nt).encode()
        summary["datasets"][d] = d_sum
    if versus:
        vs = pd.DataFrame(versus)
        for c in ("beats_best_static", "beats_base"):
            if c in vs:
                vs[c] = vs[c].map({True: "yes", False: "no"})
        files["learned_vs_static.csv"] = vs.to_csv(index=False).encode()
        files["learned_vs_static.md"] = markdown_table(vs).encode()
        summary["learned_vs_static"] = to_strict(versus)
        text += ["== learned exclusion / inflation against the best static kernel",
                 text_table(vs.drop(columns=[c for c in ("train_set",) if c in vs])), ""]
    full = pd.DataFrame([{k: x[k] for k in TABLE_COLUMNS} for x in rows])
    files["closed_loop.csv"] = full.to_csv(index=False).encode()
    files["closed_loop.md"] = markdown_table(full).encode()
    summary["rows"] = to_strict([{k: x[k] for k in TABLE_COLUMNS} for x in rows])
    summary["out_dir"] = str(out_dir)
    table_text = "\n".join(text)
    files["closed_loop.txt"] = table_text.encode()
    commit_outputs("closed_loop", out_dir, StageOutput(summary=summary, files=files),
                   {"runs": {r["out_dir"]: r["stage_digest"] for r in results},
                    "trained": [{k: t.get(k) for k in ("train_set", "kind", "model_id")}
                                for t in trained]})
    return {**to_strict(summary), "_text": table_text, "_frame": full}


# --------------------------------------------------------------------------- figures

def _focus(trajs: dict[str, pd.DataFrame], n: int = 6) -> list[str]:
    """The labels to draw: gaussian, the lowest-error M-estimator, mhgmm_mpma and the best
    learned rows (at most n)."""
    def err(lbl):
        e = trajs[lbl]["err2d_m"].to_numpy(np.float64)
        e = e[np.isfinite(e)]
        return float(e.mean()) if len(e) else math.inf
    labels = list(trajs)
    pick = [lbl for lbl in ("gaussian", "mhgmm_mpma") if lbl in trajs]
    mest = sorted([lbl for lbl in labels if lbl in KERNEL_ROWS], key=err)[:1]
    learned = sorted([lbl for lbl in labels if ":" in lbl], key=err)
    out = pick[:1] + mest + pick[1:] + learned
    return out[:n]


def figures(trajs: dict[str, pd.DataFrame], gt: pd.DataFrame, seqs: dict[str, tuple],
            title: str) -> dict[str, bytes]:
    """{'trajectories', 'error_cdf', 'error_time'} PNG bytes."""
    plt = pyplot()
    gts = gt.sort_values("time_gps_s")
    ref = gts[["x_m", "y_m", "z_m"]].to_numpy(np.float64)[0]
    out = {}
    focus = _focus(trajs)

    fig, ax = plt.subplots(figsize=(6.0, 5.5))
    g_enu = ecef_to_enu(gts[["x_m", "y_m", "z_m"]].to_numpy(np.float64), ref)
    ax.plot(g_enu[:, 0], g_enu[:, 1], label="ground truth", **GROUND_TRUTH_STYLE)
    for lbl in focus:
        tr = trajs[lbl]
        gt_at = ground_truth_at(gt, tr["time_gps_s"].to_numpy())
        ok = np.isfinite(gt_at).all(axis=1)
        if not ok.any():
            continue
        e = ecef_to_enu(tr[["x_m", "y_m", "z_m"]].to_numpy(np.float64)[ok], ref)
        ax.plot(e[:, 0], e[:, 1], lw=0.9, label=lbl, **variant_style(lbl))
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    legend_outside(ax)
    ax.set_title(f"{title}: trajectories", fontsize=9)
    out["trajectories"] = png_bytes(fig)

    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    for lbl, tr in trajs.items():
        e = np.sort(tr["err2d_m"].to_numpy(np.float64))
        e = e[np.isfinite(e)]
        if len(e):
            ax.plot(e, np.arange(1, len(e) + 1) / len(e), lw=1.2 if lbl in focus else 0.6,
                    label=lbl, **variant_style(lbl))
    ax.set_xscale("symlog", linthresh=1.0)
    ax.set_xlabel("2-D error [m]")
    ax.set_ylabel("fraction of epochs [-]")
    ax.grid(alpha=0.3)
    legend_outside(ax, fontsize=6)
    ax.set_title(f"{title}: 2-D error CDF", fontsize=9)
    out["error_cdf"] = png_bytes(fig)

    fig, ax = plt.subplots(figsize=(8.0, 3.6))
    t0 = float(gts["time_gps_s"].min())
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (name, (a, b)) in enumerate(seqs.items()):
        ax.axvspan(a - t0, b - t0, color=colours[i % len(colours)], alpha=0.08)
        ax.text((a + b) / 2 - t0, 1.0, name, transform=ax.get_xaxis_transform(), ha="center",
                va="bottom", fontsize=7)
    for lbl in focus:
        tr = trajs[lbl]
        ax.plot(tr["time_gps_s"].to_numpy() - t0, tr["err2d_m"].to_numpy(), lw=0.8, label=lbl,
                **variant_style(lbl))
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_xlabel("time since first ground-truth epoch [s]")
    ax.set_ylabel("2-D error [m]")
    legend_outside(ax)
    ax.set_title(f"{title}: error over time", fontsize=9, pad=14)
    out["error_time"] = png_bytes(fig)
    return out
