"""``gnss-outliers run CONFIG``: every stage of an experiment, reusing what did not change.

ingest -> reference -> features (each dataset) -> train (each train set x model) ->
evaluate (cross-evaluation and out-of-distribution folds, when ``stages.evaluate`` sets
``train_sets`` or ``leave_one_out``) -> pretrained (the artifacts with their model cards, when
``stages.pretrained.models`` is set: ``pipelines/pretrained.py``) -> closed loop (localizer
baselines and learned strategies, ``pipelines/closed_loop.py``; skipped without
``stages.localize`` variants).

Each stage goes through the runner, so a stage whose inputs did not change is reused;
``--force STAGE`` (repeatable; ``all`` for everything) reruns one. Progress goes to the log
(one line per stage) and to tqdm bars; the closed-loop table is printed at the end.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

from gnss_outliers.features.strict_json import dumps_strict
from gnss_outliers.features.tables import atomic_write_json

from .config import ExperimentConfig, Parallel, config_hash
from .errors import ConfigError
from .context import PipelineContext
from .executor import run_units
from . import closed_loop, crosseval, pretrained, training
from .stages import dataset_context, features
from .tracking import flatten_metrics, tracked_run

log = logging.getLogger("gnss_outliers")

STAGE_NAMES = ("ingest", "reference", "features", "train", "evaluate", "localize", "all")


def train_sets(cfg: ExperimentConfig) -> tuple[str, ...]:
    """The configured train sets, else every dataset on its own."""
    return tuple(cfg.stages.train.train_sets) or tuple(cfg.datasets)


def _train_unit(ctx: PipelineContext, train_set: str, kind: str, force: bool) -> dict:
    """One model on one train set (a unit of the executor)."""
    t0 = time.perf_counter()
    s = training.train_model(ctx, train_set, kind, force=force)
    log.info("train %s on %s: %s in %.1f s (NLOS F1 %.3f on the test block)", kind, train_set,
             "reused" if s["cached"] else "trained", time.perf_counter() - t0,
             s.get("test", {}).get("nlos_f1", float("nan")))
    return {"train_set": train_set, "kind": kind, "artifact": s["artifact"],
            "cached": s["cached"], "model_id": s.get("model_id"), "mlflow": s.get("mlflow", {}),
            "nlos_f1_test": s.get("test", {}).get("nlos_f1")}


def in_this_process(ctx: PipelineContext) -> Parallel:
    """The executor settings for work that stays in this process, one unit after another
    (training writes to one MLflow store; the datasets' stages feed each other): the same
    progress lines and interrupt message as every fan-out."""
    return Parallel(backend="sequential", progress_s=ctx.config.parallel.progress_s)


def train_all(ctx: PipelineContext, force=()) -> list[dict]:
    """Train (or reuse) every model on every train set; one dict per model with
    ``train_set``, ``kind``, ``artifact``, ``cached``, ``model_id``, ``mlflow`` and the test
    block's NLOS F1."""
    cfg = ctx.config
    forced = "train" in force or "all" in force
    units = [(ctx, t, k, forced) for t in train_sets(cfg) for k in cfg.stages.train.models]
    return run_units(_train_unit, units, in_this_process(ctx), desc="train", noun="models",
                     is_cached=lambda r: r["cached"])


def _dataset_unit(ctx: PipelineContext, name: str, force: tuple) -> dict:
    t0 = time.perf_counter()
    res = features(dataset_context(ctx, name, force=force))
    log.info("%s: features %s (%d rows) in %.1f s", name,
             "reused" if res.skipped else "built", res.summary.get("sat_epochs", -1),
             time.perf_counter() - t0)
    return {"features_dir": str(res.out_dir), "cached": res.skipped}


def prepare_datasets(ctx: PipelineContext, force=()) -> dict[str, dict]:
    """ingest -> reference -> features for every dataset of the experiment."""
    cfg = ctx.config
    names = list(dict.fromkeys([*cfg.datasets, *cfg.stages.localize.datasets]))
    done = run_units(_dataset_unit, [(ctx, n, tuple(force)) for n in names],
                     in_this_process(ctx), desc="datasets", noun="datasets",
                     is_cached=lambda r: r["cached"])
    return dict(zip(names, done))


def run_experiment(ctx: PipelineContext, force=()) -> dict:
    """Run every stage of ``ctx.config``; returns the summary with ``_text`` (the closed-loop
    table) for the command line."""
    bad = [f for f in force if f not in STAGE_NAMES]
    if bad:
        raise ConfigError(f"--force: unknown stage(s) {bad}; known: {list(STAGE_NAMES)}")
    cfg = ctx.config
    force = tuple(force)
    training.check_model_params(ctx)  # before any work: a typo fails now, naming the field
    t_start = time.perf_counter()
    timings = {}

    t0 = time.perf_counter()
    log.info("stage 1/4: ingest, reference, features")
    prepared = prepare_datasets(ctx, force)
    timings["datasets_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    log.info("stage 2/4: train %s on %s", list(cfg.stages.train.models), list(train_sets(cfg)))
    trained = train_all(ctx, force)
    timings["train_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    evaluation = None
    if cfg.stages.evaluate.train_sets or cfg.stages.evaluate.leave_one_out:
        log.info("stage 3/4: cross-evaluation")
        ev = crosseval.evaluate(ctx, force=("evaluate" in force or "all" in force))
        evaluation = {"out_dir": ev.get("out_dir"), "cached": ev.get("cached"),
                      "headline": ev.get("headline")}
    else:
        log.info("stage 3/4: cross-evaluation skipped (stages.evaluate sets neither "
                 "train_sets nor leave_one_out)")
    timings["evaluate_s"] = time.perf_counter() - t0
    shipped = None
    if cfg.stages.pretrained.models:
        folds_csv = Path(evaluation["out_dir"]) / "folds.csv" if evaluation else None
        shipped = pretrained.build_pretrained(ctx, trained, folds_csv)

    t0 = time.perf_counter()
    if cfg.stages.localize.variants:
        log.info("stage 4/4: closed loop on %s",
                 list(cfg.stages.localize.datasets or cfg.datasets))
        loop = closed_loop.closed_loop(ctx, trained, force)
        _log_closed_loop(ctx, loop)
    else:
        log.info("stage 4/4: closed loop skipped (stages.localize.variants is empty)")
        loop = {"out_dir": None, "rows": [], "_text": "closed loop skipped"}
    timings["closed_loop_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - t_start

    summary = {"experiment": cfg.experiment, "datasets": prepared, "trained": trained,
               "evaluate": evaluation, "pretrained": shipped, "closed_loop": {"out_dir": loop["out_dir"],
                                                       "rows": loop["rows"]},
               "timings_s": {k: round(v, 2) for k, v in timings.items()}}
    out = ctx.experiment_dir / "run_summary.json"
    atomic_write_json(out, summary)
    text = (f"experiment {cfg.experiment}: {timings['total_s']:.1f} s "
            f"(datasets {timings['datasets_s']:.1f}, train {timings['train_s']:.1f}, "
            f"evaluate {timings['evaluate_s']:.1f}, closed loop {timings['closed_loop_s']:.1f})"
            f"\nresults: {loop['out_dir']}\n\n{loop['_text']}")
    return {**summary, "_text": text}


def closed_loop_metrics(rows: list[dict]) -> dict[str, float]:
    """The closed-loop table as MLflow metrics named ``dataset.group.train_set.variant.x``
    (a pooled train set by its short stable name)."""
    metrics = {}
    for r in rows:
        train = training.train_set(r["train_set"]).name if r["train_set"] else "none"
        key = f"{r['dataset']}.{r['group']}.{train}.{r['variant']}"
        metrics.update(flatten_metrics({k: r[k] for k in ("err2d_mean_m", "err2d_p95_m",
                                                          "availability", "ms_per_epoch")
                                        if r.get(k) is not None}, key + "."))
    return metrics


def _log_closed_loop(ctx: PipelineContext, loop: dict) -> None:
    """One MLflow run with the closed-loop table and the settings it ran with."""
    metrics = closed_loop_metrics(loop["rows"])
    st = ctx.config.stages.localize
    with tracked_run(ctx.mlflow_experiment, ctx.tracking_uri(), ctx.workspace,
                     "closed-loop", tags={"stage": "closed_loop"}) as mlflow:
        mlflow.log_params({"datasets": ",".join(st.datasets or ctx.config.datasets),
                           "variants": ",".join(st.variants),
                           "strategies": ",".join(st.strategies),
                           "strategy_base": st.strategy_base, "prior_base": st.prior_base,
                           "mode": "online" if st.online else "batch",
                           "localizer": dumps_strict(st.localizer, indent=None)[:500],
                           "seed": ctx.config.seed, "config_hash": config_hash(ctx.config)})
        mlflow.log_dict(ctx.config.model_dump(mode="json"), "config/resolved_config.json")
        mlflow.log_metrics(metrics)
        mlflow.log_artifacts(loop["out_dir"], artifact_path="closed_loop")
