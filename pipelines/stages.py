"""The per-dataset stages: ingest -> reference (+ labels) -> features.

Each stage reads its inputs' outputs through the runner (checksums verified), calls the
rooms' pure functions, and hands tables and a summary back to the runner.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gnss_outliers.features import schemas as S
from gnss_outliers.features.columns import distinct, rows_where
from gnss_outliers.features.errors import MissingDataError
from gnss_outliers.features.readers import reader_spec
from gnss_outliers.features.lazy import lazy_module
from gnss_outliers.features.tables import sha256_file

from .config import DatasetEntry, ExperimentConfig, missing_files
from .context import PipelineContext
from .runner import StageOutput, StageResult, run_stage, stage_digest

pd = lazy_module("pandas")

log = logging.getLogger("gnss_outliers")

# each loaded by the one stage that runs it (the reference solution brings GTSAM)
ingest_mod = lazy_module("gnss_outliers.features.ingest")
preprocess_mod = lazy_module("gnss_outliers.features.preprocess")
wls_mod = lazy_module("gnss_outliers.features.wls")
reference_mod = lazy_module("gnss_outliers.estimation.reference")
labels_mod = lazy_module("gnss_outliers.features.labels")
assemble = lazy_module("gnss_outliers.features.assemble")
invariant = lazy_module("gnss_outliers.features.invariant")


@dataclass
class DatasetContext:
    """One dataset inside one experiment: where its inputs are and its outputs go."""

    name: str
    entry: DatasetEntry
    pipeline: PipelineContext
    root: Path
    force: frozenset[str] = frozenset()
    out_overrides: tuple[tuple[str, Path], ...] = ()

    @property
    def cfg(self) -> ExperimentConfig:
        return self.pipeline.config

    @property
    def data_dir(self) -> Path:
        return self.pipeline.data_dir

    def stage_dir(self, stage: str) -> Path:
        return dict(self.out_overrides).get(stage, self.root / stage)

    def forced(self, stage: str) -> bool:
        return stage in self.force or "all" in self.force


def dataset_context(ctx: PipelineContext, name: str, force=(),
                    out: dict[str, Path] | None = None) -> DatasetContext:
    """Dataset ``name`` of the catalog in experiment ``ctx``; its stages write under
    ``<workspace>/<experiment>/<name>/<stage>`` unless ``out`` moves a stage elsewhere."""
    return DatasetContext(name, ctx.catalog.entry(name), ctx, ctx.experiment_dir / name,
                          frozenset(force), tuple((out or {}).items()))


def _require_files(ctx: DatasetContext) -> dict[str, Path | list[Path]]:
    missing = missing_files(ctx.entry, ctx.data_dir)
    if missing:
        listing = "\n  ".join(str(p) for p in missing)
        raise MissingDataError(
            f"dataset '{ctx.name}': missing file(s)\n  {listing}\n"
            f"data directory: {ctx.data_dir} (set --data-dir or GNSS_OUTLIERS_DATA)\n"
            f"the files come from: {ctx.entry.source}")
    return {role: ctx.data_dir / rel if isinstance(rel, str) else [ctx.data_dir / r for r in rel]
            for role, rel in ctx.entry.files.items()}


def _input_hashes(files: dict) -> dict[str, str]:
    flat = {}
    for role, p in files.items():
        for i, q in enumerate(p if isinstance(p, list) else [p]):
            flat[f"{role}[{i}]"] = sha256_file(q)
    return flat


def absolute_sequences(entry: DatasetEntry, t_first_gps_s: float) -> dict[str, tuple[float, float]]:
    """The catalog's sequences (seconds from the first epoch) in GPS seconds."""
    return {k: (t_first_gps_s + a, t_first_gps_s + b) for k, (a, b) in entry.sequences.items()}


# --------------------------------------------------------------------------- ingest

def _ingest_settings(ctx: DatasetContext):
    st = ctx.cfg.stages.ingest
    return ingest_mod.IngestSettings(
        preprocess=preprocess_mod.PreprocessSettings(
            elevation_mask_deg=st.elevation_mask_deg, cn0_mask_dbhz=st.cn0_mask_dbhz or None,
            constellations=ctx.entry.constellations),
        wls=wls_mod.WlsSettings(rss_window=st.rss_window))


def _ingest_compute(ctx: DatasetContext, files: dict) -> StageOutput:
    read = reader_spec(ctx.entry.reader).load()
    result = read(files, ctx.entry.reader_options(), _ingest_settings(ctx))
    obs, wls, odom = result.observations, result.wls, result.odometry
    report = dict(result.report)
    n_epochs = lambda t: len(distinct(np.asarray(t["time_gps_s"])))  # noqa: E731
    if ctx.entry.time_span_gps_s is not None:
        # the catalog's cut of the drive: only the epochs inside it
        t0, t1 = ctx.entry.time_span_gps_s

        def inside(table):
            t = np.asarray(table["time_gps_s"], dtype=np.float64)
            return rows_where(table, (t >= t0) & (t <= t1))
        n_before = n_epochs(obs)
        obs, wls = inside(obs), inside(wls)
        odom = inside(odom) if odom is not None else None
        report["time_span_gps_s"] = [t0, t1]
        report["epochs_outside_time_span"] = n_before - n_epochs(obs)
        report.update(epochs=len(wls), observations=int(len(obs)),
                      wls_ok_epochs=int(wls["ok"].sum()))
        if result.ground_truth is not None:
            report["wls_summary"] = wls_mod.wls_summary(wls, result.ground_truth)
        if obs.empty:
            raise MissingDataError(f"dataset '{ctx.name}': no epoch inside the catalog's "
                                   f"time_span_gps_s [{t0}, {t1}]")
    tables = {"observations": (obs, S.OBSERVATIONS), "wls": (wls, S.WLS)}
    if result.ground_truth is not None:
        tables["ground_truth"] = (result.ground_truth, S.GROUND_TRUTH)
    if odom is not None:
        tables["odometry"] = (odom, S.ODOMETRY)
    summary = {"dataset": ctx.name, "epochs": n_epochs(obs), "sat_epochs": int(len(obs)),
               "constellations": sorted(set(np.asarray(obs["gnss"]).tolist())), **report}
    return StageOutput(tables, summary)


def ingest(ctx: DatasetContext) -> StageResult:
    files = _require_files(ctx)
    key = {"dataset": ctx.name, "entry": ctx.entry.model_dump(mode="json"),
           "inputs": _input_hashes(files), "settings": ctx.cfg.stages.ingest.model_dump()}
    return run_stage("ingest", ctx.stage_dir("ingest"), key,
                     lambda: _ingest_compute(ctx, files), force=ctx.forced("ingest"),
                     provenance={"dataset": ctx.name})


def _optional(res: StageResult, name: str, schema) -> pd.DataFrame | None:
    if f"{name}.parquet" not in res.manifest["outputs"]:
        return None
    return res.table(name, schema)


# --------------------------------------------------------------------------- reference

def _reference_compute(ctx: DatasetContext, ing_res: StageResult) -> StageOutput:
    obs = ing_res.table("observations", S.OBSERVATIONS)
    gt = _optional(ing_res, "ground_truth", S.GROUND_TRUTH)
    odom = _optional(ing_res, "odometry", S.ODOMETRY)
    wls = ing_res.table("wls", S.WLS)
    st = ctx.cfg.stages.reference
    reference, info = reference_mod.solve_reference(
        obs, gt, odom, wls,
        reference_mod.ReferenceSettings(kernel=st.kernel, kernel_k=st.kernel_k,
                                        kernel_k_short=st.kernel_k_short,
                                        gt_sigma_m=st.gt_sigma_m,
                                        clock_bias_q_m2ps=st.clock_bias_q_m2ps,
                                        clock_drift_q_m2ps3=st.clock_drift_q_m2ps3,
                                        solver=st.solver))
    pr_error = reference_mod.pseudorange_error(obs, reference)
    threshold = ctx.entry.label_threshold_m or ctx.cfg.stages.labels.threshold_m
    labels = labels_mod.make_labels(obs, pr_error,
                                    labels_mod.LabelSettings(threshold_m=threshold))
    summary = {"dataset": ctx.name, "epochs": int(reference.shape[0]),
               "sat_epochs": int(len(labels)), **info,
               "label_threshold_m": threshold,
               "label_rules": labels["label_rule"].value_counts().to_dict(),
               "labelling": labels.attrs.get("report", {}),
               **labels_mod.error_statistics(labels["pr_error_m"].to_numpy(),
                                  labels["sv_id"].str[0].to_numpy(),
                                  labels["is_nlos"].to_numpy())}
    threshold_labels = np.abs(pr_error) > threshold
    if "true_pr_error_m" in obs.columns:
        diff = pr_error - obs["true_pr_error_m"].to_numpy()
        summary["pr_error_vs_truth_rms_m"] = float(np.sqrt(np.nanmean(diff ** 2)))
        summary["threshold_vs_true_nlos"] = labels_mod.label_agreement(
            threshold_labels, obs["true_nlos"].to_numpy())
    if "nlos" in obs.columns and (obs["nlos"] >= 0).any():
        # rows the reference does not cover have no threshold label: leave them out
        known = (obs["nlos"].to_numpy() >= 0) & np.isfinite(pr_error)
        summary["threshold_vs_dataset_nlos"] = labels_mod.label_agreement(
            threshold_labels[known], obs["nlos"].to_numpy()[known] == 1)
    return StageOutput({"reference": (reference, S.REFERENCE), "labels": (labels, S.LABELS)},
                       summary)


def reference(ctx: DatasetContext) -> StageResult:
    ing_res = ingest(ctx)
    key = {"ingest": stage_digest(ing_res), "settings": ctx.cfg.stages.reference.model_dump(),
           "labels": ctx.cfg.stages.labels.model_dump(),
           "threshold": ctx.entry.label_threshold_m}
    return run_stage("reference", ctx.stage_dir("reference"), key,
                     lambda: _reference_compute(ctx, ing_res), force=ctx.forced("reference"),
                     provenance={"dataset": ctx.name})


# --------------------------------------------------------------------------- features

def _features_compute(ctx: DatasetContext, ing_res: StageResult,
                      ref_res: StageResult) -> StageOutput:
    obs = ing_res.table("observations", S.OBSERVATIONS)
    labels = ref_res.table("labels", S.LABELS)
    t_first = float(obs["time_gps_s"].min())
    feats = assemble.build_features(obs, labels, ctx.name,
                                    absolute_sequences(ctx.entry, t_first),
                                    properties=ctx.pipeline.catalog.properties(ctx.name),
                                    positions=ing_res.table("wls", S.WLS))
    summary = {"dataset": ctx.name, **assemble.feature_summary(feats),
               "build": feats.attrs["report"]}
    return StageOutput({"features": (feats, S.FEATURES)}, summary)


def features(ctx: DatasetContext) -> StageResult:
    ing_res = ingest(ctx)
    ref_res = reference(ctx)
    key = {"ingest": stage_digest(ing_res), "reference": stage_digest(ref_res),
           "sequences": ctx.entry.sequences, "properties": ctx.pipeline.catalog.properties(ctx.name),
           "invariant": invariant.InvariantSettings().__dict__}
    return run_stage("features", ctx.stage_dir("features"), key,
                     lambda: _features_compute(ctx, ing_res, ref_res),
                     force=ctx.forced("features"), provenance={"dataset": ctx.name})


STAGES = {"ingest": ingest, "reference": reference, "features": features}


def drive_epochs(ctx: PipelineContext, names) -> dict[str, np.ndarray]:
    """Epoch times (GPS s) of every drive of the datasets ``names``: the union over every
    dataset of the catalog on that drive whose files are present (ingest runs as needed), so
    that time blocks cut siblings at the same times. A sibling not in ``names`` whose files
    are missing is left out, with a log line."""
    out = {}
    for drive in sorted({ctx.catalog.drive(n) for n in names}):
        times = []
        for sib in ctx.catalog.siblings(next(n for n in names if ctx.catalog.drive(n) == drive)):
            dctx = dataset_context(ctx, sib)
            if sib not in names and missing_files(dctx.entry, dctx.data_dir):
                log.info("drive %s: sibling %s has no files here; its epochs do not shape the "
                         "time blocks", drive, sib)
                continue
            wls = ingest(dctx).table("wls", S.WLS)
            times.append(wls["time_gps_s"].to_numpy(np.float64))
        out[drive] = np.unique(np.concatenate(times))
    return out


def run_dataset_stage(ctx: PipelineContext, stage: str, dataset: str, out: Path | None = None,
                      force: bool = False) -> StageResult:
    """One of ``ingest``, ``reference``, ``features`` (and what it needs) on ``dataset``;
    ``out`` moves that stage's folder, the upstream stages stay in the workspace."""
    dctx = dataset_context(ctx, dataset, force=(stage,) if force else (),
                           out={stage: Path(out)} if out else None)
    return STAGES[stage](dctx)
