"""Cross-evaluation: every model trained on every train set, scored in and out of distribution.

For each train set (one dataset or ``a+b``) and each model (the configured ones plus both
threshold baselines) one *job* trains on the training block of its drives (time blocks per
drive: ``features.splits``), tunes the decision threshold on the validation block, then scores

- in distribution (ID): the test block (after all training time) of each of its own datasets
  and of every test set recorded on one of its drives (a sibling receiver on the same car is
  the same data, never out of distribution);
- out of distribution (OOD): every test set of another drive, whole.

Each test is scored against every label the test set has: ``label`` (the training target:
the dataset's own NLOS label where given, synthetic truth, else the error threshold),
``threshold`` (|pr_error_m| above the label threshold), ``synthetic_truth`` (``true_nlos``),
``dataset`` (the given ``nlos_given`` >= 0 rows, e.g. the smartLoc city-model labels) and
``threshold_given_rows`` (threshold labels on those same rows, to compare like for like).

Outputs (``artifacts/<experiment>/evaluate``): ``matrix.csv`` (one row per model x train set
x test set x label source x class), ``importance.csv`` (permutation importance per model x
feature on ID and OOD tests), PNG figures, ``report.md`` and ``summary.json``; everything
is logged to one MLflow run. Jobs fan out through ``parallel.backend``; every job is seeded
from the experiment seed alone, so the backend does not change the numbers.
"""

from __future__ import annotations

import logging
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from gnss_outliers.features.labels import label_agreement
from gnss_outliers.models.base import subsample_epochs
from gnss_outliers.models.importance import permutation_importance
from gnss_outliers.models.metrics import classification_metrics, regression_metrics

from .config import ExperimentConfig, Parallel, config_hash
from .context import PipelineContext
from .errors import ConfigError
from .executor import run_units
from .runner import StageOutput, run_stage
from .tracking import flatten_metrics, tracked_run
from . import folds, plots
from .folds import model_label
from .fold_report import fold_figures, fold_report
from .training import (BASELINES, DEEP_KINDS, check_model_params, fit_timed,
                       given_or_loaded_tables, label_threshold_m, time_split, train_set)

from gnss_outliers.features.splits import TimeSplit, dataset_drives, sharing_drive

log = logging.getLogger("gnss_outliers")



# --------------------------------------------------------------------------- jobs

@dataclass(frozen=True)
class JobSpec:
    """One (train set, model) job; plain data so that any backend can ship it."""

    kind: str
    params: dict
    train_set: tuple[str, ...]
    test_sets: tuple[str, ...]
    split: TimeSplit
    thresholds_m: dict = field(default_factory=dict)
    importance_repeats: int = 5
    importance_rows: int = 20000
    scatter_points: int = 3000
    seed: int = 0
    feature_set: str = ""     # the set this job was asked for ("": the model's own params)

    @property
    def train_name(self) -> str:
        return "+".join(self.train_set)

    @property
    def label(self) -> str:
        """The model's name in tables: ``kind`` or ``kind [feature set]``."""
        return model_label(self.kind, self.feature_set)

    def run(self, tables: dict[str, pd.DataFrame]) -> dict:
        return run_job(self, tables)


def label_sets(df: pd.DataFrame, threshold_m: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Label source -> (row mask, NLOS labels on those rows) for the labels ``df`` holds."""
    out = {"label": (np.ones(len(df), bool), df["is_nlos"].to_numpy(bool))}
    err = df["pr_error_m"].to_numpy(np.float64)
    out["threshold"] = (np.isfinite(err), np.abs(err) > threshold_m)
    if "true_nlos" in df.columns:
        t = df["true_nlos"]
        ok = t.notna().to_numpy()
        if ok.any():
            out["synthetic_truth"] = (ok, t.fillna(False).to_numpy(bool))
    if "nlos_given" in df.columns:
        g = df["nlos_given"].to_numpy(np.int64)
        ok = g >= 0
        if ok.any():
            out["dataset"] = (ok, g == 1)
            # threshold labels on the same rows, so the two label kinds compare like for like
            out["threshold_given_rows"] = (ok & out["threshold"][0], out["threshold"][1])
    return out


def _cell_rows(spec: JobSpec, test_set: str, test_kind: str, df: pd.DataFrame, p: np.ndarray,
               e: np.ndarray, threshold: float) -> tuple[list[dict], dict]:
    """Matrix rows (per label source and class) and confusion counts of one test."""
    reg = regression_metrics(df["pr_error_m"].to_numpy(np.float64), e)
    rows, confusion = [], {}
    yp_all = p >= threshold
    for source, (mask, y) in label_sets(df, spec.thresholds_m.get(test_set, 10.0)).items():
        y, yp = y[mask], yp_all[mask]
        m = classification_metrics(y, yp)
        confusion[source] = [[int(np.sum(~y & ~yp)), int(np.sum(~y & yp))],
                             [int(np.sum(y & ~yp)), int(np.sum(y & yp))]]
        for cls in ("LOS", "NLOS"):
            c = cls.lower()
            rows.append({"model": spec.label, "feature_set": spec.feature_set,
                         "train_set": spec.train_name, "test_set": test_set,
                         "test_kind": test_kind, "label_source": source, "class": cls,
                         "precision": m[f"{c}_precision"], "recall": m[f"{c}_recall"],
                         "f1": m[f"{c}_f1"], "accuracy": m["accuracy"],
                         "support": int(m[f"n_{c}"]), "n_rows": int(mask.sum()),
                         "threshold": float(threshold), **reg})
    return rows, confusion


def run_job(spec: JobSpec, tables: dict[str, pd.DataFrame]) -> dict:
    """Train one model on one train set and score it on every test set (see module doc)."""
    train_df = pd.concat([tables[n] for n in spec.train_set], ignore_index=True)
    blocks = spec.split.split(train_df)
    model, train_s = fit_timed(spec.kind, spec.params, blocks["train"], blocks["val"])
    tests = [(n, "ID", blocks["test"][blocks["test"]["dataset"] == n]) for n in spec.train_set]
    others = [n for n in spec.test_sets if n not in spec.train_set]
    siblings = set(sharing_drive(spec.train_set, dataset_drives(tables), others))
    tests += [(n, "ID", spec.split.test_rows(tables[n])) if n in siblings
              else (n, "OOD", tables[n]) for n in others]
    rows, confusion, scatter, importance = [], {}, {}, []
    rng = np.random.default_rng(spec.seed)
    for name, kind, df in tests:
        if not len(df):
            continue
        p, e = model.predict_outputs(df)
        r, c = _cell_rows(spec, name, kind, df, p, e, model.threshold_)
        rows += r
        confusion[name] = c
        k = min(len(df), spec.scatter_points)
        idx = np.sort(rng.choice(len(df), k, replace=False))
        scatter[name] = (df["pr_error_m"].to_numpy(np.float64)[idx], e[idx])
        sub = subsample_epochs(df, spec.importance_rows)
        if spec.kind not in BASELINES and sub["is_nlos"].nunique() == 2:
            imp = permutation_importance(model, sub, n_repeats=spec.importance_repeats,
                                         seed=spec.seed, scores=("nlos_f1",))
            imp.insert(0, "test_kind", kind)
            imp.insert(0, "test_set", name)
            imp.insert(0, "train_set", spec.train_name)
            imp.insert(0, "model", spec.label)
            imp["n_rows"] = int(len(sub))
            importance.append(imp)
    return {"kind": spec.label, "train_set": spec.train_name, "rows": rows,
            "confusion": confusion, "scatter": scatter, "train_s": train_s,
            "threshold": float(model.threshold_),
            "importance": (pd.concat(importance, ignore_index=True) if importance
                           else pd.DataFrame())}


def execute(spec, tables: dict[str, pd.DataFrame]) -> dict:
    """Run one job (a :class:`JobSpec` or a ``folds.FoldJob``) on ``tables``."""
    return spec.run(tables)


def run_jobs(specs: list, tables: dict[str, pd.DataFrame], parallel: Parallel) -> list[dict]:
    """Results of every job (:class:`JobSpec` or ``folds.FoldJob``), in the order of
    ``specs``, through the executor on any backend (the tables go to each worker once). Deep
    models start first, for a better packing of the workers."""
    order = sorted(range(len(specs)), key=lambda i: (specs[i].kind not in DEEP_KINDS, i))
    return run_units(execute, [(s,) for s in specs], parallel, shared=tables,
                     desc="cross-evaluation", noun="jobs", order=order, kept=False)


# --------------------------------------------------------------------------- the stage

def evaluation_models(cfg: ExperimentConfig) -> tuple[str, ...]:
    models = cfg.stages.evaluate.models or cfg.stages.train.models
    return tuple(dict.fromkeys([*models, *BASELINES]))


def matrix_datasets(cfg: ExperimentConfig) -> tuple[list[tuple[str, ...]], tuple[str, ...]]:
    """The matrix's train sets and test sets."""
    train_sets = [train_set(t).datasets for t in cfg.stages.evaluate.train_sets]
    test_sets = tuple(cfg.stages.evaluate.test_sets) or tuple(
        dict.fromkeys(n for t in train_sets for n in t))
    return train_sets, test_sets


def job_specs(ctx: PipelineContext, split: TimeSplit) -> list[JobSpec]:
    """The matrix jobs: every model (and feature set) on every train set."""
    cfg = ctx.config
    ev = cfg.stages.evaluate
    train_sets, test_sets = matrix_datasets(cfg)
    names = sorted({n for t in train_sets for n in t} | set(test_sets))
    thresholds = {n: label_threshold_m(ctx, n) for n in names}
    return [JobSpec(kind=k, params=params, train_set=t, test_sets=test_sets,
                    split=split, thresholds_m=thresholds,
                    importance_repeats=ev.importance_repeats, importance_rows=ev.importance_rows,
                    scatter_points=ev.scatter_points, seed=cfg.seed, feature_set=fs)
            for t in train_sets for k in evaluation_models(cfg)
            for fs, params in folds.feature_set_variants(cfg, k)]


def evaluate(ctx: PipelineContext, out_dir=None, *,
             tables: dict[str, pd.DataFrame] | None = None, force: bool = False,
             backend: str | None = None, n_jobs: int | None = None) -> dict:
    """Run the cross-evaluation of ``ctx.config`` and write the evaluate folder (default
    ``<experiment>/evaluate``); returns the summary.

    ``tables``: feature tables by dataset name instead of running the upstream stages;
    ``backend``/``n_jobs`` override ``config.parallel``.
    """
    cfg = ctx.config
    check_model_params(ctx)
    parallel = Parallel.model_validate({**cfg.parallel.model_dump(),
                                        **({"backend": backend} if backend else {}),
                                        **({"n_jobs": n_jobs} if n_jobs else {})})
    ev = cfg.stages.evaluate
    if not ev.train_sets and not ev.leave_one_out:
        raise ConfigError("stages.evaluate: neither train_sets nor leave_one_out is set: "
                          "nothing to evaluate")
    train_sets, test_sets = matrix_datasets(cfg)
    names = {n for t in train_sets for n in t} | set(test_sets)
    if cfg.stages.evaluate.leave_one_out:
        names |= set(cfg.datasets)
    given = tables is not None
    tables, digests = given_or_loaded_tables(ctx, sorted(names), tables, "evaluate")
    st = cfg.stages.train
    # given frames carry their own epochs; else every drive is cut over all its datasets
    split = (TimeSplit.from_frames(tables.values(), st.split, st.guard_s) if given
             else time_split(ctx, sorted(names)))
    specs = job_specs(ctx, split)
    if cfg.stages.evaluate.leave_one_out:
        specs = specs + folds.fold_jobs(cfg, {n: tables[n] for n in cfg.datasets},
                                        evaluation_models(cfg), split)
    out_dir = Path(out_dir) if out_dir else ctx.experiment_dir / "evaluate"
    key = {"features": digests, "specs": [{"type": type(s).__name__, **s.__dict__}
                                          for s in specs],
           "tracking": [ctx.tracking_uri(), ctx.mlflow_experiment]}
    res = run_stage("evaluate", out_dir, key,
                    lambda: _evaluate_compute(ctx, specs, tables, digests, parallel),
                    force=force, provenance={"experiment": cfg.experiment})
    return {**res.summary, "out_dir": str(out_dir), "cached": res.skipped}


def _evaluate_compute(ctx: PipelineContext, specs, tables, digests, parallel: Parallel):
    cfg = ctx.config
    uri, experiment = ctx.tracking_uri(), ctx.mlflow_experiment
    backend, n_jobs = parallel.backend, parallel.n_jobs
    t0 = time.perf_counter()
    results = run_jobs(specs, tables, parallel)
    jobs_s = time.perf_counter() - t0
    is_fold = [isinstance(sp, folds.FoldJob) for sp in specs]
    fold_results = [r for r, f in zip(results, is_fold) if f]
    results = [r for r, f in zip(results, is_fold) if not f]
    specs = [sp for sp, f in zip(specs, is_fold) if not f]
    files: dict[str, bytes] = {}
    figures: dict[str, bytes] = {}
    csv = dict(index=False, float_format="%.6g", lineterminator="\n")
    summary = {"experiment": cfg.experiment, "jobs": len(specs) + len(fold_results),
               "backend": backend, "n_jobs": n_jobs, "jobs_wall_s": round(jobs_s, 2),
               "data_sha256": digests}
    lines = [f"# Cross-evaluation: {cfg.experiment}", "",
             f"{summary['jobs']} jobs on backend `{backend}` with {n_jobs} workers took "
             f"{jobs_s:.1f} s. Every drive (the datasets recorded together) is cut by time "
             f"into blocks {list(cfg.stages.train.split)} (train / validation / test, in that "
             f"order, {cfg.stages.train.guard_s:g} s guard gaps between). Seed {cfg.seed}.", ""]
    headline: dict = {}
    if fold_results:
        ft = folds.fold_tables(fold_results)
        fig = fold_figures(ft)
        figures.update(fig)
        lines += fold_report(ft, fig)
        for name, df in ft.items():
            files[folds.FILES[name]] = df.to_csv(**csv).encode()
        pooled = folds.pooled_ood(ft["folds"])
        summary["folds"] = {"aims": {c: folds.aims(pooled, c, ft["folds"])
                                     for c in folds.DECISIONS},
                            "fold_sets": ft["fold_sets"].to_dict(orient="records"),
                            "statement": folds.generalisation_statement(pooled),
                            "pooled": pooled.to_dict(orient="records")}
        for r in pooled.itertuples():
            headline[f"{folds.model_label(r.model, r.feature_set)}@{r.axis}={r.held_out}"] = {
                "nlos_f1_ood": float(r.f1), "nlos_f1_id": float(r.f1_id),
                "nlos_f1_adaptive_ood": float(r.f1_adaptive),
                "pr_auc_ood": float(r.pr_auc), "ece_ood": float(r.ece)}
    if results:
        matrix = pd.DataFrame.from_records([r for res in results for r in res["rows"]])
        imps = [res["importance"] for res in results if len(res["importance"])]
        importance = pd.concat(imps, ignore_index=True) if imps else pd.DataFrame(
            columns=["model", "train_set", "test_set", "test_kind", "score", "feature"])
        names = sorted({n for sp in specs for n in (*sp.train_set, *sp.test_sets)})
        agreement = label_disagreement({n: tables[n] for n in names},
                                       {n: label_threshold_m(ctx, n) for n in names})
        receivers = receiver_statistics({n: tables[n] for n in names})
        mfig = make_figures(results, matrix, importance, specs)
        figures.update(mfig)
        matrix_headline = headline_numbers(matrix)
        headline.update(matrix_headline)
        lines += render_report(cfg, matrix, importance, agreement, receivers, matrix_headline,
                               mfig, results)
        files["matrix.csv"] = matrix.to_csv(**csv).encode()
        files["importance.csv"] = importance.to_csv(**csv).encode()
        summary.update({"models": sorted({sp.label for sp in specs}),
                        "train_sets": sorted({sp.train_name for sp in specs}),
                        "test_sets": sorted({n for sp in specs
                                             for n in (*sp.test_sets, *sp.train_set)}),
                        "matrix_rows": int(len(matrix)), "label_agreement": agreement,
                        "receivers": receivers})
    summary["headline"] = headline
    summary["train_s"] = {f"{r['kind']}@{r['train_set']}": round(r["train_s"], 3)
                          for r in results}
    summary["train_s"].update({
        f"{folds.model_label(r['kind'], r['feature_set'])}@{a}={h}"
        + (f"-{r['drop']}" if r["drop"] else "") + (f"-seed{r['seed']}" if r["seed"] else ""):
        round(r["train_s"], 3) for r in fold_results for a, h, _, _ in r["folds"]})
    files["report.md"] = ("\n".join(lines) + "\n").encode()
    files.update({f"figures/{k}": v for k, v in figures.items()})
    with tracked_run(experiment, uri, ctx.workspace, "crosseval",
                     tags={"stage": "evaluate", **{f"data_sha256.{n}": d
                                                   for n, d in digests.items()}}) as mlflow:
        run_id = mlflow.active_run().info.run_id
        ev = cfg.stages.evaluate
        mlflow.log_params({"models": ",".join(summary.get("models", evaluation_models(cfg))),
                           "train_sets": ",".join(summary.get("train_sets", [])),
                           "test_sets": ",".join(summary.get("test_sets", [])),
                           "leave_one_out": ",".join(ev.leave_one_out),
                           "feature_sets": ",".join(ev.feature_sets),
                           "backend": backend, "n_jobs": n_jobs, "seed": cfg.seed,
                           "config_hash": config_hash(cfg)})
        mlflow.log_dict(cfg.model_dump(mode="json"), "config/resolved_config.json")
        mlflow.log_metrics({"jobs_wall_s": jobs_s, **flatten_metrics(headline)})
        with tempfile.TemporaryDirectory() as td:
            for rel, data in files.items():
                p = Path(td) / rel
                p.parent.mkdir(parents=True, exist_ok=True)
                p.write_bytes(data)
            mlflow.log_artifacts(td, artifact_path="evaluate")
        summary["mlflow"] = {"run_id": run_id, "tracking_uri": uri, "experiment": experiment}
    return StageOutput({}, summary, files)


# --------------------------------------------------------------------------- analysis

def label_disagreement(tables: dict[str, pd.DataFrame], thresholds: dict[str, float]) -> dict:
    """Per dataset: how threshold labels agree with synthetic truth / the dataset's labels."""
    out = {}
    for name, df in tables.items():
        sets = label_sets(df, thresholds[name])
        mask_t, y_t = sets["threshold"]
        d = {}
        for ref in ("synthetic_truth", "dataset"):
            if ref in sets:
                mask_r, y_r = sets[ref]
                both = mask_t & mask_r
                if both.any():
                    d[f"threshold_vs_{ref}"] = label_agreement(y_t[both], y_r[both])
        if d:
            out[name] = d
    return out


def receiver_statistics(tables: dict[str, pd.DataFrame]) -> dict:
    """C/N0 scale per dataset (receiver): medians overall, of LOS and of high (> 60 deg)
    LOS signals, and the NLOS rate."""
    out = {}
    for name, df in tables.items():
        c = df["cn0_dbhz"].to_numpy(np.float64)
        los = ~df["is_nlos"].to_numpy(bool)
        high = los & (df["el_deg"].to_numpy(np.float64) > 60)
        out[name] = {"rows": int(len(df)), "nlos_fraction": float(np.mean(~los)),
                     "cn0_median_dbhz": float(np.median(c)),
                     "cn0_los_median_dbhz": float(np.median(c[los])) if los.any() else None,
                     "cn0_high_los_median_dbhz": float(np.median(c[high])) if high.any() else None,
                     "cn0_p10_p90_dbhz": [float(np.percentile(c, 10)),
                                          float(np.percentile(c, 90))]}
    return out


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

def _fmt(v, nd=2):
    return "n/a" if v is None or v != v else f"{v:.{nd}f}"


def _md_table(df: pd.DataFrame, nd: int = 2) -> str:
    cols = [str(c) for c in df.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, r in df.iterrows():
        lines.append("| " + " | ".join(_fmt(v, nd) if isinstance(v, float) else str(v)
                                       for v in r.tolist()) + " |")
    return "\n".join(lines)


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
        f1_show[str(c)] = [f"**{v:.2f}**" if flag else _fmt(v) for v, flag in
                           zip(f1[c].to_numpy(), is_id[c].to_numpy())]
    lines = ["## The in/out-of-distribution matrix", "",
             f"{len(results)} jobs (train set × model): ID = the test block of a dataset "
             f"recorded on a training drive (its own or a sibling receiver's), OOD = a whole "
             f"dataset of another drive.", "",
             "### What held out of distribution", ""]
    lines += [f"- {s}" for s in findings(matrix, headline)]
    lines += ["", "### NLOS F1 (training labels; bold = in distribution)", "",
              _md_table(f1_show), "", "![NLOS F1 heat map](figures/nlos_f1_heatmap.png)", ""]
    m = matrix[matrix["label_source"] == "label"]
    per_class = m.pivot_table(index=["model", "train_set", "test_set"], columns="class",
                              values=["precision", "recall", "f1"], aggfunc="first")
    per_class.columns = [f"{cls} {met}" for met, cls in per_class.columns]
    per_class = per_class[[c for c in ("LOS precision", "LOS recall", "LOS f1", "NLOS precision",
                                       "NLOS recall", "NLOS f1") if c in per_class.columns]]
    acc = m[m["class"] == "NLOS"].set_index(["model", "train_set", "test_set"])
    per_class["accuracy"] = acc["accuracy"]
    per_class["rmse_m"] = acc["rmse_m"]
    lines += ["### Per-class metrics and error RMSE", "", _md_table(per_class.reset_index()), ""]
    other = matrix[(matrix["label_source"] != "label") & (matrix["class"] == "NLOS")]
    lines += ["### Other labels", "",
              "The same predictions scored against threshold labels (|error| above the label "
              "threshold), synthetic truth and the dataset's own NLOS labels where present:", ""]
    if len(other):
        t = other.pivot_table(index=["model", "train_set"], columns=["test_set", "label_source"],
                              values="f1", aggfunc="first")
        t.columns = [f"{a} [{b}]" for a, b in t.columns]
        lines += [_md_table(t.reset_index()), ""]
    lines += ["How the labels disagree (threshold labels scored against the reference labels):",
              ""]
    for name, d in agreement.items():
        for k, a in d.items():
            parts = ", ".join(f"{kk} {(_fmt(vv) if isinstance(vv, float) else vv)}"
                              for kk, vv in a.items() if not isinstance(vv, (dict, list)))
            lines.append(f"- {name}, {k.replace('_', ' ')}: {parts}")
    if not agreement:
        lines.append("- no test set carries labels other than threshold labels")
    lines += ["", "### Receivers and normalisation", "",
              "| dataset | rows | NLOS rate | C/N0 median | LOS median | high-LOS median |",
              "|---|---|---|---|---|---|"]
    for name, r in receivers.items():
        lines.append(f"| {name} | {r['rows']} | {_fmt(r['nlos_fraction'])} | "
                     f"{_fmt(r['cn0_median_dbhz'], 1)} | {_fmt(r['cn0_los_median_dbhz'], 1)} | "
                     f"{_fmt(r['cn0_high_los_median_dbhz'], 1)} |")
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
                  "", _md_table(t.reset_index(), 3), ""]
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
