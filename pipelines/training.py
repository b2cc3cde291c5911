"""The train stage: one model on one or more datasets' feature tables, tracked in MLflow.

``train_model`` loads the labelled feature tables (the ``features`` stage), splits every
(dataset, sequence) into consecutive time blocks (train / validation / test; rows are never
shuffled across blocks, so the test block is later in time than anything the model saw), fits
the model, lets it tune its decision threshold on the validation block, and scores the test
block next to the threshold baselines fitted on the same training block.

Outputs in the stage folder (``artifacts/<experiment>/<dataset>/train/<kind>`` by default):
``summary.json`` (per-class metrics, regression errors, class balance, training time,
baselines), ``predictions.parquet`` (PREDICTIONS schema over every row, with the block it
belongs to), ``nlos_gnssfgo.csv`` (``tow, prn, isLOS``), PNG figures, and the exported model
artifact folder ``model/`` (written under a temporary name and renamed). The MLflow run gets
the resolved config, data hashes, git revision, metrics, per-epoch curves, the figures and the
artifact folder, which is registered as a version of ``<prefix>-<kind>``; the run id is kept in
the artifact's manifest.
"""

from __future__ import annotations

import contextlib
import logging
import re
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from gnss_outliers.features.artifact import is_artifact
from gnss_outliers.features.errors import MissingDataError
from gnss_outliers.features.lazy import lazy_module
from gnss_outliers.features.strict_json import dumps_strict
from gnss_outliers.features.schemas import FEATURES, PREDICTIONS
from gnss_outliers.features.splits import BLOCKS, TimeSplit, TrainSet, seen_spans
from gnss_outliers.models.base import build_model, frame_sha256
from gnss_outliers.models.metrics import evaluate
from gnss_outliers.models.registry import MODEL_KINDS

from . import stages
from .config import ExperimentConfig, config_hash
from .errors import ConfigError
from .context import PipelineContext
from .model_registry import get_alias_version, log_pyfunc_model, register_model, set_alias
from .runner import StageOutput, run_stage, stage_digest
from .tracking import flatten_metrics, tracked_run

log = logging.getLogger("gnss_outliers")

plots = lazy_module("gnss_outliers.pipelines.plots")  # matplotlib, for the figures only
torch = lazy_module("torch")  # only to pin the thread count before a deep fit

BASELINES = ("cn0_threshold", "elevation_threshold")
GPS_WEEK_S = 604800.0


# --------------------------------------------------------------------------- data

def train_set(value) -> TrainSet:
    """The :class:`TrainSet` of ``'a+b'``, ``'a,b'`` or a list; ConfigError when empty."""
    try:
        return TrainSet.parse(value)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def registered_model_name(cfg: ExperimentConfig, kind: str, names) -> str:
    """``{experiment}-{model}-{train_set}``, e.g. ``demo-xgboost-synthetic_dense``."""
    return f"{cfg.experiment}-{kind}-{train_set(names).name}"


def load_feature_tables(ctx: PipelineContext, names,
                        force=()) -> tuple[dict[str, pd.DataFrame], dict[str, str]]:
    """Each dataset's FEATURES table (running the upstream stages as needed) and a digest of
    each features stage's outputs."""
    tables, digests = {}, {}
    for name in names:
        res = stages.features(stages.dataset_context(ctx, name, force=force))
        tables[name] = res.table("features", FEATURES)
        digests[name] = stage_digest(res)
    return tables, digests


def frame_digest(df: pd.DataFrame) -> str:
    return frame_sha256(df, FEATURES.names)[:16]


def label_threshold_m(ctx: PipelineContext, dataset: str) -> float:
    """The |error| threshold (m) the dataset's threshold labels use."""
    entry = ctx.catalog.datasets.get(dataset)
    thr = entry.label_threshold_m if entry is not None else None
    return float(thr or ctx.config.stages.labels.threshold_m)


def time_split(ctx: PipelineContext, names) -> TimeSplit:
    """The time blocks of every drive of ``names`` (the config's fractions and guard gap),
    cut over the epochs of every dataset of the drive (:func:`stages.drive_epochs`)."""
    st = ctx.config.stages.train
    return TimeSplit.from_epochs(stages.drive_epochs(ctx, names), st.split, st.guard_s)


def class_balance(df: pd.DataFrame) -> dict:
    y = df["is_nlos"].to_numpy(bool)
    return {"rows": int(len(y)), "n_los": int((~y).sum()), "n_nlos": int(y.sum()),
            "nlos_fraction": float(y.mean()) if len(y) else float("nan")}


def check_model_params(ctx: PipelineContext) -> None:
    """Every model section of ``stages.train.params`` builds (known names, right types), also
    for models this run does not train; else a ConfigError naming the file and the field."""
    for kind, params in ctx.config.stages.train.params.items():
        try:
            build_model(kind, params)
        except ValueError as exc:
            m = re.search(r"parameter(?:\(s\))? \[?'([^']+)'", str(exc))
            field = f"stages.train.params.{kind}" + (f".{m.group(1)}" if m else "")
            raise ConfigError(f"{ctx.config_label}: field '{field}': {exc}") from None


def model_params(cfg: ExperimentConfig, kind: str) -> dict:
    """The config's parameters for ``kind`` with the experiment seed unless one is given."""
    params = dict(cfg.stages.train.params.get(kind, {}))
    params.setdefault("seed", int(cfg.seed))
    return params


# --------------------------------------------------------------------------- scoring

def score(model, df: pd.DataFrame) -> tuple[dict, np.ndarray, np.ndarray]:
    """Test metrics of a fitted model on ``df`` (labels ``is_nlos``, target ``pr_error_m``):
    ``(metrics, p_nlos, pr_error_pred_m)``."""
    p, e = model.predict_outputs(df)
    m = evaluate(df["is_nlos"].to_numpy(bool), p, df["pr_error_m"].to_numpy(np.float64), e,
                 threshold=model.threshold_)
    return m, p, e


#: models trained by Lightning, which seeds torch's global generator
DEEP_KINDS = ("lstm", "te_lstm")
# two deep fits in one process (a thread pool) must not interleave, or their initial weights
# depend on the timing
_DEEP_FIT_LOCK = threading.Lock()


def fit_timed(kind: str, params: dict, train: pd.DataFrame, val: pd.DataFrame):
    """``(model, seconds)``: a model of ``kind`` fitted on ``train`` (threshold on ``val``);
    deep models one at a time per process."""
    if kind in DEEP_KINDS:  # the other kinds never load torch (3 s of start-up)
        torch.set_num_threads(1)
    try:
        model = build_model(kind, params)
    except ValueError as exc:
        raise ConfigError(f"stages.train.params.{kind}: {exc}") from None
    with _DEEP_FIT_LOCK if kind in DEEP_KINDS else contextlib.nullcontext():
        t0 = time.perf_counter()
        model.fit(train, val)
        return model, time.perf_counter() - t0


def training_history(model) -> dict[str, list[float]]:
    """Per-epoch curves a model exposes as ``history_`` (dict of lists or list of dicts)."""
    h = getattr(model, "history_", None)
    if not h:
        return {}
    if isinstance(h, dict):
        return {str(k): [float(x) for x in v] for k, v in h.items()
                if isinstance(v, (list, tuple, np.ndarray))}
    out: dict[str, list[float]] = {}
    for row in h:
        for k, v in row.items():
            if isinstance(v, (int, float, np.floating)) and not isinstance(v, bool):
                out.setdefault(str(k), []).append(float(v))
    return out


def gnssfgo_csv(times_gps_s, sv_ids, is_nlos) -> bytes:
    """The NLOS list gnssFGO reads: ``tow`` (GPS seconds of week), ``prn`` (``G05``),
    ``isLOS`` (1 LOS, 0 NLOS)."""
    t = np.asarray(times_gps_s, np.float64)
    df = pd.DataFrame({"tow": np.round(np.mod(t, GPS_WEEK_S), 3),
                       "prn": np.asarray(sv_ids, dtype=object),
                       "isLOS": (~np.asarray(is_nlos, bool)).astype(np.int64)})
    return df.to_csv(index=False, lineterminator="\n").encode()


# --------------------------------------------------------------------------- fitting

@dataclass
class FitResult:
    """A model fitted on the training block, its time blocks and its scores."""

    model: object
    frame: pd.DataFrame                  # the features, sorted; blocks index into it
    blocks: dict[str, pd.DataFrame]
    train_s: float
    test_metrics: dict
    val_metrics: dict
    p_test: np.ndarray
    e_test: np.ndarray


def check_window(kind: str, params: dict, split: TimeSplit) -> None:
    """ConfigError when the model reads more past epochs than the split's guard gap spans."""
    window = int(build_model(kind, params).params.get("window_length", 0) or 0)
    try:
        split.check_window(window, f"model '{kind}'")
    except ValueError as exc:
        raise ConfigError(f"stages.train.guard_s: {exc}") from None


def fit_on_blocks(df: pd.DataFrame, kind: str, params: dict, split) -> FitResult:
    """Split a FEATURES table into the time blocks of its drives (``split``: a
    :class:`TimeSplit`, or fractions cutting the drives found in ``df``), fit ``kind`` on the
    training block (threshold tuned on the validation block) and score the test block."""
    if kind not in MODEL_KINDS:
        raise ConfigError(f"unknown model '{kind}'; known: {list(MODEL_KINDS)}")
    df = FEATURES.validate(df, where="training features")
    df = df.sort_values(["dataset", "time_gps_s", "sv_id"], kind="stable", ignore_index=True)
    if not isinstance(split, TimeSplit):
        split = TimeSplit.from_frames([df], split)
    check_window(kind, params, split)
    blocks = split.split(df)
    train, val, test = blocks["train"], blocks["val"], blocks["test"]
    names = "+".join(sorted(map(str, pd.unique(df["dataset"])))) or "features"
    if not len(train) or not len(test):
        raise MissingDataError(f"{names}: split {list(split.fractions)} leaves {len(train)} "
                               f"training and {len(test)} test rows")
    if train["is_nlos"].nunique() < 2:
        raise MissingDataError(f"{names}: the training block holds one class only")
    model, train_s = fit_timed(kind, params, train, val)
    test_metrics, p_test, e_test = score(model, test)
    val_metrics = score(model, val)[0] if len(val) else {}
    return FitResult(model, df, blocks, train_s, test_metrics, val_metrics, p_test, e_test)


# --------------------------------------------------------------------------- the stage

def given_or_loaded_tables(ctx: PipelineContext, names, tables, stage: str):
    """(tables, digests) for ``names``: the given feature frames (validated), else the
    feature stages' outputs."""
    if tables is None:
        return load_feature_tables(ctx, names)
    missing = [n for n in names if n not in tables]
    if missing:
        raise MissingDataError(f"no feature table given for {missing}")
    tables = {n: FEATURES.validate(tables[n], where=f"{stage}: {n}") for n in names}
    return tables, {n: frame_digest(tables[n]) for n in names}


def default_train_dir(ctx: PipelineContext, names, kind: str) -> Path:
    return ctx.experiment_dir / train_set(names).name / "train" / kind


def train_model(ctx: PipelineContext, dataset_names, kind: str, out_dir=None, *,
                tables: dict[str, pd.DataFrame] | None = None, force: bool = False) -> dict:
    """Train ``kind`` on the datasets ``dataset_names`` (pooled; each split by its own time
    blocks) and write the train stage folder.

    ``tables``: feature tables by dataset name, instead of running the upstream stages.
    Returns the summary (also in ``summary.json``), with ``out_dir``, ``artifact`` and
    ``cached``.
    """
    cfg = ctx.config
    names = train_set(dataset_names).datasets
    if kind not in MODEL_KINDS:
        raise ConfigError(f"unknown model '{kind}'; known: {list(MODEL_KINDS)}")
    check_model_params(ctx)
    given = tables is not None
    tables, digests = given_or_loaded_tables(ctx, names, tables, "train")
    out_dir = Path(out_dir) if out_dir else default_train_dir(ctx, names, kind)
    params = model_params(cfg, kind)
    # the resolved parameters: a changed default (the feature set, say) retrains
    st = cfg.stages.train
    # given frames carry their own epochs; else every drive is cut over all its datasets
    split = (TimeSplit.from_frames([tables[n] for n in names], st.split, st.guard_s) if given
             else time_split(ctx, names))
    key = {"features": digests, "kind": kind, "params": build_model(kind, params).params,
           "seed": cfg.seed, "split": list(cfg.stages.train.split),
           "guard_s": cfg.stages.train.guard_s,
           "cuts": {d: list(b.cuts_gps_s) for d, b in split.drives.items()},
           "tracking": [ctx.tracking_uri(), ctx.mlflow_experiment],
           "register": cfg.stages.train.register_models,
           "registered_name": registered_model_name(cfg, kind, names)}
    if not force and not is_artifact(out_dir / "model"):
        force = True
    res = run_stage("train", out_dir, key,
                    lambda: _train_compute(ctx, names, kind, params, tables, digests, split,
                                           out_dir),
                    force=force, provenance={"dataset": "+".join(names), "model_kind": kind})
    return {**res.summary, "out_dir": str(out_dir), "artifact": str(out_dir / "model"),
            "cached": res.skipped}




def _train_compute(ctx: PipelineContext, names, kind, params, tables, digests,
                   split: TimeSplit, out_dir: Path) -> StageOutput:
    cfg = ctx.config
    df = pd.concat([tables[n] for n in names], ignore_index=True)
    fit = fit_on_blocks(df, kind, params, split)
    model, blocks, train_s, df = fit.model, fit.blocks, fit.train_s, fit.frame
    train, val, test = blocks["train"], blocks["val"], blocks["test"]
    test_metrics, val_metrics, p_test, e_test = (fit.test_metrics, fit.val_metrics, fit.p_test,
                                                 fit.e_test)
    t0 = time.perf_counter()
    model.predict_outputs(test)
    predict_ms = (time.perf_counter() - t0) * 1e3

    baselines = {}
    for b in BASELINES:
        if b == kind:
            continue
        bm, _ = fit_timed(b, model_params(cfg, b), train, val)
        bmet = score(bm, test)[0]
        bmet["feature_threshold"] = float(bm.feature_threshold_)
        baselines[b] = bmet

    summary = {
        "dataset": "+".join(names), "datasets": list(names), "model_kind": kind,
        "feature_set": model.params["feature_set"],
        "feature_names": list(model.feature_names_),
        "calibration": model.calibrator_.to_state(),
        "label_rule": model.label_rule_, "split": list(cfg.stages.train.split),
        "guard_s": cfg.stages.train.guard_s,
        "cuts_gps_s": {d: list(b.cuts_gps_s) for d, b in split.drives.items()},
        "class_balance": {b: class_balance(blocks[b]) for b in BLOCKS},
        "guard_rows": int(len(df) - sum(len(blocks[b]) for b in BLOCKS)),
        "decision_threshold": float(model.threshold_),
        "test": test_metrics, "val": val_metrics,
        "baselines": baselines,
        "train_s": round(train_s, 3), "predict_test_ms": round(predict_ms, 2),
        "params": {k: (list(v) if isinstance(v, tuple) else v) for k, v in model.params.items()},
        "data_sha256": {"features": digests, "training_rows": model.training_data_sha256_},
    }
    history = training_history(model)

    # predictions over every row (deep models see the full history of each track)
    p_all, e_all = model.predict_outputs(df)
    block_of = np.full(len(df), "guard", dtype=object)   # rows in a gap between blocks
    for b in BLOCKS:
        block_of[blocks[b].index.to_numpy()] = b

    files: dict[str, bytes] = {}
    files["confusion_test.png"] = plots.confusion_png(
        test["is_nlos"].to_numpy(bool), p_test >= model.threshold_,
        f"{kind} on {'+'.join(names)} (test block)")
    files["error_scatter_test.png"] = plots.error_scatter_png(
        test["pr_error_m"].to_numpy(), e_test, f"{kind}: predicted vs true error (test)",
        seed=cfg.seed)
    if history:
        files["training_curves.png"] = plots.curves_png(history, f"{kind} training")
    files["nlos_gnssfgo.csv"] = gnssfgo_csv(df["time_gps_s"], df["sv_id"],
                                            p_all >= model.threshold_)

    reg_name = registered_model_name(cfg, kind, names)
    uri = ctx.tracking_uri()
    with tracked_run(ctx.mlflow_experiment, uri, ctx.workspace,
                     f"train-{kind}-{train_set(names).name}",
                     tags={"stage": "train", "model_kind": kind, "dataset": "+".join(names),
                           "feature_set": model.params["feature_set"],
                           **{f"data_sha256.{n}": d for n, d in digests.items()},
                           "training_data_sha256": model.training_data_sha256_}) as mlflow:
        run = mlflow.active_run()
        run_id = run.info.run_id
        summary["mlflow"] = {"run_id": run_id, "tracking_uri": uri,
                             "experiment": ctx.mlflow_experiment}
        mlflow.log_params({"model_kind": kind, "datasets": "+".join(names),
                           "feature_set": model.params["feature_set"],
                           "split": ",".join(map(str, cfg.stages.train.split)),
                           "seed": cfg.seed, "config_hash": config_hash(cfg),
                           **{f"model.{k}": str(v)[:500] for k, v in model.params.items()}})
        mlflow.log_dict(cfg.model_dump(mode="json"), "config/resolved_config.json")
        for name, vals in history.items():
            for step, v in enumerate(vals):
                if np.isfinite(v):
                    mlflow.log_metric(f"epoch.{name}", v, step=step)
        mlflow.log_metrics({**flatten_metrics(test_metrics, "test."),
                            **flatten_metrics(val_metrics, "val."),
                            **flatten_metrics(baselines, "baseline."),
                            "train_s": train_s})
        # the artifact carries the run id; written under a temporary name, then renamed
        training = {"datasets": list(names), "train_set": train_set(names).name,
                    "drives": sorted(set(split.drives)),
                    "seen_drive_spans_gps_s": seen_spans(blocks)}
        art = model.save(out_dir / "model", metrics={"test": test_metrics},
                         mlflow_run_id=run_id, training=training)
        model_uri = log_pyfunc_model(art, model.feature_names_, test.head(8))
        summary["mlflow"]["model_uri"] = model_uri
        version = None
        if cfg.stages.train.register_models:
            version = register_model(reg_name, model_uri, tags={
                "datasets": "+".join(names), "model_kind": kind,
                "nlos_f1_test": test_metrics["nlos_f1"], "run_id": run_id})
            summary["mlflow"].update({"registered_model": reg_name, "version": version})
            alias = cfg.promotion.alias
            if get_alias_version(reg_name, alias, uri) is None:
                # the first version of an experiment's model is its champion; later ones
                # are promoted by `retrain` on data neither was trained on
                set_alias(reg_name, version, alias, uri)
                summary["mlflow"]["alias"] = alias
                mlflow.set_tag("promotion", f"first {alias}")
        summary["model_id"] = f"{reg_name}/{version}" if version else f"{kind}:{run_id}"
        with tempfile.TemporaryDirectory() as td:
            for rel, data in files.items():
                (Path(td) / rel).write_bytes(data)
            (Path(td) / "summary.json").write_text(dumps_strict(summary))
            mlflow.log_artifacts(td, artifact_path="outputs")

    preds = pd.DataFrame({"time_gps_s": df["time_gps_s"].to_numpy(np.float64),
                          "sv_id": df["sv_id"].to_numpy(object),
                          "p_nlos": p_all, "pr_error_pred_m": e_all,
                          "model_id": summary["model_id"], "dataset": df["dataset"].to_numpy(object),
                          "block": block_of, "is_nlos_pred": p_all >= model.threshold_})
    if len(names) > 1 and preds.duplicated(["time_gps_s", "sv_id"]).any():
        # keys collide across datasets only when they share epochs; keep one table per dataset
        tables_out = {f"predictions_{n}": (preds[preds["dataset"] == n], PREDICTIONS)
                      for n in names}
    else:
        tables_out = {"predictions": (preds, PREDICTIONS)}
    log.info("train %s on %s: NLOS F1 %.3f (C/N0 baseline %.3f), %.1f s", kind, "+".join(names),
             test_metrics["nlos_f1"], baselines.get("cn0_threshold", test_metrics)["nlos_f1"],
             train_s)
    return StageOutput(tables_out, summary, files)
