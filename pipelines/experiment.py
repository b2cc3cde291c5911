"""``gnss-outliers run CONFIG``: every stage of an experiment, reusing what did not change.

ingest -> reference -> features (each dataset) -> train (each train set x model) ->
evaluate (cross-evaluation, when ``stages.evaluate.train_sets`` is set) -> closed loop
(localizer baselines and learned strategies, ``pipelines/closed_loop.py``).

Each stage goes through the runner, so a stage whose inputs did not change is reused;
``--force STAGE`` (repeatable; ``all`` for everything) reruns one. Progress goes to the log
(one line per stage) and to tqdm bars; the closed-loop table is printed at the end.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

from gnss_outliers.features.tables import atomic_write_json

from .config import ConfigError, ExperimentConfig, load_experiment, resolve_data_dir
from .stages import dataset_context, features

log = logging.getLogger("gnss_outliers")

STAGE_NAMES = ("ingest", "reference", "features", "train", "evaluate", "localize", "all")


def train_sets(cfg: ExperimentConfig) -> tuple[str, ...]:
    """The configured train sets, else every dataset on its own."""
    return tuple(cfg.stages.train.train_sets) or tuple(cfg.datasets)


def train_all(cfg: ExperimentConfig, data_dir: Path, force=()) -> list[dict]:
    """Train (or reuse) every model on every train set; one dict per model with
    ``train_set``, ``kind``, ``artifact``, ``cached``, ``model_id``, ``mlflow`` and the test
    block's NLOS F1."""
    from tqdm import tqdm

    from . import training
    todo = [(t, k) for t in train_sets(cfg) for k in cfg.stages.train.models]
    out = []
    for t, k in tqdm(todo, desc="train", unit="model", disable=None):
        t0 = time.perf_counter()
        s = training.train_model(cfg, t, k, data_dir=data_dir,
                                 force=("train" in force or "all" in force))
        log.info("train %s on %s: %s in %.1f s (NLOS F1 %.3f on the test block)", k, t,
                 "reused" if s["cached"] else "trained", time.perf_counter() - t0,
                 s.get("test", {}).get("nlos_f1", float("nan")))
        out.append({"train_set": t, "kind": k, "artifact": s["artifact"], "cached": s["cached"],
                    "model_id": s.get("model_id"), "mlflow": s.get("mlflow", {}),
                    "nlos_f1_test": s.get("test", {}).get("nlos_f1")})
    return out


def prepare_datasets(cfg: ExperimentConfig, data_dir: Path, force=()) -> dict[str, dict]:
    """ingest -> reference -> features for every dataset of the experiment."""
    names = list(dict.fromkeys([*cfg.datasets, *cfg.stages.localize.datasets]))
    out = {}
    for i, name in enumerate(names, 1):
        t0 = time.perf_counter()
        res = features(dataset_context(cfg, name, data_dir, force=force))
        log.info("[%d/%d] %s: features %s (%d rows) in %.1f s", i, len(names), name,
                 "reused" if res.skipped else "built", res.summary.get("sat_epochs", -1),
                 time.perf_counter() - t0)
        out[name] = {"features_dir": str(res.out_dir), "cached": res.skipped}
    return out


def run_experiment(config_path: str | Path, data_dir: Path | None = None, force=()) -> dict:
    """Run every stage of ``config_path``; returns the summary with ``_text`` (the closed-loop
    table) for the command line."""
    from . import closed_loop
    bad = [f for f in force if f not in STAGE_NAMES]
    if bad:
        raise ConfigError(f"--force: unknown stage(s) {bad}; known: {list(STAGE_NAMES)}")
    cfg = load_experiment(config_path)
    data_dir = data_dir or resolve_data_dir()
    force = tuple(force)
    t_start = time.perf_counter()
    timings = {}

    t0 = time.perf_counter()
    log.info("stage 1/4: ingest, reference, features")
    prepared = prepare_datasets(cfg, data_dir, force)
    timings["datasets_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    log.info("stage 2/4: train %s on %s", list(cfg.stages.train.models), list(train_sets(cfg)))
    trained = train_all(cfg, data_dir, force)
    timings["train_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    evaluation = None
    if cfg.stages.evaluate.train_sets:
        from . import crosseval
        log.info("stage 3/4: cross-evaluation")
        ev = crosseval.evaluate(cfg, data_dir,
                                force=("evaluate" in force or "all" in force))
        evaluation = {"out_dir": ev.get("out_dir"), "cached": ev.get("cached"),
                      "headline": ev.get("headline")}
    else:
        log.info("stage 3/4: cross-evaluation skipped (stages.evaluate.train_sets is empty)")
    timings["evaluate_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    log.info("stage 4/4: closed loop on %s",
             list(cfg.stages.localize.datasets or cfg.datasets))
    loop = closed_loop.closed_loop(cfg, data_dir, trained, force)
    timings["closed_loop_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - t_start
    _log_closed_loop(cfg, loop)

    summary = {"experiment": cfg.experiment, "datasets": prepared, "trained": trained,
               "evaluate": evaluation, "closed_loop": {"out_dir": loop["out_dir"],
                                                       "rows": loop["rows"]},
               "timings_s": {k: round(v, 2) for k, v in timings.items()}}
    out = Path(cfg.artifacts_dir) / cfg.experiment / "run_summary.json"
    atomic_write_json(out, summary)
    text = (f"experiment {cfg.experiment}: {timings['total_s']:.1f} s "
            f"(datasets {timings['datasets_s']:.1f}, train {timings['train_s']:.1f}, "
            f"evaluate {timings['evaluate_s']:.1f}, closed loop {timings['closed_loop_s']:.1f})"
            f"\nresults: {loop['out_dir']}\n\n{loop['_text']}")
    return {**summary, "_text": text}


def _log_closed_loop(cfg: ExperimentConfig, loop: dict) -> None:
    """One MLflow run with the closed-loop table (metrics named dataset.group.variant.x)."""
    from .tracking import flatten_metrics, tracked_run, tracking_uri
    uri = tracking_uri(cfg.tracking.uri, cfg.artifacts_dir)
    metrics = {}
    for r in loop["rows"]:
        key = f"{r['dataset']}.{r['group']}.{r['train_set'] or 'none'}.{r['variant']}"
        key = key.replace(":", "_").replace("/", "_").replace("+", "_")
        metrics.update(flatten_metrics({k: r[k] for k in ("err2d_mean_m", "err2d_p95_m",
                                                          "availability", "ms_per_epoch")
                                        if r.get(k) is not None}, key + "."))
    with tracked_run(cfg.tracking.experiment or cfg.experiment, uri, cfg.artifacts_dir,
                     "closed-loop", tags={"stage": "closed_loop"}) as mlflow:
        mlflow.log_metrics(metrics)
        mlflow.log_artifacts(loop["out_dir"], artifact_path="closed_loop")


def run_experiment_command(args) -> dict:
    return run_experiment(args.config, resolve_data_dir(args.data_dir), tuple(args.force or ()))
