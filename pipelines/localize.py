"""The localize stage and the robust-localizer comparison (``localize``, ``compare``).

``localize``: one localizer variant on one dataset, optionally closed-loop (a learned model
or a predictions table entering through a strategy, ``estimation/strategies.py``). Writes
``trajectory.parquet`` (TRAJECTORY) and ``summary.json`` (per sequence and overall: 2-D error
mean/std/p95, availability, diverged epochs, ms per epoch, and events such as "diverged at
t = 123.0 s") through the runner, so an unchanged run is reused.

``compare CONFIG``: the paper's two tables for each dataset of ``stages.localize.datasets``:
kernel x efficiency x sequence mean 2-D error (the six symmetric kernels and the one-sided
Cauchy), and the noise models (gaussian, the best symmetric M-estimator by the first table,
the best one-sided Cauchy, and every mixture of ``registry.MIXTURE_VARIANTS``: gmm, mhgmm,
mhgmm_mpma, mm_vbi, msm_vbi) x 2-D error mean/std and computation ms per epoch mean/std.
CSV + markdown under ``<artifacts>/<experiment>/compare``.
"""

from __future__ import annotations

import dataclasses
import logging
import re
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from gnss_outliers.estimation import registry
from gnss_outliers.features import schemas as S
from gnss_outliers.features.strict_json import to_strict
from gnss_outliers.features.artifact import Artifact
from gnss_outliers.features.errors import MissingDataError
from gnss_outliers.features.feature_sets import INVARIANT_COLUMNS
from gnss_outliers.features.invariant import INVARIANT_INPUTS, invariant_features
from gnss_outliers.features.lazy import lazy_module
from gnss_outliers.features.tables import read_table, sha256_file

from .config import ExperimentConfig
from .context import PipelineContext
from .errors import ConfigError
from .executor import run_units
from .model_registry import resolve_model
from .reports import (best_mestimator, best_per_kernel, kernel_table, markdown_table,
                      noise_table, text_table)
from .runner import StageOutput, StageResult, commit_outputs, run_stage, stage_digest
from .stages import DatasetContext, absolute_sequences, dataset_context, features, ingest
from .trajectory_export import FRAME, csv_bytes, geojson_bytes, with_geodetic

log = logging.getLogger("gnss_outliers")

# the estimator (GTSAM) and the predictor (onnxruntime) load with the first run
evaluation = lazy_module("gnss_outliers.estimation.evaluation")
graph = lazy_module("gnss_outliers.estimation.graph")
localizer = lazy_module("gnss_outliers.estimation.localizer")
predictor = lazy_module("gnss_outliers.estimation.predictor")
strategies = lazy_module("gnss_outliers.estimation.strategies")
#: the time blocks of a drive (``heldout_times``); the training stack loads on that path only
training = lazy_module("gnss_outliers.pipelines.training")

NOISE_MODELS = ("gaussian", *registry.MIXTURE_VARIANTS)
ROW_FIELDS = ("err2d_mean_m", "err2d_std_m", "err2d_p95_m", "availability", "diverged_epochs",
              "solve_ms_mean", "solve_ms_std")
MAX_EVENTS = 50
#: the variant a run gets without one (``registry.DEFAULT_VARIANT``)
DEFAULT_VARIANT = registry.DEFAULT_VARIANT


@dataclass(frozen=True)
class LocalizeJob:
    """One localizer run. model: artifact folder or ``models:/NAME@ALIAS``; model_label: the
    short name in tables (e.g. ``xgboost``); predictions: a PREDICTIONS Parquet instead of a
    model; scope: 'all' epochs or 'heldout' (the last split block of each sequence);
    group: a tag for the closed-loop table (e.g. 'OOD', 'ID')."""

    dataset: str
    variant: str
    strategy: str | None = None
    model: str | None = None
    model_label: str | None = None
    predictions: str | None = None
    scope: str = "all"
    group: str = ""
    train_set: str = ""
    out_dir: str | None = None

    @property
    def label(self) -> str:
        return strategies.variant_label(self.variant, self.strategy, self.model_label or (
            "predictions" if self.predictions else None))

    def folder_name(self) -> str:
        name = re.sub(r"[^A-Za-z0-9_.-]+", "-", self.label).strip("-")
        pre = "-".join(x for x in (self.group, self.train_set) if x)
        return f"{pre}_{name}" if pre else name


# --------------------------------------------------------------------------- predictions

def model_predictions(artifact: Artifact | Path, observations: pd.DataFrame, online: bool,
                      positions: pd.DataFrame | None = None) -> pd.DataFrame:
    """PREDICTIONS for the rows of ``observations`` whose features are finite (the rows a
    features table keeps), from an exported artifact.

    The receiver-invariant columns an artifact may read are computed from the observations
    (``features.invariant``; ``positions``, the WLS table, gives the direction of travel).
    online: epoch by epoch through ``OnlinePredictor.update_observations`` (epoch t sees data
    up to t only); otherwise the whole table at once with ``ArtifactPredictor`` (the same
    values: every feature and every exported layout is causal)."""
    ap = predictor.ArtifactPredictor(artifact)
    names = list(ap.feature_names)
    if not online:
        # only the columns the model and its invariant features read, in time order
        inv_names = [c for c in names if c in INVARIANT_COLUMNS]
        keep = ["time_gps_s", "sv_id", *(c for c in names if c not in INVARIANT_COLUMNS)]
        if inv_names:
            keep += INVARIANT_INPUTS
        t = observations["time_gps_s"].to_numpy(np.float64)
        order = np.lexsort((pd.factorize(observations["sv_id"], sort=True)[0], t))
        obs = pd.DataFrame({c: observations[c].to_numpy()[order]
                            for c in dict.fromkeys(keep) if c in observations.columns})
        if inv_names:
            inv = invariant_features(obs, positions)
            obs = obs.assign(**{c: inv[c].to_numpy() for c in inv_names})
        obs = obs[np.isfinite(obs[names].to_numpy(np.float64)).all(axis=1)]
        obs = obs.reset_index(drop=True)
        p, e = ap.predict(obs)
        return predictor.predictions_frame(obs, p, e, ap.model_id)
    obs = observations.sort_values(["time_gps_s", "sv_id"], kind="stable").reset_index(drop=True)
    op = predictor.OnlinePredictor(ap)
    t = obs["time_gps_s"].to_numpy(np.float64)
    cols = {c: obs[c].to_numpy() for c in obs.columns}
    at = {}
    if positions is not None:
        okp = positions[positions["ok"].to_numpy(bool)] if "ok" in positions else positions
        at = dict(zip(okp["time_gps_s"].to_numpy(np.float64).tolist(),
                      okp[["x_m", "y_m", "z_m"]].to_numpy(np.float64)))
    bounds = np.flatnonzero(np.r_[True, t[1:] != t[:-1], True])
    p = np.empty(len(obs))
    e = np.empty(len(obs))
    for a, b in zip(bounds[:-1], bounds[1:]):
        p[a:b], e[a:b] = op.update_observations(float(t[a]), {c: v[a:b] for c, v in cols.items()},
                                                at.get(float(t[a])))
    keep = np.isfinite(p)
    return predictor.predictions_frame(obs[keep].reset_index(drop=True), p[keep], e[keep],
                                       ap.model_id)


# --------------------------------------------------------------------------- the stage

#: the prefix of a ``stages.localize.localizer`` key naming a field of the odometry noise
ODOMETRY_PREFIX = "odometry_noise."


def _localizer_settings(cfg: ExperimentConfig):
    """LocalizerSettings from the config (``stages.localize.localizer`` overrides by name;
    ``odometry_noise.FIELD`` sets a field of its ``OdometryNoise``)."""
    LocalizerSettings = localizer.LocalizerSettings
    OdometryNoise = graph.OdometryNoise
    st = cfg.stages.localize
    plain = {k: v for k, v in st.localizer.items() if not k.startswith(ODOMETRY_PREFIX)}
    odo = {k[len(ODOMETRY_PREFIX):]: v for k, v in st.localizer.items()
           if k.startswith(ODOMETRY_PREFIX)}
    known = {f.name for f in dataclasses.fields(LocalizerSettings)}
    known_odo = {f.name for f in dataclasses.fields(OdometryNoise)}
    bad = sorted(set(plain) - known) + sorted(ODOMETRY_PREFIX + k for k in set(odo) - known_odo)
    if bad:
        raise ConfigError(f"stages.localize.localizer: unknown setting(s) {bad}; known: "
                          f"{sorted(known)} and {ODOMETRY_PREFIX}<{', '.join(sorted(known_odo))}>")
    try:
        if odo:
            plain["odometry_noise"] = dataclasses.replace(OdometryNoise(), **odo)
        return LocalizerSettings(**{"use_odometry": st.odometry,
                                    "elevation_mask_deg": cfg.stages.ingest.elevation_mask_deg,
                                    **plain})
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"stages.localize.localizer: {exc}") from None


def variant_noise(cfg: ExperimentConfig, variant: str, strategy: str | None = None):
    """The noise model of ``variant`` (under ``strategy``), built with its parameters from
    ``stages.localize.noise[variant]``; one its factory does not take is a ConfigError."""
    params = cfg.stages.localize.noise.get(variant, {})
    try:
        return strategies.make_strategy_noise(variant, strategy, strategy_settings(cfg),
                                              **params)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"stages.localize.noise.{variant}: {exc}") from None


def strategy_settings(cfg: ExperimentConfig):
    """StrategySettings from the config (``stages.localize.strategy`` overrides by name)."""
    try:
        return strategies.StrategySettings.from_dict(cfg.stages.localize.strategy)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"stages.localize.strategy: {exc}") from None


def heldout_times(ctx: DatasetContext) -> np.ndarray:
    """Epoch times of the dataset in the test (last) time block of its drive (every dataset
    of the drive cut at the same times: ``training.time_split``)."""
    feats = features(ctx).table("features", S.FEATURES)
    test = training.time_split(ctx.pipeline, [ctx.name]).test_rows(feats)
    return np.unique(test["time_gps_s"].to_numpy(np.float64))


def _event_lines(events: list[dict], t_first: float) -> list[str]:
    lines = []
    for e in events:
        kind = e.get("event", "?")
        if "time_gps_s" in e:
            where = f" at t = {e['time_gps_s'] - t_first:.1f} s"
        else:
            where = ""
        extra = ""
        if "count" in e:
            extra = f" ({e['count']} epochs)" if kind == "bridged" else f" ({e['count']})"
        if "sv_id" in e:
            extra += f" {e['sv_id']}"
        if "mode" in e:
            extra += f" [{e['mode']}]"
        lines.append(f"{kind}{where}{extra}")
    return lines


def table_row(block: dict, mode: str) -> dict:
    """The table row (mode-free field names) from one summarize() block."""
    pre = "online_" if mode == "online" else ""
    return {f: block.get(pre + f, float("nan")) for f in ROW_FIELDS}


def _localize_compute(ctx: DatasetContext, job: LocalizeJob, ing_res: StageResult,
                      artifact: Artifact | None, noise) -> StageOutput:
    cfg = ctx.cfg
    obs = ing_res.table("observations", S.OBSERVATIONS)
    outs = ing_res.manifest["outputs"]
    gt = ing_res.table("ground_truth", S.GROUND_TRUTH) if "ground_truth.parquet" in outs else None
    odom = ing_res.table("odometry", S.ODOMETRY) if "odometry.parquet" in outs else None
    wls = ing_res.table("wls", S.WLS)
    online = cfg.stages.localize.online
    mode = "online" if online else "batch"

    preds = None
    threshold = None
    pred_info: dict = {}
    if job.strategy:
        if job.predictions:
            preds = read_table(job.predictions, S.PREDICTIONS)
        else:
            t0 = time.perf_counter()
            preds = model_predictions(artifact, obs, online, wls)
            threshold = artifact.threshold
            pred_info["predict_ms_per_epoch"] = 1e3 * (time.perf_counter() - t0) / max(
                obs["time_gps_s"].nunique(), 1)
        pred_info["rows_predicted"] = int(len(preds))
        pred_info["mean_p_nlos"] = float(preds["p_nlos"].mean()) if len(preds) else float("nan")
    st = strategy_settings(cfg)
    adjust = None
    if preds is not None:

        def adjust(o, _p=preds, _s=job.strategy):
            return strategies.apply_strategy(_s, o, _p, st, model_threshold=threshold)

        adjusted = adjust(obs)
        n_missing = int(adjusted[strategies.MISSING_COLUMN].sum())
        pred_info["missing_predictions"] = n_missing
        pred_info["missing_prediction_policy"] = st.missing
        if n_missing:
            log.warning("%s: %d of %d pseudoranges have no prediction; policy '%s'",
                        ctx.name, n_missing, len(adjusted), st.missing)
        if job.strategy == "prior":
            noise.set_priors(adjusted["time_gps_s"].to_numpy(), adjusted["sv_id"].to_numpy(),
                             adjusted[strategies.PRIOR_COLUMN].to_numpy())
        if "exclude" in adjusted:
            n_ex = int(adjusted["exclude"].fillna(False).to_numpy(bool).sum())
            pred_info["excluded_rows"] = n_ex
            pred_info["excluded_fraction"] = n_ex / max(len(obs), 1)
    loc = localizer.Localizer(noise, _localizer_settings(cfg), adjust=adjust)
    t0 = time.perf_counter()
    traj = loc.run_online(obs, odom, wls) if online else loc.run_batch(obs, odom, wls)
    wall_s = time.perf_counter() - t0
    if online and cfg.stages.localize.batch:
        # the smoothed whole-sequence solution beside the real-time one (err2d_* fields)
        traj = pd.concat([loc.run_batch(obs, odom, wls), traj], ignore_index=True)
    traj["variant"] = job.label
    if gt is not None:
        traj = evaluation.add_errors(traj, gt)
    t_first = float(obs["time_gps_s"].min())
    seqs = absolute_sequences(ctx.entry, t_first)
    scored = traj
    if job.scope == "heldout":
        keep = np.isin(traj["time_gps_s"].to_numpy(), heldout_times(ctx))
        scored = traj[keep]
    summary: dict = {"dataset": ctx.name, "variant": job.variant, "strategy": job.strategy,
                     "model": job.model_label or job.model, "label": job.label, "mode": mode,
                     "scope": job.scope, "group": job.group, "train_set": job.train_set,
                     "epochs": int(len(traj)),
                     "scored_epochs": int(len(scored)), "localizer_wall_s": round(wall_s, 3),
                     # online: this thread's CPU ms per epoch, free of other processes' load
                     "cpu_ms_per_epoch": (float(np.mean(loc.last_cpu_ms)) if online
                                          and loc.last_cpu_ms is not None else None),
                     **pred_info}
    if gt is not None and len(scored):
        stats = evaluation.summarize(scored, gt, seqs)
        summary["sequences"] = stats
        summary["row"] = table_row(stats["overall"], mode)
    else:
        st_ = scored["status"].to_numpy() if len(scored) else np.array([])
        ms = scored["solve_ms"].to_numpy(np.float64) if len(scored) else np.array([np.nan])
        summary["row"] = {**{f: float("nan") for f in ROW_FIELDS},
                          "availability": float(np.mean(st_ != "diverged")) if len(st_) else
                          float("nan"),
                          "diverged_epochs": int(np.isin(st_, ["diverged",
                                                               "reinitialised"]).sum()),
                          "solve_ms_mean": float(np.nanmean(ms)),
                          "solve_ms_std": float(np.nanstd(ms))}
    summary.update(summary["row"])  # the scored mode's figures at the top level too
    summary["frame"] = FRAME
    lines = _event_lines(loc.events, t_first)
    summary["events"] = lines[:MAX_EVENTS]
    summary["n_events"] = len(lines)
    traj = with_geodetic(traj)
    extra = [c for c in ("x_smoothed_m", "y_smoothed_m", "z_smoothed_m") if c in traj]
    table = traj[[*S.TRAJECTORY.names, *extra]]
    files = {"trajectory.csv": csv_bytes(table),
             "trajectory.geojson": geojson_bytes(table, {"dataset": ctx.name,
                                                         "variant": job.label})}
    return StageOutput({"trajectory": (table, S.TRAJECTORY)}, to_strict(summary), files)


def job_dir(ctx: PipelineContext, job: LocalizeJob) -> Path:
    if job.out_dir:
        return Path(job.out_dir)
    return ctx.experiment_dir / job.dataset / "localize" / job.folder_name()


def localize(ctx: DatasetContext, job: LocalizeJob) -> StageResult:
    """Run (or reuse) one localizer job; the key covers the ingest outputs, the settings,
    the model artifact's files or the predictions file, and the scoring scope."""
    cfg = ctx.cfg
    if job.strategy and not (job.model or job.predictions):
        raise ConfigError(f"strategy '{job.strategy}' needs --model or --predictions")
    if job.predictions and not Path(job.predictions).is_file():
        raise MissingDataError(f"--predictions {job.predictions}: no such file")
    if (job.model or job.predictions) and not job.strategy:
        raise ConfigError("--model/--predictions need --strategy (exclude, inflate, correct, "
                          "prior)")
    # a bad name or setting fails before any work
    try:
        registry.describe_variant(job.variant)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    if job.strategy and job.strategy not in registry.STRATEGIES:
        raise ConfigError(f"unknown strategy '{job.strategy}'; valid: "
                          f"{', '.join(registry.STRATEGY_NAMES)}")
    _localizer_settings(cfg)
    noise = variant_noise(cfg, job.variant, job.strategy)  # built once, refused before work
    ing_res = ingest(ctx)
    artifact = resolve_model(ctx.pipeline, job.model) if job.model else None
    key = {"ingest": stage_digest(ing_res), "variant": job.variant, "strategy": job.strategy,
           "localize": cfg.stages.localize.model_dump(mode="json",
                                                      exclude={"datasets", "variants",
                                                               "strategies", "strategy_base",
                                                               "prior_base", "noise"}),
           "elevation_mask": cfg.stages.ingest.elevation_mask_deg,
           "model": artifact.digest if artifact else None,
           "predictions": sha256_file(job.predictions) if job.predictions else None,
           "scope": job.scope, "label": job.label}
    params = cfg.stages.localize.noise.get(job.variant)
    if params:  # only this variant's parameters (none: the key as before the field)
        key["noise"] = dict(sorted(params.items()))
    if job.scope == "heldout":
        key["split"] = list(cfg.stages.train.split)
        key["features"] = stage_digest(features(ctx))
    return run_stage("localize", job_dir(ctx.pipeline, job), key,
                     lambda: _localize_compute(ctx, job, ing_res, artifact, noise),
                     force=ctx.forced("localize"), provenance={"dataset": ctx.name})


# --------------------------------------------------------------------------- fan-out

def _run_job(ctx: DatasetContext, job: LocalizeJob) -> dict:
    """One localizer run, in whichever worker the executor chose (top level: picklable)."""
    res = localize(ctx, job)
    return {**res.summary, "out_dir": str(res.out_dir), "cached": res.skipped,
            "stage_digest": stage_digest(res)}


def run_jobs(ctx: PipelineContext, jobs: list[LocalizeJob], force: tuple = (),
             desc: str = "localize") -> list[dict]:
    """Every job through the executor (``config.parallel``), results in the order of
    ``jobs``. Workers get the context object itself (one dataset context per dataset), never
    a path to read again; each run is its own cached stage, so an interrupted fan-out keeps
    the runs that finished."""
    ctxs = {d: dataset_context(ctx, d, force=force)
            for d in dict.fromkeys(j.dataset for j in jobs)}
    return run_units(_run_job, [(ctxs[j.dataset], j) for j in jobs], ctx.config.parallel,
                     desc=desc, noun="runs", is_cached=lambda r: r["cached"])


# --------------------------------------------------------------------------- compare

def compare(ctx: PipelineContext, out_dir: str | Path | None = None, force=()) -> dict:
    """Every variant of ``stages.localize.variants`` on every dataset (cached runs), and the
    kernel and noise-model tables in ``out_dir`` (default ``<experiment>/compare``)."""
    cfg = ctx.config
    st = cfg.stages.localize
    datasets = st.datasets or cfg.datasets
    variants = st.variants
    for name in datasets:  # ingest once, in this process, before the fan-out
        ingest(dataset_context(ctx, name, force=force))
    jobs = [LocalizeJob(d, v) for d in datasets for v in variants]
    results = run_jobs(ctx, jobs, force=tuple(f for f in force if f == "localize"),
                       desc="compare")
    out_dir = Path(out_dir) if out_dir else ctx.experiment_dir / "compare"
    text, files, summary = [], {}, {"datasets": {}}
    for d in datasets:
        kt = kernel_table(results, d)
        nt = noise_table(results, d)
        for stem, df in ((f"{d}_kernels", kt), (f"{d}_noise_models", nt)):
            files[f"{stem}.csv"] = df.to_csv(index=False).encode()
            files[f"{stem}.md"] = markdown_table(df).encode()
        best = best_mestimator(results, d)
        summary["datasets"][d] = {"best_mestimator": best,
                                  "best_one_sided": best_mestimator(results, d,
                                                                    registry.ONE_SIDED_VARIANTS),
                                  "kernels": kt.to_dict(orient="records"),
                                  "noise_models": nt.to_dict(orient="records")}
        text += [f"== {d}: mean 2-D error (m), kernel x efficiency x sequence", text_table(kt),
                 "", f"== {d}: noise models (best M-estimator: {best})", text_table(nt), ""]
    summary["best_mestimator_overall"] = best_mestimator(results)
    summary["best_per_kernel"] = best_per_kernel(results)
    summary["out_dir"] = str(out_dir)
    files["tables.txt"] = "\n".join(text).encode()
    commit_outputs("compare", out_dir, StageOutput(summary=summary, files=files),
                   {"runs": {r["out_dir"]: r["stage_digest"] for r in results}})
    return {**to_strict(summary), "_text": "\n".join(text)}
