"""The closed-loop comparison: robust baselines and learned predictions inside the localizer.

For each dataset of ``stages.localize.datasets``:

- OOD: models trained on train sets with no dataset of the dataset's drive (a sibling
  receiver on the same car is the same drive), scored on all its epochs;
- ID: models trained on a train set with a dataset of its drive, scored only on the drive's
  test block (epochs after all training and validation time: ``features.splits``).

Every choice is made before a test drive is run: the strategies' base kernel is fixed in the
config, or (``strategy_base: auto``) chosen per train set as the static kernel (Gaussian or an
M-estimator of ``variants``) with the lowest mean online 2-D error on the train set's own
drives with ground truth; the reported learned row is the pre-registered one
(``stages.localize.preregistered``: a model kind and a strategy). The best static kernel and the
best learned row of a drive picked with its ground truth stay in the tables, labelled oracle.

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
from typing import Callable

import numpy as np
import pandas as pd

from gnss_outliers.estimation.evaluation import ground_truth_at, summarize
from gnss_outliers.features import schemas as S
from gnss_outliers.features.geometry import ecef_to_enu
from gnss_outliers.features.strict_json import to_strict
from gnss_outliers.features.splits import TrainSet
from gnss_outliers.features.tables import read_table

from .config import AUTO, ExperimentConfig
from .context import PipelineContext
from .plots import GROUND_TRUTH_STYLE, legend_outside, png_bytes, pyplot, variant_style
from .errors import ConfigError
from .localize import LocalizeJob, heldout_times, run_jobs, table_row
from .model_registry import resolve_model
from .reports import (KERNEL_ROWS, best_per_kernel, kernel_table, markdown_table, noise_table,
                      text_table)
from .runner import StageOutput, commit_outputs
from .stages import absolute_sequences, dataset_context, features, ingest

log = logging.getLogger("gnss_outliers")

TABLE_COLUMNS = ("dataset", "group", "train_set", "variant", "err2d_mean_m", "err2d_std_m",
                 "err2d_p95_m", "availability", "diverged_epochs", "ms_per_epoch")


#: the static kernels a base can be chosen among (mixtures adapt: they are not static)
STATIC_ROWS = ("gaussian", *KERNEL_ROWS)


def shares_drive(train_set: str, dataset: str, drive_of: Callable[[str], str]) -> bool:
    """Whether ``train_set`` holds a dataset recorded on the drive of ``dataset``."""
    return drive_of(dataset) in {drive_of(n) for n in TrainSet.parse(train_set)}


def baseline_jobs(cfg: ExperimentConfig, datasets) -> list[LocalizeJob]:
    """Every variant of ``stages.localize.variants`` on every dataset."""
    return [LocalizeJob(d, v) for d in datasets for v in cfg.stages.localize.variants]


def choose_bases(cfg: ExperimentConfig, trained: list[dict], results: list[dict],
                 test_times: dict[str, np.ndarray] | None = None) -> dict:
    """``{train set: (base variant, how it was chosen)}``: ``strategy_base`` itself, or for
    ``auto`` the static variant with the lowest mean online 2-D error over the train set's own
    datasets (never a test drive), on their epochs outside their test blocks
    (``test_times``: the epochs to leave out, by dataset), among the baseline ``results``."""
    st = cfg.stages.localize
    out = {}
    for t in trained:
        ts = t["train_set"]
        if st.strategy_base != AUTO:
            out[ts] = (st.strategy_base, "fixed in the config")
            continue
        inside = set(TrainSet.parse(ts))
        errs: dict[str, list[float]] = {}
        for r in results:
            if r["dataset"] in inside and not r.get("strategy") and r["variant"] in STATIC_ROWS:
                e = training_error(r, (test_times or {}).get(r["dataset"]))
                if math.isfinite(e):
                    errs.setdefault(r["variant"], []).append(e)
        full = {v: float(np.mean(e)) for v, e in errs.items()
                if len(e) == max(len(x) for x in errs.values())}
        if not full:
            raise ConfigError(f"stages.localize.strategy_base: auto needs a static variant "
                              f"run with ground truth on a dataset of the train set {ts}")
        best = min(full, key=full.get)
        out[ts] = (best, f"lowest mean online 2-D error ({full[best]:.2f} m) on the training "
                         f"drives outside their test blocks")
    return out


def training_error(result: dict, drop_times: np.ndarray | None) -> float:
    """Mean 2-D error (m) of a localizer run outside ``drop_times`` (its summary's mean when
    nothing is left out)."""
    if drop_times is None or not len(drop_times) or "out_dir" not in result:
        e = result["row"].get("err2d_mean_m")
        return float(e) if e is not None else math.nan
    traj = read_table(Path(result["out_dir"]) / "trajectory.parquet", S.TRAJECTORY)
    keep = ~np.isin(traj["time_gps_s"].to_numpy(np.float64), drop_times)
    e = traj["err2d_m"].to_numpy(np.float64)[keep]
    e = e[np.isfinite(e)]
    return float(e.mean()) if len(e) else math.nan


def given_models(ctx: PipelineContext) -> list[dict]:
    """``stages.localize.models`` as the closed loop's trained models are: ``train_set`` the
    training datasets its manifest names (the drives it must not be tested on), ``kind`` its
    reference (the rows' label), ``artifact`` its verified folder."""
    out = []
    for ref in ctx.config.stages.localize.models:
        art = resolve_model(ctx, ref)
        names = [str(n) for n in (art.manifest.get("training") or {}).get("datasets") or ()]
        unknown = [n for n in names if n not in ctx.catalog.datasets]
        if not names or unknown:
            raise ConfigError(f"stages.localize.models: {ref}: its manifest names "
                              + (f"training datasets {unknown} this catalog lacks" if names
                                 else "no training datasets")
                              + ": the closed loop could not keep it off the drives it saw")
        out.append({"train_set": "+".join(names), "kind": str(ref),
                    "artifact": str(art.path)})
    return out


def closed_loop_jobs(cfg: ExperimentConfig, datasets, trained: list[dict],
                     bases: dict | None = None,
                     drive_of: Callable[[str], str] = lambda n: n) -> list[LocalizeJob]:
    """Baseline jobs per dataset and variant, learned jobs per dataset, trained model and
    strategy (on the base of ``bases`` by train set, else ``strategy_base``). trained: dicts
    with ``train_set``, ``kind`` and ``artifact`` (folder)."""
    st = cfg.stages.localize
    jobs = baseline_jobs(cfg, datasets)
    for d in datasets:
        for t in trained:
            group = "ID" if shares_drive(t["train_set"], d, drive_of) else "OOD"
            if group not in st.groups:
                continue
            for s in st.strategies:
                base = (st.prior_base if s == "prior"
                        else (bases or {}).get(t["train_set"], (st.strategy_base,))[0])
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


def learned_against_static(rows: list[dict], base: str, preregistered: str | None = None
                           ) -> dict:
    """For one dataset and group: the static base chosen before the run (``base``: on the
    training drives, or fixed), the pre-registered learned row (``preregistered``, a variant
    label such as ``xgboost:inflate/lcauchy_80``), and, picked with this drive's ground
    truth (oracle), the best static kernel and the best ``exclude`` / ``inflate`` row."""
    def err(r):
        e = r["err2d_mean_m"]
        return e if e is not None and math.isfinite(e) else math.inf

    static = [r for r in rows if r["variant"] in STATIC_ROWS]
    learned = [r for r in rows if ":" in r["variant"]
               and r["variant"].split(":", 1)[1].split("/", 1)[0] in LEARNED_STRATEGIES]
    if not static or not learned:
        return {}
    s, lr = min(static, key=err), min(learned, key=err)
    out = {"best_static_oracle": s["variant"], "best_static_oracle_m": err(s),
           "best_learned_oracle": lr["variant"], "best_learned_oracle_m": err(lr),
           "train_set": lr["train_set"]}
    b = [r for r in rows if r["variant"] == base]
    if b:
        out.update({"static_base": base, "static_base_m": err(b[0]),
                    "best_learned_oracle_beats_base": err(lr) < err(b[0])})
    pre = [r for r in learned if r["variant"] == preregistered]
    if pre:
        p = pre[0]
        out.update({"preregistered": p["variant"], "preregistered_m": err(p),
                    "train_set": p["train_set"],
                    "gap_to_oracle_static_m": err(p) - err(s)})
        if b:
            out["preregistered_beats_base"] = err(p) < err(b[0])
    return out


def closed_loop(ctx: PipelineContext, trained: list[dict], force=(),
                out_dir: str | Path | None = None) -> dict:
    """Run every job (cached), score the groups, write tables, figures and summary.json
    into ``out_dir`` (default ``<experiment>/closed_loop``). ``trained``: the train stage's
    models; the models ``stages.localize.models`` names run beside them."""
    cfg = ctx.config
    trained = [*trained, *given_models(ctx)]
    st = cfg.stages.localize
    datasets = list(st.datasets or cfg.datasets)
    drive_of = ctx.catalog.drive
    # a base chosen on the training drives needs the static variants run there too
    base_sets = list(dict.fromkeys([*datasets, *(
        n for t in trained for n in TrainSet.parse(t["train_set"])
        if st.strategy_base == AUTO)]))
    for d in base_sets:  # upstream stages once, in this process, before the fan-out
        # (forcing them is the caller's business: experiment.prepare_datasets)
        dctx = dataset_context(ctx, d)
        ingest(dctx)
        if d in datasets and any(shares_drive(t["train_set"], d, drive_of) for t in trained):
            features(dctx)
    force_localize = tuple(f for f in force if f == "localize")
    results = run_jobs(ctx, baseline_jobs(cfg, base_sets), force=force_localize,
                       desc="closed loop (static kernels)")
    test_times = ({n: heldout_times(dataset_context(ctx, n)) for n in base_sets
                   if any(n in TrainSet.parse(t["train_set"]) for t in trained)}
                  if st.strategy_base == AUTO else None)
    bases = choose_bases(cfg, trained, results, test_times)
    learned = [j for j in closed_loop_jobs(cfg, datasets, trained, bases, drive_of)
               if j.strategy]
    results += run_jobs(ctx, learned, force=force_localize, desc="closed loop (learned)")
    results = [r for r in results if r["dataset"] in datasets]
    pre = st.preregistered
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
        used = {bases[t["train_set"]][0] for t in trained}
        baselines = _pick_rows(results, d, (*sorted(used), st.prior_base))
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
            for ts in dict.fromkeys(x["train_set"] for x in g_rows if x["train_set"]):
                base, how = bases[ts]
                label = LocalizeJob(d, base, pre.strategy, model_label=pre.model).label
                aim = learned_against_static(
                    [x for x in g_rows if x["train_set"] in ("", ts)], base, label)
                if aim:
                    aim = {**aim, "train_set": ts, "base_chosen": how}
                    d_sum.setdefault("learned_vs_static", {}).setdefault(g, []).append(
                        to_strict(aim))
                    versus.append({"dataset": d, "place": dctx.entry.place, "group": g,
                                   **aim})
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
        for c in ("preregistered_beats_base", "best_learned_oracle_beats_base"):
            if c in vs:
                vs[c] = vs[c].map({True: "yes", False: "no"})
        files["learned_vs_static.csv"] = vs.to_csv(index=False).encode()
        files["learned_vs_static.md"] = markdown_table(vs).encode()
        summary["learned_vs_static"] = to_strict(versus)
        summary["bases"] = {ts: {"variant": v, "chosen": how} for ts, (v, how) in bases.items()}
        text += ["== the pre-registered learned row against the static base chosen before the "
                 "run (oracle columns: picked with the drive's ground truth)",
                 text_table(vs.drop(columns=[c for c in ("train_set", "base_chosen")
                                             if c in vs])), ""]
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
