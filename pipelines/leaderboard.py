"""The leaderboard: every predictor on every labelled dataset it never trained on, and every
localizer variant and the closed loop on every drive with ground truth, beside the peers, in
one run (``gnss-outliers leaderboard``, ``gnss_outliers.leaderboard``).

**The predictor board.** Predictors: every pretrained model (package data
``gnss_outliers/pretrained/<NAME>/``, ``pretrained:NAME``) and every model of the MLflow
registry (its ``champion`` alias, else its latest version), or the models named; and the
rules. Datasets: every dataset of the catalog (the built-in one merged with the user's) whose
files are present and that carries its own labels (``label_rule`` ``dataset``: the smartLoc
city model, the UrbanNav 2021 3-D map; ``synthetic_truth`` for a generated drive named with
``--datasets``; only those rows are scored, never threshold labels), or the datasets named.
A model is scored only on the cells it never trained on, **by drive**: a dataset is "seen"
when any dataset of its drive is among the model's training datasets (its manifest's
``training``; ``features.splits.sharing_drive``, ``Catalog.drive``), and those cells are shown
as seen, not scored. A model whose manifest names no training data has no cell scored.
Rules, each fitted on every labelled row of its training datasets:

- ``cn0_threshold`` and ``cn0_elevation_threshold`` **· other drives**: per cell, fitted on
  every labelled dataset of the board on another drive (never seen by construction);
- the same two **· as <model>**: fitted on the model's own training datasets (where they are
  all labelled datasets of this catalog), scored on the model's unseen cells only;
- ``cn0_threshold_oracle``: the C/N0 rule tuned on each dataset's own labels (an oracle: it
  needs the target's labels).

A pretrained model trained on every labelled drive of the shared data is "seen" on all of
them; beside it, ``<model> · protocol cell`` rows carry its model card's scores of the same
configuration in the protocol's cell folds (trained on another receiver and another drive:
``pipelines/folds.py``), so its board row says what it does on a drive it never saw.

Scores (``pipelines.folds.score``): NLOS F1, precision and recall at the predictor's own
threshold (a model's tuned ``decision_threshold``, 0.5 for a rule), and for models the F1 of
the causal, label-free adaptive threshold beside it (``folds.adaptive_decisions``); PR-AUC,
ECE, the pseudorange-error regression RMSE (a rule predicts its class-median error) and the row
counts. The summary pools per predictor the mean over its scored cells, beside the oracle's
mean over the *same* cells.

**The localizer board.** Every registered noise variant (``estimation.registry``) online on
every dataset of the board with ground truth, through the localize stage a user runs (cached by
the stage runner), and the closed loop of every model on the board (pretrained, registered or
named): the pre-registered strategy ``inflate`` on a base chosen before the test on the
model's own training drives (``closed_loop.choose_bases``: the static variant with the lowest
mean online error there, outside their test blocks), on the drives it never saw. Columns:
online mean and p95 2-D error, availability, ms per epoch. Peer rows (``pipelines.peers``:
RTKLIB single point, libRSF) run in the same call.

Outputs in ``--out``: ``leaderboard.json`` (strict JSON), ``leaderboard.md`` and a
self-contained ``leaderboard.html`` (``pipelines.leaderboard_report``), written atomically with
a manifest (``runner.commit_outputs``), and one MLflow run with the headline metrics and the
three files as artifacts.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from gnss_outliers import __version__
from gnss_outliers.estimation import registry as noise_registry
from gnss_outliers.features import schemas as S
from gnss_outliers.features.errors import (ArtifactError, MissingDataError, SchemaError)
from gnss_outliers.features.splits import sharing_drive
from gnss_outliers.features.strict_json import to_strict
from gnss_outliers.models.base import build_model

from . import closed_loop, folds, localize, peers, prediction
from .config import AUTO, missing_files
from .context import PipelineContext
from .errors import ConfigError
from .model_registry import mlflow_client, resolve_model
from gnss_outliers.features.model_ref import DEFAULT_PRETRAINED as DEFAULT_ALIAS
from gnss_outliers.features.model_ref import (PRETRAINED_PREFIX, available_pretrained,
                                              parse_model_ref, pretrained_default)
from .executor import run_units
from .leaderboard_report import html_report, markdown_report
from .runner import StageOutput, commit_outputs
from .stages import dataset_context, features, ingest
from .training import model_params
from .tracking import flatten_metrics, git_revision, tracked_run

log = logging.getLogger("gnss_outliers")

STAGE = "leaderboard"
JSON_FILE, MD_FILE, HTML_FILE = "leaderboard.json", "leaderboard.md", "leaderboard.html"
FORMAT = "gnss-outliers-leaderboard"
FORMAT_VERSION = 1
#: the rules of the predictor board, fitted on the data their row names
RULES = ("cn0_threshold", "cn0_elevation_threshold")
ORACLE = folds.ORACLE
OTHER_DRIVES = "other drives"
#: the predictor-board rows read off a pretrained model's card (the protocol's cell folds)
PROTOCOL_SUFFIX = "· protocol cell"
PROTOCOL_FIT = "another receiver and drive (the protocol's cell fold, from its card)"
#: the closed loop's pre-registered strategy
CLOSED_LOOP_STRATEGY = "inflate"
#: the registry alias a registered model is scored at, when set
ALIAS = "champion"
SEEN, UNKNOWN, SCORED, FAILED = "seen", "training data unknown", "scored", "failed"
#: the score columns of the predictor board, in table order
SCORE_COLUMNS = ("f1", "f1_adaptive", "pr_auc", "ece", "precision", "recall", "rmse_m",
                 "n_rows", "nlos_fraction", "threshold")
LOCALIZER_COLUMNS = ("err2d_mean_m", "err2d_p95_m", "availability", "ms_per_epoch")


# --------------------------------------------------------------------------- models

def pretrained_models() -> list[str]:
    """``pretrained:NAME`` of every artifact folder shipped with the package (none when there
    are none; the ``default`` alias is not a model of its own)."""
    return [PRETRAINED_PREFIX + n for n in available_pretrained() if n != DEFAULT_ALIAS]


def resolve_reference(ctx: PipelineContext, ref: str) -> Path:
    """The local, checksum-verified artifact folder of a model reference (``pretrained:NAME``,
    an artifact folder, ``models:/NAME@ALIAS``, ``models:/NAME/VERSION``): the one place the
    board turns a reference into a folder."""
    return resolve_model(ctx, ref).path


def registered_models(ctx: PipelineContext) -> list[str]:
    """``models:/NAME@champion`` (else ``models:/NAME/<latest>``) of every model in the
    experiment's MLflow registry."""
    client = mlflow_client(ctx.tracking_uri())
    out = []
    for rm in sorted(client.search_registered_models(), key=lambda m: m.name):
        aliases = getattr(rm, "aliases", None) or {}
        if ALIAS in aliases:
            out.append(f"models:/{rm.name}@{ALIAS}")
            continue
        versions = [int(v.version) for v in client.search_model_versions(f"name='{rm.name}'")]
        if versions:
            out.append(f"models:/{rm.name}/{max(versions)}")
    return out


@dataclass(frozen=True)
class BoardModel:
    """A model on the board: its reference, where it came from, its artifact folder and what
    its manifest says it was trained on."""

    ref: str
    source: str                      # pretrained, registered or given
    artifact: str
    kind: str
    feature_set: str
    threshold: float
    train_datasets: tuple[str, ...]
    train_drives: tuple[str, ...]    # the manifest's drives (names of the training drives)
    #: a pretrained card's "cell" folds: dataset -> the protocol's scores of the same
    #: configuration trained on another receiver and another drive
    protocol_cells: dict = field(default_factory=dict)

    @property
    def label(self) -> str:
        return parse_model_ref(self.ref).label if not self.ref.startswith(
            PRETRAINED_PREFIX) else self.ref

    @property
    def known_training(self) -> bool:
        return bool(self.train_datasets or self.train_drives)


def board_model(ctx: PipelineContext, ref: str, source: str) -> BoardModel:
    """The :class:`BoardModel` of ``ref`` (its artifact resolved and checksum-verified)."""
    art = resolve_reference(ctx, ref)
    man = json.loads((art / "manifest.json").read_text())
    tr = man.get("training") or {}
    thr = (man.get("label") or {}).get("decision_threshold")
    cells = (((man.get("card") or {}).get("honest_protocol") or {}).get("cell") or {})
    return BoardModel(str(ref), source, str(art), str(man.get("model_kind", "?")),
                      str(man.get("feature_set", "")),
                      float(thr) if isinstance(thr, (int, float)) else 0.5,
                      tuple(str(x) for x in tr.get("datasets") or ()),
                      tuple(str(x) for x in tr.get("drives") or ()),
                      dict(cells.get("folds") or {}))


def model_drives(model: BoardModel, drive_of) -> set[str]:
    """The drives a model trained on: those of its training datasets (``drive_of``: the
    catalog's drive, the dataset's own name for one the catalog lacks) and its manifest's."""
    return {drive_of(n) for n in model.train_datasets} | set(model.train_drives)


def seen_cells(model: BoardModel, datasets, drive_of) -> dict[str, str]:
    """``{dataset: status}``: ``seen`` where a dataset shares a drive with the model's
    training data, ``scored`` where it does not, ``training data unknown`` for every dataset
    when the manifest names no training data."""
    if not model.known_training:
        return {d: UNKNOWN for d in datasets}
    drives = {n: drive_of(n) for n in (*datasets, *model.train_datasets)}
    hit = set(sharing_drive(model.train_datasets, drives, datasets))
    hit |= {d for d in datasets if drives[d] in model.train_drives}
    return {d: SEEN if d in hit else SCORED for d in datasets}


def board_models(ctx: PipelineContext, refs=None) -> list[BoardModel]:
    """The named models (``refs``), else every pretrained and every registered one."""
    if refs:
        return [board_model(ctx, r, "pretrained" if str(r).startswith(PRETRAINED_PREFIX)
                            else "given") for r in dict.fromkeys(refs)]
    default = pretrained_default()
    out = [board_model(ctx, r, "pretrained" + (f" ({PRETRAINED_PREFIX}{DEFAULT_ALIAS})"
                                               if r == PRETRAINED_PREFIX + str(default)
                                               else ""))
           for r in pretrained_models()]
    return out + [board_model(ctx, r, "registered") for r in registered_models(ctx)]


# --------------------------------------------------------------------------- datasets

def _drive_of(ctx: PipelineContext):
    return lambda n: ctx.catalog.drive(n) if n in ctx.catalog.datasets else n


def board_datasets(ctx: PipelineContext, names=None) -> list[str]:
    """The named datasets (each in the catalog, its files present), else every catalog
    dataset recorded from files (not generated) whose files are all present."""
    if names:
        out = []
        for n in dict.fromkeys(names):
            e = ctx.catalog.entry(n)   # ConfigError listing the catalog
            miss = missing_files(e, ctx.data_dir)
            if miss:
                raise MissingDataError(f"--datasets: dataset '{n}': missing file {miss[0]} "
                                       f"(data directory {ctx.data_dir})")
            out.append(n)
        return out
    return [n for n, e in sorted(ctx.catalog.datasets.items())
            if e.files and not missing_files(e, ctx.data_dir)]


#: the label rules that are a dataset's own labels (``features.labels``): a city model or 3-D
#: map, a generated drive's exact truth; threshold labels from the reference are not
OWN_LABEL_RULES = ("dataset", "synthetic_truth")


def own_labels(ctx: PipelineContext, dataset: str) -> bool:
    """Whether the dataset's observations carry labels of its own (``nlos`` 0/1, or a
    generated drive's ``true_nlos``)."""
    obs = ingest(dataset_context(ctx, dataset)).table("observations", S.OBSERVATIONS)
    if "nlos" in obs.columns and bool(np.isin(obs["nlos"].to_numpy(), (0, 1)).any()):
        return True
    return "true_nlos" in obs.columns and bool(obs["true_nlos"].notna().any())


def labelled_table(ctx: PipelineContext, dataset: str) -> pd.DataFrame:
    """The features rows of ``dataset`` that carry the dataset's own label."""
    res = features(dataset_context(ctx, dataset))
    df = res.table("features", S.FEATURES)
    return df[df["label_rule"].astype(str).isin(OWN_LABEL_RULES)].reset_index(drop=True)


# --------------------------------------------------------------------------- predictor board

def _cell(predictor: str, kind: str, fit_on: str, dataset: str, drive: str, status: str,
          scores: dict | None = None, note: str = "") -> dict:
    row = {"predictor": predictor, "kind": kind, "fit_on": fit_on, "dataset": dataset,
           "drive": drive, "status": status, "note": note}
    row.update({c: (scores or {}).get(c, float("nan")) for c in SCORE_COLUMNS})
    return row


def _scores(df: pd.DataFrame, p: np.ndarray, e: np.ndarray, threshold: float,
            adaptive: bool) -> dict:
    y = df["is_nlos"].to_numpy(bool)
    dec = folds.adaptive_decisions(df, p, threshold) if adaptive else None
    return folds.score(y, p, threshold, 10, dec, df["pr_error_m"].to_numpy(np.float64),
                       np.asarray(e, np.float64))


def model_predictions(ctx: PipelineContext, model: BoardModel, dataset: str,
                      table: pd.DataFrame) -> tuple[pd.DataFrame, np.ndarray, np.ndarray]:
    """The model's predictions on the labelled rows ``table`` of ``dataset``, through the
    predict stage (cached): ``(rows with a finite prediction, p_nlos, predicted error)``."""
    out = ctx.experiment_dir / dataset / "predict" / parse_model_ref(model.ref).folder_name
    res = prediction.predict(ctx, dataset, model.artifact, out, effect=False)
    preds = res.table("predictions", S.PREDICTIONS)[["time_gps_s", "sv_id", "p_nlos",
                                                     "pr_error_pred_m"]]
    m = table.merge(preds, on=["time_gps_s", "sv_id"], how="inner", validate="one_to_one")
    m = m[np.isfinite(m["p_nlos"].to_numpy(np.float64))].reset_index(drop=True)
    return m, m["p_nlos"].to_numpy(np.float64), m["pr_error_pred_m"].to_numpy(np.float64)


def fit_rule(ctx: PipelineContext, kind: str, frames: list[pd.DataFrame]):
    """Rule ``kind`` fitted on every row of ``frames`` (the config's parameters)."""
    return build_model(kind, model_params(ctx.config, kind)).fit(
        pd.concat(frames, ignore_index=True))


def predictor_board(ctx: PipelineContext, models: list[BoardModel], datasets: list[str]
                    ) -> tuple[pd.DataFrame, list[str]]:
    """Every cell of the predictor board (one row per predictor and dataset) and notes."""
    drive_of = _drive_of(ctx)
    notes: list[str] = []
    tables = {}
    for d in datasets:
        if own_labels(ctx, d):
            t = labelled_table(ctx, d)
            if len(t) and t["is_nlos"].nunique() == 2:
                tables[d] = t
                continue
        notes.append(f"{d}: no labels of its own (or one class only): not on the predictor "
                     f"board")
    names = sorted(tables)
    rows = []
    for m in models:
        status = seen_cells(m, names, drive_of)
        scored = [d for d in names if status[d] == SCORED]
        for d in names:
            if status[d] != SCORED:
                rows.append(_cell(m.label, "model", "its training data", d, drive_of(d),
                                  status[d]))
                continue
            try:
                df, p, e = model_predictions(ctx, m, d, tables[d])
            except (ArtifactError, SchemaError, MissingDataError, ValueError) as exc:
                rows.append(_cell(m.label, "model", "its training data", d, drive_of(d),
                                  FAILED, note=str(exc).splitlines()[0][:300]))
                continue
            rows.append(_cell(m.label, "model", "its training data", d, drive_of(d), SCORED,
                              _scores(df, p, e, m.threshold, adaptive=True)))
        # the rules fitted on the model's own training datasets, on its unseen cells
        fit = [n for n in m.train_datasets]
        if not scored or not m.train_datasets:
            continue
        missing = [n for n in fit if n not in ctx.catalog.datasets]
        if missing:
            notes.append(f"{m.label}: training dataset(s) {missing} not in this catalog: no "
                         f"rule beside it")
            continue
        frames = [tables[n] if n in tables else _labelled_or_none(ctx, n) for n in fit]
        if any(f is None for f in frames):
            notes.append(f"{m.label}: a training dataset has no labels or files here: no rule "
                         f"beside it")
            continue
        for kind in RULES:
            rule = fit_rule(ctx, kind, frames)
            for d in names:
                if status[d] != SCORED:
                    continue
                p, e = rule.predict_outputs(tables[d])
                rows.append(_cell(kind, "rule", f"as {m.label}", d, drive_of(d), SCORED,
                                  _scores(tables[d], p, e, 0.5, adaptive=False)))
    # a pretrained model saw every labelled drive: beside its "seen" cells, the protocol's
    # scores of the same configuration in the cell that never trained on the dataset's
    # receiver or drive (its model card)
    for m in models:
        for d in names:
            c = m.protocol_cells.get(d)
            if c is None:
                continue
            scores = {"f1": c.get("nlos_f1"), "f1_adaptive": c.get("nlos_f1_adaptive"),
                      "pr_auc": c.get("pr_auc"), "ece": c.get("ece")}
            rows.append(_cell(f"{m.label} {PROTOCOL_SUFFIX}", "model", PROTOCOL_FIT, d,
                              drive_of(d), SCORED,
                              {k: float(v) for k, v in scores.items() if v is not None},
                              note=f"trained on {c.get('train_datasets', '?')}, "
                                   f"{c.get('seeds', 1)} seed(s)"))
    # the rules fitted on every labelled dataset of another drive, and the oracle
    for d in names:
        others = [n for n in names if drive_of(n) != drive_of(d)]
        for kind in RULES:
            if not others:
                rows.append(_cell(kind, "rule", OTHER_DRIVES, d, drive_of(d), FAILED,
                                  note="no labelled dataset of another drive"))
                continue
            rule = fit_rule(ctx, kind, [tables[n] for n in others])
            p, e = rule.predict_outputs(tables[d])
            rows.append(_cell(kind, "rule", OTHER_DRIVES, d, drive_of(d), SCORED,
                              _scores(tables[d], p, e, 0.5, adaptive=False)))
        oracle = fit_rule(ctx, "cn0_threshold", [tables[d]])
        p, e = oracle.predict_outputs(tables[d])
        rows.append(_cell(ORACLE, "oracle", "the dataset's own labels", d, drive_of(d),
                          SCORED, _scores(tables[d], p, e, 0.5, adaptive=False)))
    cols = ["predictor", "kind", "fit_on", "dataset", "drive", "status", *SCORE_COLUMNS, "note"]
    return pd.DataFrame(rows, columns=cols), notes


def _labelled_or_none(ctx: PipelineContext, name: str) -> pd.DataFrame | None:
    if missing_files(ctx.catalog.entry(name), ctx.data_dir) or not own_labels(ctx, name):
        return None
    return labelled_table(ctx, name)


def predictor_summary(cells: pd.DataFrame) -> pd.DataFrame:
    """One row per (predictor, fit_on): cells scored and seen, the mean of each score over
    its scored cells, rows scored, and the oracle's mean F1 over the same cells."""
    if cells.empty:
        return pd.DataFrame()
    oracle = cells[cells["kind"] == "oracle"].set_index("dataset")["f1"]
    out = []
    for (pred, fit_on), g in cells.groupby(["predictor", "fit_on"], sort=False):
        ok = g[g["status"] == SCORED]
        row = {"predictor": pred, "kind": g["kind"].iloc[0], "fit_on": fit_on,
               "cells_scored": int(len(ok)), "cells_seen": int((g["status"] == SEEN).sum()),
               "cells_other": int((~g["status"].isin([SCORED, SEEN])).sum())}
        for c in SCORE_COLUMNS:
            if c in ("n_rows", "threshold", "nlos_fraction"):
                continue
            v = ok[c].to_numpy(np.float64)
            v = v[np.isfinite(v)]
            row[c] = float(v.mean()) if len(v) else float("nan")
        row["n_rows"] = int(ok["n_rows"].fillna(0).sum())
        same = oracle.reindex(ok["dataset"]).to_numpy(np.float64)
        row["oracle_f1_same_cells"] = float(np.nanmean(same)) if np.isfinite(same).any() \
            else float("nan")
        row["f1_minus_oracle"] = row["f1"] - row["oracle_f1_same_cells"]
        out.append(row)
    return pd.DataFrame(out).sort_values(["kind", "f1"], ascending=[True, False],
                                         key=lambda s: s.map({"model": 0, "rule": 1,
                                                              "oracle": 2}) if s.name == "kind"
                                         else s, kind="stable").reset_index(drop=True)


# --------------------------------------------------------------------------- localizer board

def _online_context(ctx: PipelineContext) -> PipelineContext:
    """``ctx`` with the localizer online (the board's figures are online estimates)."""
    cfg = ctx.config
    loc = cfg.stages.localize.model_copy(update={"online": True, "batch": False,
                                                  "strategy_base": AUTO})
    new = cfg.model_copy(update={"stages": cfg.stages.model_copy(update={"localize": loc})})
    return ctx.with_config(type(cfg).model_validate(new.model_dump(mode="json")))


def truth_datasets(ctx: PipelineContext, datasets) -> list[str]:
    """Those of ``datasets`` whose ingest has ground truth."""
    return [d for d in datasets
            if "ground_truth.parquet" in ingest(dataset_context(ctx, d)).manifest["outputs"]]


def _loc_row(r: dict, kind: str, model: str = "", base: str = "", status: str = SCORED,
             note: str = "") -> dict:
    row = r.get("row") or {}
    if "failed" in r:
        status, note = FAILED, r["failed"]
    # a closed loop's cost per epoch: the solver's and the model's online predictions
    predict_ms = r.get("predict_ms_per_epoch", 0.0) if kind == "closed loop" else 0.0
    return {"dataset": r["dataset"], "variant": r.get("label", r.get("variant")),
            "kind": kind, "model": model, "base": base, "status": status,
            "err2d_mean_m": row.get("err2d_mean_m", float("nan")),
            "err2d_p95_m": row.get("err2d_p95_m", float("nan")),
            "availability": row.get("availability", float("nan")),
            "ms_per_epoch": row.get("solve_ms_mean", float("nan")) + (predict_ms or 0.0),
            "predict_ms_per_epoch": predict_ms if kind == "closed loop" else float("nan"),
            "epochs": r.get("scored_epochs"), "note": note}


def _localize_unit(dctx, job: localize.LocalizeJob) -> dict:
    """One localizer run of the board through the localize stage (cached); a run that fails
    becomes a row saying why instead of ending the board."""
    try:
        res = localize.localize(dctx, job)
    except (ArithmeticError, RuntimeError, ValueError, MissingDataError, SchemaError,
            ArtifactError) as exc:
        log.warning("leaderboard: %s on %s failed: %s", job.label, job.dataset, exc)
        return {"dataset": job.dataset, "variant": job.variant, "label": job.label,
                "strategy": job.strategy, "failed": f"{type(exc).__name__}: {exc}"[:300],
                "cached": False}
    return {**res.summary, "out_dir": str(res.out_dir), "cached": res.skipped}


def run_localize(ctx: PipelineContext, jobs: list[localize.LocalizeJob], desc: str
                 ) -> list[dict]:
    """Every job through the executor (``config.parallel``), results in order."""
    ctxs = {d: dataset_context(ctx, d) for d in dict.fromkeys(j.dataset for j in jobs)}
    return run_units(_localize_unit, [(ctxs[j.dataset], j) for j in jobs],
                     ctx.config.parallel, desc=desc, noun="runs",
                     is_cached=lambda r: r["cached"])


def choose_base(lctx: PipelineContext, model: BoardModel, results: list[dict],
                fixed: str) -> tuple[str, str]:
    """The closed loop's base for ``model``: chosen on its training drives with ground truth
    (``closed_loop.choose_bases``), else ``fixed``."""
    fit = [n for n in model.train_datasets if n in {r["dataset"] for r in results}]
    if not fit:
        return fixed, (f"fixed ({fixed}): none of its training datasets has ground truth on "
                       f"this board")
    test_times = {n: localize.heldout_times(dataset_context(lctx, n)) for n in fit}
    ts = "+".join(fit)
    try:
        return closed_loop.choose_bases(lctx.config, [{"train_set": ts}], results,
                                        test_times)[ts]
    except ConfigError as exc:
        return fixed, f"fixed ({fixed}): {exc}"


def localizer_board(ctx: PipelineContext, models: list[BoardModel], datasets: list[str],
                    variants, kit: peers.PeerKit) -> tuple[pd.DataFrame, list[str], dict]:
    """Every localizer row (variants, closed loop, peers), notes, and the bases chosen."""
    lctx = _online_context(ctx)
    fixed = ctx.config.stages.localize.strategy_base
    if fixed == AUTO:
        fixed = type(ctx.config.stages.localize).model_fields["strategy_base"].default
    notes: list[str] = []
    gt = truth_datasets(lctx, datasets)
    for d in datasets:
        if d not in gt:
            notes.append(f"{d}: no ground truth: not on the localizer board")
    # the static variants first (the closed loop's base is chosen among them), one variant on
    # every dataset at a time, so that a board cut short still compares whole rows
    static = [v for v in variants if v in closed_loop.STATIC_ROWS]
    results = run_localize(lctx, [localize.LocalizeJob(d, v) for v in static for d in gt],
                           "leaderboard localize")
    rows = [_loc_row(r, "variant") for r in results]
    results = [r for r in results if "failed" not in r]
    drive_of = _drive_of(ctx)
    bases = {}
    jobs, seen_rows = [], []
    for m in models:
        base, why = choose_base(lctx, m, results, fixed)
        bases[m.label] = {"base": base, "chosen": why}
        status = seen_cells(m, gt, drive_of)
        for d in gt:
            if status[d] == SCORED:
                jobs.append((m, localize.LocalizeJob(d, base, CLOSED_LOOP_STRATEGY,
                                                     model=m.artifact, model_label=m.label)))
            else:
                label = f"{m.label}:{CLOSED_LOOP_STRATEGY}/{base}"
                seen_rows.append(_loc_row({"dataset": d, "label": label}, "closed loop",
                                          m.label, base, status[d]))
    if jobs:
        done = run_localize(lctx, [j for _, j in jobs], "leaderboard closed loop")
        rows += [_loc_row(r, "closed loop", m.label, j.variant) for (m, j), r in
                 zip(jobs, done)]
    rows += seen_rows
    adaptive = [v for v in variants if v not in static]
    if adaptive:
        more = run_localize(lctx, [localize.LocalizeJob(d, v) for v in adaptive for d in gt],
                            "leaderboard localize (mixtures)")
        rows += [_loc_row(r, "variant") for r in more]
    for peer, d in peers.peer_jobs(ctx, gt, kit):
        r = peers.run_peer(ctx, peer, d, kit)
        rows.append({"dataset": d, "variant": r["variant"], "kind": "peer", "model": "",
                     "base": "", "status": SCORED if r["status"] == "ok" else FAILED,
                     **{c: r.get(c, float("nan")) for c in LOCALIZER_COLUMNS},
                     "epochs": r.get("scored_epochs"),
                     "note": r.get("note") or r.get("command", "")})
    cols = ["dataset", "variant", "kind", "model", "base", "status", *LOCALIZER_COLUMNS,
            "predict_ms_per_epoch", "epochs", "note"]
    return pd.DataFrame(rows, columns=cols), notes, bases


#: the row every localizer row is set beside, on the same datasets
REFERENCE_VARIANT = "gaussian"


def localizer_summary(rows: pd.DataFrame) -> pd.DataFrame:
    """One row per localizer row label: the mean over the datasets it ran on of the online
    mean and p95 2-D errors, availability and ms per epoch; beside it, on the *same*
    datasets, the mean online error of ``gaussian`` and, for a closed loop, of its base (rows
    that ran on different datasets compare only through these)."""
    ok = rows[rows["status"] == SCORED]
    if ok.empty:
        return pd.DataFrame()
    err = ok[ok["kind"] == "variant"].set_index(["variant", "dataset"])["err2d_mean_m"]

    def same(variant: str, datasets) -> float:
        v = np.array([err.get((variant, d), np.nan) for d in datasets], np.float64)
        return float(v.mean()) if len(v) and np.isfinite(v).all() else float("nan")

    out = []
    for (variant, kind), g in ok.groupby(["variant", "kind"], sort=False):
        r = {"variant": variant, "kind": kind, "datasets": int(g["dataset"].nunique())}
        for c in LOCALIZER_COLUMNS:
            v = g[c].to_numpy(np.float64)
            v = v[np.isfinite(v)]
            r[c] = float(v.mean()) if len(v) else float("nan")
        ds = list(g["dataset"])
        r["gaussian_same_datasets_m"] = same(REFERENCE_VARIANT, ds)
        base = g["base"].iloc[0] if "base" in g and kind == "closed loop" else ""
        r["base_same_datasets_m"] = same(base, ds) if base else float("nan")
        out.append(r)
    return pd.DataFrame(out).sort_values(["datasets", "err2d_mean_m"],
                                         ascending=[False, True]).reset_index(drop=True)


# --------------------------------------------------------------------------- the job

@dataclass
class Leaderboard:
    """Everything the board measured (plain tables and notes), as JSON and for the report."""

    predictor_cells: pd.DataFrame
    predictor_summary: pd.DataFrame
    localizer_rows: pd.DataFrame
    localizer_summary: pd.DataFrame
    models: list[dict]
    datasets: dict[str, dict]
    notes: list[str] = field(default_factory=list)
    bases: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        rec = lambda df: df.to_dict(orient="records") if len(df) else []
        return to_strict({"format": FORMAT, "format_version": FORMAT_VERSION, **self.meta,
                          "models": self.models, "datasets": self.datasets,
                          "notes": self.notes, "closed_loop_bases": self.bases,
                          "predictor_board": {"summary": rec(self.predictor_summary),
                                              "cells": rec(self.predictor_cells)},
                          "localizer_board": {"summary": rec(self.localizer_summary),
                                              "rows": rec(self.localizer_rows)},
                          "headline": headline(self)})


def headline(board: "Leaderboard") -> dict:
    """The figures logged as MLflow metrics: per predictor its mean unseen F1 and the oracle
    on the same cells; per localizer row its mean online error over the datasets."""
    out: dict = {"predictors": {}, "localizer": {}}
    for r in board.predictor_summary.to_dict(orient="records"):
        key = r["predictor"] if r["fit_on"] in ("its training data",) else \
            f"{r['predictor']} ({r['fit_on']})"
        out["predictors"][key] = {"f1": r["f1"], "oracle_f1_same_cells":
                                  r["oracle_f1_same_cells"], "cells": r["cells_scored"]}
    for r in board.localizer_summary.to_dict(orient="records"):
        out["localizer"][r["variant"]] = {"err2d_mean_m": r["err2d_mean_m"],
                                          "datasets": r["datasets"]}
    return out


def run_leaderboard(ctx: PipelineContext, models=None, datasets=None, variants=None,
                    peers_dir: str | Path | None = None, rnx2rtkp: str | None = None,
                    boards=("predictor", "localizer")) -> Leaderboard:
    """Measure both boards (see the module doc); nothing is written."""
    t0 = time.perf_counter()
    variants = tuple(variants or noise_registry.VARIANT_NAMES)
    bad = [v for v in variants if v not in noise_registry.VARIANT_NAMES]
    if bad:
        raise ConfigError(f"--variants: unknown noise variant(s) {bad}; known: "
                          f"{', '.join(noise_registry.VARIANT_NAMES)}")
    names = board_datasets(ctx, datasets)
    if not names:
        raise MissingDataError(f"no dataset of the catalog has its files under "
                               f"{ctx.data_dir} (set --data-dir or GNSS_OUTLIERS_DATA)")
    ms = board_models(ctx, models)
    notes = [] if ms else ["no pretrained or registered model found: the boards show the "
                           "rules and the localizer variants only"]
    cells, summary = pd.DataFrame(), pd.DataFrame()
    if "predictor" in boards:
        cells, more = predictor_board(ctx, ms, names)
        notes += more
        summary = predictor_summary(cells)
    rows, lsum, bases = pd.DataFrame(), pd.DataFrame(), {}
    if "localizer" in boards:
        kit = peers.find_peers(peers_dir, rnx2rtkp)
        notes += list(kit.notes)
        rows, more, bases = localizer_board(ctx, ms, names, variants, kit)
        notes += more
        lsum = localizer_summary(rows)
    drive_of = _drive_of(ctx)
    dsets = {n: {**ctx.catalog.properties(n), "reader": ctx.catalog.entry(n).reader,
                 "catalog": ctx.catalog.sources.get(n, "")} for n in names}
    mods = [{"model": m.label, "ref": m.ref, "source": m.source, "kind": m.kind,
             "feature_set": m.feature_set, "decision_threshold": m.threshold,
             "train_datasets": list(m.train_datasets),
             "train_drives": sorted(model_drives(m, drive_of)) if m.known_training else []}
            for m in ms]
    meta = {"created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "package_version": __version__, "git_revision": git_revision(),
            "experiment": ctx.config.experiment, "variants": list(variants),
            "wall_s": time.perf_counter() - t0}
    return Leaderboard(cells, summary, rows, lsum, mods, dsets, notes, bases, meta)


def write_leaderboard(ctx: PipelineContext, board: Leaderboard, out_dir: str | Path,
                      track: bool = True) -> dict:
    """``leaderboard.json``, ``.md`` and ``.html`` into ``out_dir`` (atomically, manifest
    last), and one MLflow run with the headline metrics and the three files."""
    out_dir = Path(out_dir)
    data = board.to_dict()
    files = {JSON_FILE: (json.dumps(data, indent=2, sort_keys=False, allow_nan=False)
                         + "\n").encode(),
             MD_FILE: markdown_report(data).encode(),
             HTML_FILE: html_report(data).encode()}
    summary = {"out_dir": str(out_dir), "files": sorted(files), "wall_s": data["wall_s"],
               "models": [m["model"] for m in data["models"]],
               "datasets": sorted(data["datasets"]), "headline": data["headline"]}
    if track:
        summary["mlflow_run_id"] = _log_run(ctx, data, files)
    commit_outputs(STAGE, out_dir, StageOutput(summary=summary, files=files),
                   {"models": [m["ref"] for m in data["models"]],
                    "datasets": sorted(data["datasets"]), "variants": data["variants"],
                    "created_utc": data["created_utc"]})
    return to_strict(summary)


def _log_run(ctx: PipelineContext, data: dict, files: dict[str, bytes]) -> str:
    import tempfile
    with tracked_run(ctx.mlflow_experiment, ctx.tracking_uri(), ctx.workspace, STAGE,
                     tags={"stage": STAGE}) as mlflow:
        mlflow.log_params({"models": ",".join(m["model"] for m in data["models"])[:500],
                           "datasets": ",".join(sorted(data["datasets"]))[:500],
                           "variants": str(len(data["variants"]))})
        metrics = flatten_metrics(data["headline"])
        if metrics:
            mlflow.log_metrics(metrics)
        with tempfile.TemporaryDirectory(prefix="gnss-outliers-leaderboard-") as tmp:
            for name, blob in files.items():
                (Path(tmp) / name).write_bytes(blob)
                mlflow.log_artifact(str(Path(tmp) / name), artifact_path=STAGE)
        return mlflow.active_run().info.run_id


def leaderboard(ctx: PipelineContext, out_dir: str | Path | None = None, models=None,
                datasets=None, variants=None, peers_dir: str | Path | None = None,
                rnx2rtkp: str | None = None, boards=("predictor", "localizer"),
                track: bool = True) -> dict:
    """Measure the boards and write them (default ``out_dir``: ``<experiment>/leaderboard``);
    returns the written summary (``out_dir``, ``files``, ``headline``, ``mlflow_run_id``)."""
    out = Path(out_dir) if out_dir else ctx.experiment_dir / STAGE
    board = run_leaderboard(ctx, models, datasets, variants, peers_dir, rnx2rtkp, boards)
    return write_leaderboard(ctx, board, out, track)
