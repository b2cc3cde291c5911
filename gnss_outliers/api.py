"""The Python API: datasets, features, training, export, prediction and localization.

Every function returns its result (DataFrames, fitted models, result objects); outputs are
also cached on disk in the workspace (``$GNSS_OUTLIERS_WORKSPACE``, default ``./artifacts``),
so a second call with the same inputs reuses them. The command line is a thin layer over
these functions.

>>> import gnss_outliers as go
>>> ds = go.load_dataset("synthetic_dense")
>>> feats = go.build_features(ds)
>>> model = go.train(feats, model="xgboost")
>>> art = go.export(model, "my_model")
>>> res = go.localize(ds, variant="cauchy_95", model=art, strategy="exclude")
>>> res.summary["err2d_mean_m"]
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import pandas as pd

from gnss_outliers.estimation import registry as estimation_registry
from gnss_outliers.estimation.registry import DEFAULT_VARIANT
from gnss_outliers.features import schemas as S
from gnss_outliers.features.artifact import is_artifact, open_artifact
from gnss_outliers.features.errors import (ArtifactError, InputFileError,  # noqa: F401 (API)
                                           MissingDataError, SchemaError)
from gnss_outliers.features.lazy import lazy_module
from gnss_outliers.features.model_ref import (DEFAULT_PRETRAINED, ModelRef, available_pretrained,
                                              parse_model_ref, pretrained_default,
                                              pretrained_folder)
from gnss_outliers.features.strict_json import dumps_strict
from gnss_outliers.models import base
from gnss_outliers.models.registry import DEFAULT_MODEL, MODEL_KINDS
from gnss_outliers.pipelines import stages
from gnss_outliers.pipelines.errors import ConfigError
from gnss_outliers.pipelines.config import (Catalog, DatasetEntry, ExperimentConfig,
                                            load_experiment, missing_files)
from gnss_outliers.pipelines.context import PipelineContext, make_context

# each loaded by the functions that run it (listing datasets loads none of them)
crosseval = lazy_module("gnss_outliers.pipelines.crosseval")
experiment = lazy_module("gnss_outliers.pipelines.experiment")
leaderboard_job = lazy_module("gnss_outliers.pipelines.leaderboard")
localize_stage = lazy_module("gnss_outliers.pipelines.localize")
model_registry = lazy_module("gnss_outliers.pipelines.model_registry")
prediction = lazy_module("gnss_outliers.pipelines.prediction")
training = lazy_module("gnss_outliers.pipelines.training")

OutlierModel = base.OutlierModel
CatalogArg = Catalog | str | Path | Sequence[str | Path] | None
ConfigArg = ExperimentConfig | str | Path | None


def _context(config: ConfigArg = None, catalog: CatalogArg = None,
             data_dir: str | Path | None = None,
             workspace: str | Path | None = None) -> PipelineContext:
    if isinstance(catalog, Catalog):
        return make_context(config, catalog=catalog, data_dir=data_dir, workspace=workspace)
    files = [] if catalog is None else [catalog] if isinstance(catalog, (str, Path)) else list(
        catalog)
    return make_context(config, catalogs=files, data_dir=data_dir, workspace=workspace)


# --------------------------------------------------------------------------- datasets

@dataclass(frozen=True)
class Dataset:
    """A dataset of the catalog, bound to a config, a data directory and a workspace.

    The tables are computed on first use (and cached in the workspace): ``observations``,
    ``ground_truth`` (None without truth), ``odometry`` (None without), ``wls`` (per-epoch
    least squares), ``labels`` (reference-solution errors and NLOS labels)."""

    name: str
    context: PipelineContext

    @property
    def entry(self) -> DatasetEntry:
        return self.context.catalog.entry(self.name)

    @property
    def missing_files(self) -> list[Path]:
        """Files the catalog entry names that are not under the data directory."""
        return missing_files(self.entry, self.context.data_dir)

    def stage(self, name: str, force: bool = False, out: str | Path | None = None):
        """Run (or reuse) stage ``ingest``, ``reference`` or ``features``; its StageResult."""
        return stages.run_dataset_stage(self.context, name, self.name, out, force)

    def _table(self, stage: str, table: str, schema):
        res = self.stage(stage)
        if f"{table}.parquet" not in res.manifest["outputs"]:
            return None
        return res.table(table, schema)

    @property
    def observations(self) -> pd.DataFrame:
        return self._table("ingest", "observations", S.OBSERVATIONS)

    @property
    def ground_truth(self) -> pd.DataFrame | None:
        return self._table("ingest", "ground_truth", S.GROUND_TRUTH)

    @property
    def odometry(self) -> pd.DataFrame | None:
        return self._table("ingest", "odometry", S.ODOMETRY)

    @property
    def wls(self) -> pd.DataFrame:
        return self._table("ingest", "wls", S.WLS)

    @property
    def labels(self) -> pd.DataFrame:
        return self._table("reference", "labels", S.LABELS)

    def __repr__(self) -> str:
        e = self.entry
        return f"Dataset({self.name!r}, reader={e.reader!r}, {e.description!r})"


def load_dataset(name: str, catalog: CatalogArg = None, data_dir: str | Path | None = None,
                 *, config: ConfigArg = None, workspace: str | Path | None = None) -> Dataset:
    """Dataset ``name`` from the built-in catalog merged with ``catalog`` (a user catalog
    file, a list of them, or a :class:`Catalog`). ``data_dir``: the data root (else
    ``$GNSS_OUTLIERS_DATA``); ``config``: the experiment config whose stage settings apply
    (an object, a path or a built-in name; default ``default``); ``workspace``: where outputs
    are cached."""
    ctx = _context(config, catalog, data_dir, workspace)
    ctx.catalog.entry(name)  # unknown name -> ConfigError listing the catalog
    return Dataset(name, ctx)


def list_datasets(catalog: CatalogArg = None, data_dir: str | Path | None = None) -> pd.DataFrame:
    """One row per catalog dataset: name, reader, description, where the entry comes from,
    and how many of its files are present under the data directory."""
    ctx = _context(None, catalog, data_dir)
    rows = []
    for name, e in sorted(ctx.catalog.datasets.items()):
        roles = [r for rel in e.files.values() for r in ([rel] if isinstance(rel, str) else rel)]
        missing = missing_files(e, ctx.data_dir)
        rows.append({"name": name, "reader": e.reader, "receiver": e.receiver, "place": e.place,
                     "city": e.city, "description": e.description,
                     "catalog": ctx.catalog.sources.get(name, ""),
                     "files": len(roles), "files_present": len(roles) - len(missing),
                     "ready": not missing,
                     "missing": [str(p) for p in missing]})
    return pd.DataFrame(rows)


def _as_dataset(dataset: Dataset | str) -> Dataset:
    return dataset if isinstance(dataset, Dataset) else load_dataset(dataset)


def _with_stage_settings(ctx: PipelineContext, settings: dict[str, Any]) -> PipelineContext:
    """The context with ``settings`` applied to the ingest / reference / labels / windows
    stage settings, each name routed to the one stage that has it."""
    if not settings:
        return ctx
    cfg = ctx.config
    sections = {"ingest": cfg.stages.ingest, "reference": cfg.stages.reference,
                "labels": cfg.stages.labels, "windows": cfg.stages.windows}
    stages_dump = cfg.model_dump(mode="json")["stages"]
    for key, value in settings.items():
        owners = [s for s, m in sections.items() if key in type(m).model_fields]
        if not owners:
            known = sorted(f for m in sections.values() for f in type(m).model_fields)
            raise ConfigError(f"build_features: unknown setting '{key}'; known: {known}")
        stages_dump[owners[0]][key] = value
    new = ExperimentConfig.model_validate({**cfg.model_dump(mode="json"), "stages": stages_dump})
    return ctx.with_config(new)


def build_features(dataset: Dataset | str, **settings) -> pd.DataFrame:
    """The labelled FEATURES table of ``dataset`` (running ingest and the reference solution
    as needed). ``settings`` override stage settings by name, e.g. ``elevation_mask_deg=15``,
    ``rss_window=10``, ``threshold_m=20`` (the NLOS threshold where a row has no dataset
    label), ``kernel='cauchy'`` (the reference's kernel)."""
    ds = _as_dataset(dataset)
    ds = Dataset(ds.name, _with_stage_settings(ds.context, settings))
    return ds._table("features", "features", S.FEATURES)


# --------------------------------------------------------------------------- models

def _known(what: str, value, names) -> None:
    """ConfigError naming ``value`` and the known names unless it is one of them."""
    if value not in names:
        raise ConfigError(f"unknown {what} {value!r}; known: {', '.join(names)}")


def train(features: pd.DataFrame, model: str = DEFAULT_MODEL, params: dict | None = None, *,
          split: Sequence[float] = (0.7, 0.15, 0.15), seed: int = 0) -> OutlierModel:
    """A model of kind ``model`` fitted on a FEATURES table (one dataset or several, e.g.
    ``pd.concat`` of :func:`build_features` results).

    Every (dataset, sequence) is split into consecutive time blocks (train / validation /
    test by ``split``); the model tunes its decision threshold on the validation block. The
    test-block scores are in ``model.metrics_["test"]`` (NLOS precision / recall / F1,
    PR-AUC, calibration, error regression)."""
    _known("model kind", model, MODEL_KINDS)
    params = {"seed": seed, **(params or {})}
    try:  # every parameter (the feature set among them) before any work
        base.build_model(model, params)
    except ValueError as exc:
        raise ConfigError(f"train: {exc}") from None
    fit = training.fit_on_blocks(features, model, params, split)
    fitted = fit.model
    fitted.metrics_ = {"test": fit.test_metrics, "val": fit.val_metrics,
                       "split": list(split), "train_s": fit.train_s}
    return fitted


def export(model: OutlierModel, path: str | Path) -> Path:
    """Write a fitted model as an artifact folder (manifest with checksums, ONNX graph,
    native parameters; no pickle) that the estimator loads; returns the folder."""
    return Path(model.save(Path(path), metrics=getattr(model, "metrics_", None)))


def load_model(model: str | Path, *, workspace: str | Path | None = None) -> OutlierModel:
    """A model back from any model reference: an artifact folder, ``models:/NAME/VERSION``,
    ``models:/NAME@ALIAS`` (the registry of ``workspace``) or ``pretrained:NAME``; checksums
    verified."""
    ref = parse_model_ref(model)
    ctx = _context(workspace=workspace)
    return base.load_model(model_registry.resolve_model(ctx, ref))


def list_models(*, workspace: str | Path | None = None) -> pd.DataFrame:
    """The models a ``--model`` can name: every pretrained model shipped with the package
    (``pretrained:NAME``; ``default`` marked) and every model registered in the workspace's
    MLflow store (``models:/NAME@ALIAS`` per alias, else ``models:/NAME/VERSION``)."""
    rows = []
    default = pretrained_default()
    for name in available_pretrained():
        if name == DEFAULT_PRETRAINED:
            continue
        m = open_artifact(pretrained_folder(name)).manifest
        card = m.get("card") or {}
        rows.append({"reference": f"pretrained:{name}", "source": "pretrained",
                     "model_kind": m["model_kind"], "feature_set": m.get("feature_set"),
                     "trained_on": (m.get("training") or {}).get("train_set", ""),
                     "default": name == default,
                     "ood_nlos_f1": (card.get("honest_protocol", {}).get("distinct_folds", {})
                                     .get("mean_nlos_f1"))})
    ctx = _context(workspace=workspace)
    db = ctx.tracking_uri()
    if not db.startswith("sqlite:///") or Path(db[len("sqlite:///"):]).is_file():
        for r in model_registry.registered_models(db):
            refs = ([f"models:/{r['name']}@{a}" for a in sorted(r["aliases"])]
                    or [f"models:/{r['name']}/{r['latest_version']}"])
            for ref in refs:
                rows.append({"reference": ref, "source": "registered",
                             "model_kind": r["tags"].get("model_kind", ""), "feature_set": "",
                             "trained_on": r["tags"].get("datasets", ""), "default": False,
                             "ood_nlos_f1": None})
    return pd.DataFrame(rows, columns=["reference", "source", "model_kind", "feature_set",
                                       "trained_on", "default", "ood_nlos_f1"])


def model_card(model: str | Path, *, workspace: str | Path | None = None) -> dict:
    """What is known of a model reference: a pretrained model's card, else the artifact's
    manifest fields (kind, feature set, calibration, threshold, training)."""
    ref = parse_model_ref(model)
    art = model_registry.resolve_model(_context(workspace=workspace), ref)
    m = art.manifest
    if m.get("card"):
        return dict(m["card"])
    return {"reference": str(ref), "model_kind": m["model_kind"],
            "feature_set": m.get("feature_set"), "feature_names": m["feature_names"],
            "calibration": (m.get("calibration") or {}).get("method"),
            "decision_threshold": m["label"]["decision_threshold"],
            "label_rule": m["label"]["rule"], "training": m.get("training"),
            "metrics": m.get("metrics")}


def _artifact_for(ctx: PipelineContext, model) -> ModelRef:
    """The model reference of ``model``: any reference, parsed; a fitted model is exported
    into the workspace once (keyed by its kind, parameters, training data and threshold)."""
    if isinstance(model, (str, Path, ModelRef)):
        return parse_model_ref(model)
    if not isinstance(model, OutlierModel):
        raise TypeError(f"model: expected a fitted model or a model reference, got "
                        f"{type(model).__name__}")
    ident = dumps_strict({"kind": model.kind, "params": model.params,
                          "data": getattr(model, "training_data_sha256_", ""),
                          "threshold": getattr(model, "threshold_", None)})
    path = ctx.workspace / "models" / f"{model.kind}-{hashlib.sha256(ident.encode()).hexdigest()[:12]}"
    if not is_artifact(path):
        export(model, path)
    return parse_model_ref(path)


def predict(dataset: Dataset | str, model) -> pd.DataFrame:
    """PREDICTIONS of ``model`` (a fitted model or any model reference: an artifact folder,
    ``models:/NAME@ALIAS``, ``models:/NAME/VERSION``, ``pretrained:NAME``)
    on every row of the dataset's features table, with ``is_nlos_pred`` at the model's own
    tuned threshold; ``.attrs['summary']`` holds the scores where the dataset has labels."""
    ds = _as_dataset(dataset)
    ref = _artifact_for(ds.context, model)
    res = prediction.predict(ds.context, ds.name, ref)
    preds = res.table("predictions", S.PREDICTIONS)
    preds.attrs["summary"] = dict(res.summary)
    return preds


# --------------------------------------------------------------------------- localization

@dataclass
class LocalizationResult:
    """``trajectory``: one row per epoch (TRAJECTORY columns plus lat/lon/height);
    ``events``: what happened (bridged outages, divergences, excluded faults);
    ``summary``: 2-D error statistics (``err2d_mean_m``, ``err2d_p95_m``, ... of the online
    estimate, or of the batch one with ``online=False``) where the dataset has truth, ms per
    epoch, and per-sequence blocks; ``out_dir``: the stage folder; ``cached``: True when an
    unchanged earlier run was reused."""

    trajectory: pd.DataFrame
    events: list[str] = field(default_factory=list)
    summary: dict = field(default_factory=dict)
    out_dir: Path | None = None
    cached: bool = False


def localize(dataset: Dataset | str, variant: str = DEFAULT_VARIANT, model=None,
             strategy: str | None = None, *, predictions: str | Path | None = None,
             online: bool = True, batch: bool = False, settings: dict | None = None,
             strategy_settings: dict | None = None, noise_settings: dict | None = None,
             out: str | Path | None = None, force: bool = False) -> LocalizationResult:
    """Run localizer ``variant`` (``gaussian``, ``cauchy_95``, ``lcauchy_50``, a mixture, ...)
    on ``dataset``; with ``model`` (a fitted model or any model reference, e.g.
    ``models:/NAME@ALIAS`` or ``pretrained:NAME``) or ``predictions`` (a PREDICTIONS Parquet file) the closed loop
    applies ``strategy`` (``exclude`` when not given; ``inflate``, ``correct``, ``prior``).
    ``settings`` override LocalizerSettings by name (``odometry_noise.FIELD`` for a field of
    its odometry noise), ``strategy_settings`` StrategySettings
    (e.g. ``{"threshold": 0.6, "missing": "exclude"}``), ``noise_settings`` the parameters of
    the variant's noise model (e.g. ``{"min_sd": 0.5}`` for ``msm_vbi``; config:
    ``stages.localize.noise``); ``online=False`` solves in batch,
    ``batch=True`` (online) solves in batch too (the summary's ``err2d_*`` fields).
    Without ``variant``: the registry's ``DEFAULT_VARIANT``. Every name (dataset, variant,
    strategy, model reference) is checked before any work."""
    ds = _as_dataset(dataset)
    _known("variant", variant, estimation_registry.VARIANT_NAMES)
    if strategy is not None:
        _known("strategy", strategy, estimation_registry.STRATEGY_NAMES)
    ctx = ds.context
    loc = ctx.config.stages.localize
    loc_cfg = loc.model_copy(
        update={"online": online, "batch": bool(batch and online),
                "localizer": {**loc.localizer, **(settings or {})},
                "strategy": {**loc.strategy, **(strategy_settings or {})},
                "noise": ({**loc.noise, variant: {**loc.noise.get(variant, {}), **noise_settings}}
                          if noise_settings else loc.noise)})
    cfg = ctx.config.model_copy(update={"stages": ctx.config.stages.model_copy(
        update={"localize": loc_cfg})})
    cfg = ExperimentConfig.model_validate(cfg.model_dump(mode="json"))
    ctx = ctx.with_config(cfg)
    ref = _artifact_for(ctx, model) if model is not None else None
    if (ref or predictions) and strategy is None:
        strategy = "exclude"
    job = localize_stage.LocalizeJob(ds.name, variant, strategy, ref.text if ref else None,
                                     ref.label if ref else None,
                                     str(predictions) if predictions else None,
                                     out_dir=str(out) if out else None)
    res = localize_stage.localize(stages.dataset_context(ctx, ds.name,
                                               force=("localize",) if force else ()), job)
    traj = res.table("trajectory", S.TRAJECTORY)
    return LocalizationResult(traj, list(res.summary.get("events", [])), dict(res.summary),
                              res.out_dir, res.skipped)


# --------------------------------------------------------------------------- experiments

def load_config(ref: str | Path = "default", catalog: CatalogArg = None) -> ExperimentConfig:
    """An experiment config (a path or a built-in name: ``demo``, ``robust``, ``paper``, ...),
    validated; change it in memory with ``cfg.model_copy(update=...)`` and pass it on."""
    return load_experiment(ref, _context(None, catalog).catalog)


def evaluate(config: ConfigArg, *, catalog: CatalogArg = None, data_dir=None, workspace=None,
             out: str | Path | None = None, force: bool = False) -> dict:
    """The cross-evaluation of ``config`` (``stages.evaluate``): its summary (the report and
    the matrix are in ``summary['out_dir']``)."""
    return crosseval.evaluate(_context(config, catalog, data_dir, workspace), out_dir=out,
                              force=force)


def compare(config: ConfigArg, *, catalog: CatalogArg = None, data_dir=None, workspace=None,
            out: str | Path | None = None, force: bool = False) -> dict:
    """The robust-localizer comparison of ``config`` (``stages.localize``): kernel and
    noise-model tables per dataset."""
    return localize_stage.compare(_context(config, catalog, data_dir, workspace), out_dir=out,
                        force=("localize",) if force else ())


def run(config: ConfigArg, *, catalog: CatalogArg = None, data_dir=None, workspace=None,
        force: Sequence[str] = ()) -> dict:
    """Every stage of an experiment (datasets, training, cross-evaluation, closed loop)."""
    return experiment.run_experiment(_context(config, catalog, data_dir, workspace),
                                     tuple(force))


def leaderboard(models: Sequence[str] | None = None, datasets: Sequence[str] | None = None, *,
                catalog: CatalogArg = None, data_dir=None, workspace=None,
                config: ConfigArg = None, out: str | Path | None = None,
                variants: Sequence[str] | None = None, peers: str | Path | None = None,
                rnx2rtkp: str | None = None, boards: Sequence[str] = ("predictor", "localizer"),
                track: bool = True) -> dict:
    """The leaderboard (``pipelines/leaderboard.py``): ``models`` (``pretrained:NAME``, artifact
    folders, ``models:/NAME@ALIAS``; default every pretrained and registered model) and the
    rules on every labelled dataset of the catalog they never trained on (by drive), and every
    noise variant (``variants``) and the closed loop on every dataset with ground truth, beside
    the peers (``peers``: the folder holding ``librsf/run``; ``rnx2rtkp``: RTKLIB's program).
    Writes ``leaderboard.json``, ``.md`` and ``.html`` into ``out`` (default
    ``<workspace>/<experiment>/leaderboard``) and logs an MLflow run unless ``track=False``;
    returns the summary (``out_dir``, ``files``, ``headline``, ``mlflow_run_id``)."""
    ctx = _context(config, catalog, data_dir, workspace)
    return leaderboard_job.leaderboard(ctx, out, models, datasets, variants, peers, rnx2rtkp,
                                       tuple(boards), track)
