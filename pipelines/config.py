"""YAML configs validated on load: the dataset catalog and experiment configs.

Every model forbids unknown keys, so a typo is an error naming the file and the field
(``demo.yaml: field 'stages.train.modles': extra inputs are not permitted``).

The built-in configs and catalog ship inside the package (``gnss_outliers.configs``, read
from the package's folder): ``demo`` or ``configs/demo.yaml`` names the built-in demo
wherever the command runs, a path that exists names the user's own file. User catalogs
(``--catalog FILE``, repeatable, and ``$GNSS_OUTLIERS_CATALOG``, a path list) are merged over
the built-in one: they add datasets, and an entry with a built-in name replaces it.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import json
import logging
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Sequence

from gnss_outliers.estimation import registry
from gnss_outliers.features.errors import ArtifactError
from gnss_outliers.features.feature_sets import DEFAULT_FEATURE_SET, FEATURE_SETS
from gnss_outliers.features.lazy import lazy_module
from gnss_outliers.features.readers import READERS, reader_spec
from gnss_outliers.models.registry import DEFAULT_MODEL, MODEL_KINDS

from .errors import ConfigError
from .settings_base import (Field, StrictSettings, ValidationError, field_validator,
                            model_validator)
from .yaml_documents import YamlSyntaxError, parse_yaml

# a model reference in a config is parsed (and a pretrained name checked) when one is given:
# validating a config stays free of numpy (tests/pipelines/test_config.py)
model_ref = lazy_module("gnss_outliers.features.model_ref")
# only where the configs package is not a plain folder on disk (see _builtin_root)
resources = lazy_module("importlib.resources")

log = logging.getLogger("gnss_outliers")

BUILTIN_PACKAGE = "gnss_outliers.configs"
CATALOG_FILE = "datasets.yaml"
DEFAULT_CONFIG = "default"
DATA_ENV = "GNSS_OUTLIERS_DATA"
CATALOG_ENV = "GNSS_OUTLIERS_CATALOG"
WORKSPACE_ENV = "GNSS_OUTLIERS_WORKSPACE"
DEFAULT_WORKSPACE = "artifacts"
#: in a source checkout, the shared data folder beside it (the last fallback of the data dir)
CHECKOUT_DATA_DIR = Path(__file__).resolve().parents[2] / "shared" / "data"

CONSTELLATIONS = ("G", "R", "E", "C", "J")


def _check_model_refs(refs):
    """``refs`` unchanged when each parses as a model reference (a pretrained name checked
    against the installed ones), else the parser's message as a validation error."""
    for ref in refs:
        try:
            model_ref.parse_model_ref(ref)
        except ArtifactError as exc:
            raise ValueError(str(exc)) from None
    return refs


def _only_known(values, known, what: str):
    """Field validator body: refuse names not in ``known``, listing the valid ones."""
    vals = (values,) if isinstance(values, str) else values
    bad = [v for v in vals if v not in known]
    if bad:
        raise ValueError(f"unknown {what} {bad}; known: {list(known)}")
    return values


class _Strict(StrictSettings):
    """Every config record: validated on load, frozen, unknown keys refused."""


# --------------------------------------------------------------------------- catalog

class DatasetEntry(_Strict):
    """One dataset of the catalog: how to read it (a reader of ``features.readers.READERS``,
    its files and options) and what it holds (receiver, place, city: the properties
    cross-evaluation groups by; they also become columns of the features table)."""

    reader: str = Field(description="catalog reader name (features.readers.READERS)")
    description: str = ""
    source: str = Field("", description="where the files come from, shown when missing")
    receiver: str = Field("unknown", pattern=r"^[a-z0-9_]+$", description="e.g. ublox_m8t")
    place: str = Field("unknown", pattern=r"^[a-z0-9_]+$", description="e.g. hk_tst")
    city: str = Field("unknown", pattern=r"^[a-z0-9_]+$", description="e.g. hong_kong")
    drive: str | None = Field(
        None, pattern=r"^[a-z0-9_]+$",
        description="the recording: datasets recorded together, on one vehicle at one time, "
                    "share one (receivers on one car); unset: the dataset is a drive of its "
                    "own. Out-of-distribution splits never train on a test set's drive")
    files: dict[str, str | list[str]] = Field(default_factory=dict,
                                              description="role -> path(s) under the data dir")
    options: dict[str, Any] = Field(default_factory=dict,
                                    description="the reader's dataset options")
    constellations: tuple[str, ...] = ("G",)
    time_span_gps_s: tuple[float, float] | None = Field(
        None, description="[first, last] GPS s: ingest keeps only the epochs inside (cuts a "
                          "drive); unset keeps every epoch")
    sequences: dict[str, tuple[float, float]] = Field(
        default_factory=dict, description="named windows, seconds from the first epoch")
    label_threshold_m: float | None = None
    licence: str = Field("", description="the data's licence, shown in pretrained model cards")

    @field_validator("reader")
    @classmethod
    def _known_reader(cls, v):
        return _only_known(v, tuple(READERS), "reader")

    @field_validator("constellations")
    @classmethod
    def _known_constellations(cls, v):
        return _only_known(v, CONSTELLATIONS, "constellation(s)")

    @field_validator("time_span_gps_s")
    @classmethod
    def _span_ordered(cls, v):
        if v is not None and not v[1] > v[0]:
            raise ValueError(f"time_span_gps_s ends ({v[1]}) before it starts ({v[0]})")
        return v

    @field_validator("sequences")
    @classmethod
    def _ordered(cls, v):
        for name, (a, b) in v.items():
            if not b > a:
                raise ValueError(f"sequence '{name}' ends ({b}) before it starts ({a})")
        return v

    @model_validator(mode="after")
    def _fits_reader(self):
        problems = reader_spec(self.reader).problems(self.files, self.options)
        if problems:
            raise ValueError("; ".join(problems))
        return self

    def reader_options(self) -> dict:
        """The options handed to the reader: the entry's, with the reader's defaults."""
        return reader_spec(self.reader).resolve_options(self.options)


class CatalogFile(_Strict):
    """One catalog file: dataset name -> entry."""

    datasets: dict[str, DatasetEntry]


@dataclass(frozen=True)
class Catalog:
    """The merged catalog: the built-in datasets and the user's, with where each came from."""

    datasets: dict[str, DatasetEntry]
    sources: dict[str, str] = field(default_factory=dict)

    def entry(self, name: str) -> DatasetEntry:
        if name not in self.datasets:
            raise ConfigError(f"unknown dataset '{name}'; the catalog has "
                              f"{sorted(self.datasets)} (add your own with --catalog FILE)")
        return self.datasets[name]

    def drive(self, name: str) -> str:
        """The drive of dataset ``name``: its entry's ``drive``, else its own name."""
        return self.entry(name).drive or name

    def siblings(self, name: str) -> list[str]:
        """Every dataset of the catalog on the drive of ``name`` (itself included)."""
        d = self.drive(name)
        return sorted(n for n in self.datasets if (self.datasets[n].drive or n) == d)

    def properties(self, name: str) -> dict[str, str]:
        """The properties a features table carries and folds group by."""
        e = self.entry(name)
        return {"receiver": e.receiver, "place": e.place, "city": e.city,
                "drive": self.drive(name)}


# --------------------------------------------------------------------------- experiment

class IngestSettings(_Strict):
    elevation_mask_deg: float = Field(10.0, ge=0, lt=90)
    cn0_mask_dbhz: float = Field(0.0, ge=0, lt=60)
    rss_window: int = Field(5, ge=1, le=100, description="epochs in the windowed RSS")


class ReferenceStage(_Strict):
    # lower_cauchy: NLOS only lengthens a pseudorange, so long residuals get a harder Cauchy
    # than short ones and do not drag the clock (synthetic truth: 0.44 m RMS vs 0.58 m).
    kernel: Literal["gaussian", "huber", "cauchy", "lower_cauchy"] = "lower_cauchy"
    kernel_k: float = Field(0.5, gt=0, description="kernel constant on the whitened residual")
    kernel_k_short: float = Field(0.65, gt=0, description="lower_cauchy: constant for short ones")
    # A TCXO's white-frequency and frequency random-walk noise (h0 ~ 2e-19, h-2 ~ 2e-20):
    # tighter than this lets NLOS-biased epochs drag the clock; looser lets it wander.
    clock_bias_q_m2ps: float = Field(0.01, gt=0)
    clock_drift_q_m2ps3: float = Field(0.04, gt=0)
    gt_sigma_m: float = Field(0.05, gt=0, description="ground-truth position prior std")
    solver: Literal["batch", "incremental"] = "batch"


class LabelStage(_Strict):
    threshold_m: float = Field(15.0, gt=0, description="|pr_error_m| above this is NLOS where no given label")


class WindowSettings(_Strict):
    length: int = Field(10, ge=1, le=200)


class TrainStage(_Strict):
    models: tuple[str, ...] = ("cn0_threshold", "xgboost")
    train_sets: tuple[str, ...] = ()
    split: tuple[float, float, float] = Field(
        (0.7, 0.15, 0.15), description="train / validation / test fractions of every drive's "
                                       "epochs, in time order")
    guard_s: float = Field(20.0, ge=0, description="seconds left out before each cut (between "
                           "train and validation, validation and test): at least the longest "
                           "model window (features.splits.DEFAULT_GUARD_S, kept light here)")
    params: dict[str, dict] = Field(default_factory=dict)
    register_models: bool = True

    @field_validator("models")
    @classmethod
    def _known_models(cls, v):
        return _only_known(v, MODEL_KINDS, "model(s)")

    @field_validator("split")
    @classmethod
    def _fractions(cls, v):
        if any(f < 0 for f in v) or abs(sum(v) - 1) > 1e-6:
            raise ValueError(f"split fractions {list(v)} must be >= 0 and sum to 1")
        return v

    @model_validator(mode="after")
    def _params_for_listed(self):
        bad = [k for k in self.params if k not in MODEL_KINDS]
        if bad:
            raise ValueError(f"params given for unknown model(s) {bad}")
        return self


class Preregistered(_Strict):
    """The one learned configuration an out-of-distribution fold reports: chosen before any
    fold runs (the package's default model and feature set)."""

    model: str = DEFAULT_MODEL
    feature_set: str = DEFAULT_FEATURE_SET

    @field_validator("model")
    @classmethod
    def _known_model(cls, v):
        return _only_known(v, MODEL_KINDS, "model")

    @field_validator("feature_set")
    @classmethod
    def _known_set(cls, v):
        return _only_known(v, tuple(FEATURE_SETS), "feature set")


class EvaluateStage(_Strict):
    train_sets: tuple[str, ...] = Field((), description="dataset names; 'a+b' trains on both")
    test_sets: tuple[str, ...] = ()
    models: tuple[str, ...] = Field((), description="models to evaluate; empty: stages.train.models"
                                    " (both threshold baselines are always added)")
    importance_repeats: int = Field(5, ge=1, le=100)
    importance_rows: int = Field(20000, ge=100)
    scatter_points: int = Field(3000, ge=100, description="points per predicted-vs-true panel")
    # out-of-distribution folds over the datasets of the experiment (pipelines/folds.py)
    leave_one_out: tuple[Literal["receiver", "place", "city", "cell"], ...] = Field(
        (), description="axes of out-of-distribution folds: train on the other groups (none "
                        "of their drives), test on one; 'cell': per dataset, train on every "
                        "dataset of another receiver and another drive")
    preregistered: Preregistered = Field(
        default_factory=lambda: Preregistered(),
        description="the learned configuration every fold reports, fixed before the folds run")
    seeds: tuple[int, ...] = Field((), description="folds: every learned model once per seed "
                                   "(spreads); empty: the experiment seed")
    seeded_feature_sets: tuple[str, ...] = Field(
        (), description="folds: the feature sets run at every seed (the others at the first "
                        "seed only); empty: all")
    feature_sets: tuple[str, ...] = Field(
        (), description="feature sets every learned model is evaluated with (matrix and "
                        "folds); empty: the model's own parameters")
    ablation_models: tuple[str, ...] = Field(
        (), description="models refitted without each feature in turn (fold axes below)")
    ablation_axes: tuple[Literal["receiver", "place", "city", "cell"], ...] = ("receiver",)
    max_train_rows: int = Field(0, ge=0, description="folds: at most about this many "
                                "training rows (runs of consecutive epochs); 0 keeps all")
    reliability_bins: int = Field(10, ge=2, le=50)

    @field_validator("models", "ablation_models")
    @classmethod
    def _known_models(cls, v):
        return _only_known(v, MODEL_KINDS, "model(s)")

    @field_validator("feature_sets", "seeded_feature_sets")
    @classmethod
    def _known_feature_sets(cls, v):
        return _only_known(v, tuple(FEATURE_SETS), "feature set(s)")


#: ``strategy_base: auto``: chosen per train set on its own drives (pipelines/closed_loop.py)
AUTO = "auto"


class LearnedChoice(_Strict):
    """The learned closed-loop row a drive reports, fixed before any drive runs."""

    model: str = DEFAULT_MODEL
    strategy: str = "inflate"

    @field_validator("model")
    @classmethod
    def _known_model(cls, v):
        return _only_known(v, MODEL_KINDS, "model")

    @field_validator("strategy")
    @classmethod
    def _known_strategy(cls, v):
        return _only_known(v, registry.STRATEGY_NAMES, "strategy")


class LocalizeStage(_Strict):
    datasets: tuple[str, ...] = ()
    variants: tuple[str, ...] = ("gaussian", "cauchy_95")
    strategies: tuple[str, ...] = ()
    strategy_base: str = Field("cauchy_95", description="base variant of the learned "
                               "strategies; 'auto': per train set, the static variant with the "
                               "lowest mean online error on its own drives")
    preregistered: LearnedChoice = Field(default_factory=lambda: LearnedChoice(),
                                         description="the learned row each drive reports")
    prior_base: str = Field("mhgmm_mpma", description="base variant of the 'prior' strategy")
    groups: tuple[Literal["OOD", "ID"], ...] = Field(
        ("OOD", "ID"), description="closed loop: run learned models out of distribution "
        "(trained without the dataset) and/or in distribution (its held-out block)")
    online: bool = True
    batch: bool = Field(False, description="with online: also run batch (summary gets both)")
    odometry: bool = True
    localizer: dict[str, float | int | bool | str | None] = Field(
        default_factory=dict, description="LocalizerSettings overrides, e.g. fixed_lag_s "
        "(null for a setting that can be off, e.g. innovation_gate_m)")
    strategy: dict[str, float | int | bool | str | None] = Field(
        default_factory=dict, description="closed loop: StrategySettings overrides, e.g. "
        "threshold, min_sats, missing (what a pseudorange without a prediction gets)")
    noise: dict[str, dict[str, float | int | bool | str | None]] = Field(
        default_factory=dict, description="per variant, parameters of its noise model's "
        "factory, e.g. {msm_vbi: {min_sd: 0.5}} (the self-tuning mixtures take every "
        "SharedMixtureSettings field; a parameter the factory does not take is refused "
        "before any work)")
    models: tuple[str, ...] = Field(
        (), description="closed loop: model references (pretrained:NAME, an artifact folder, "
        "models:/NAME@ALIAS) run with every strategy beside the trained models, grouped by "
        "the training datasets their manifests name (OOD on drives they never saw)")

    @field_validator("variants", "strategy_base", "prior_base")
    @classmethod
    def _known_variants(cls, v, info):
        vals = (v,) if isinstance(v, str) else v
        bad = [x for x in vals if x not in registry.VARIANT_NAMES
               and not (info.field_name == "strategy_base" and x == AUTO)]
        if bad:
            raise ValueError(f"unknown variant(s) {bad}; known: gaussian, "
                             f"<kernel>_<eff> for kernels {list(registry.KERNELS)} and "
                             f"efficiencies {list(registry.EFFICIENCIES)}, "
                             f"{', '.join(registry.ONE_SIDED_VARIANTS)}, "
                             f"{', '.join(registry.MIXTURE_VARIANTS)}")
        return v

    @field_validator("strategies")
    @classmethod
    def _known_strategies(cls, v):
        return _only_known(v, registry.STRATEGY_NAMES, "strategy(ies)")

    @field_validator("models")
    @classmethod
    def _model_references(cls, v):
        return _check_model_refs(v)

    @field_validator("noise")
    @classmethod
    def _noise_of_known_variants(cls, v):
        _only_known(tuple(v), registry.VARIANT_NAMES, "variant(s) in stages.localize.noise")
        return v

    @field_validator("localizer")
    @classmethod
    def _known_online_solver(cls, v):
        if "online_solver" in v:
            _only_known((v["online_solver"],), registry.SOLVER_NAMES, "online solver")
        return v


class PretrainedEntry(_Strict):
    """One pretrained predictor: a model kind trained (with ``stages.train.params``) on the
    pooled train set, and what is known to go wrong with it."""

    model: str
    failure_modes: tuple[str, ...] = ()

    @field_validator("model")
    @classmethod
    def _known_model(cls, v):
        return _only_known(v, MODEL_KINDS, "model")


class PretrainedStage(_Strict):
    """``pipelines/pretrained.py``: the artifacts a package ships as ``pretrained:NAME``."""

    train_set: str = Field("", description="'a+b+...': the pooled datasets; empty: every "
                                           "dataset of the experiment")
    models: dict[str, PretrainedEntry] = Field(default_factory=dict)
    default: str = Field("auto", description="the entry 'pretrained:default' names; 'auto': "
                         "the best mean out-of-distribution F1 over the protocol's folds")
    out: str | None = Field(None, description="folder the artifacts go to (default "
                            "<workspace>/<experiment>/pretrained)")
    protocol: str = Field("", description="the experiment config whose out-of-distribution "
                          "folds score the entries for their cards (its evaluate stage, "
                          "cached; its model parameters must be these); empty: this one's")

    @field_validator("models")
    @classmethod
    def _names(cls, v):
        bad = [n for n in v if not re.fullmatch(r"[a-z0-9][a-z0-9_.-]*", n) or n == "default"]
        if bad:
            raise ValueError(f"pretrained names {bad}: lower-case letters, digits, '_', '.', "
                             f"'-' ('default' is the alias)")
        return v


class Stages(_Strict):
    ingest: IngestSettings = IngestSettings()
    reference: ReferenceStage = ReferenceStage()
    labels: LabelStage = LabelStage()
    windows: WindowSettings = WindowSettings()
    train: TrainStage = TrainStage()
    evaluate: EvaluateStage = EvaluateStage()
    localize: LocalizeStage = LocalizeStage()
    pretrained: PretrainedStage = PretrainedStage()


class Tracking(_Strict):
    uri: str | None = Field(None, description="MLflow tracking URI; default sqlite in the workspace")
    experiment: str | None = None


class Promotion(_Strict):
    """Champion/challenger rule of ``retrain`` (``pipelines/retrain.py``)."""

    metric: str = Field("nlos_f1", description="a test metric, e.g. nlos_f1, nlos_pr_auc, "
                        "accuracy, rmse_m")
    evaluation: Literal["heldout_and_ood", "heldout", "ood"] = Field(
        "heldout_and_ood", description="the data both models are scored on (neither saw it)")
    higher_is_better: bool = True
    min_improvement: float = Field(0.01, ge=0, description="margin the challenger must win by")
    alias: str = "champion"
    baseline: str | None = Field(
        None, description="a model reference (e.g. pretrained:default) that a registered "
        "model without a champion must beat, on the same rule, to become its first champion")

    @field_validator("baseline")
    @classmethod
    def _baseline_reference(cls, v):
        return v if v is None else _check_model_refs((v,))[0]


class Parallel(_Strict):
    """How fan-outs run (``pipelines/executor.py``; ``docs/parallel.md``)."""

    backend: Literal["sequential", "processes", "threads", "dask"] = "processes"
    n_jobs: int = Field(2, ge=1, le=256, description="workers (dask without an address: "
                        "LocalCluster worker processes)")
    address: str | None = Field(None, description="dask: scheduler address, e.g. "
                                "tcp://host:8786; none: a LocalCluster of n_jobs processes")
    progress_s: float = Field(5.0, gt=0, description="seconds between progress lines")

    @model_validator(mode="after")
    def _address_for_dask(self):
        if self.address is not None:
            if self.backend != "dask":
                raise ValueError(f"parallel.address is for backend 'dask', not "
                                 f"'{self.backend}'")
            if not re.fullmatch(r"[a-z][a-z0-9+]*://\S+|[^\s:/]+:\d+", self.address):
                raise ValueError(f"parallel.address {self.address!r} is not a scheduler "
                                 f"address like tcp://host:8786")
        return self


class ExperimentConfig(_Strict):
    """An experiment: which datasets, which stages with which settings, where results go."""

    experiment: str = Field(pattern=r"^[A-Za-z0-9_.-]+$")
    description: str = ""
    datasets: tuple[str, ...]
    workspace: str | None = Field(None, description="root of every output and the MLflow "
                                  "store; --workspace and $GNSS_OUTLIERS_WORKSPACE override it")
    seed: int = 0
    stages: Stages = Stages()
    tracking: Tracking = Tracking()
    promotion: Promotion = Promotion()
    parallel: Parallel = Parallel()
    lock_timeout_s: float = Field(0.0, ge=0)


# --------------------------------------------------------------------------- loading

def _format_errors(label: str, exc: ValidationError) -> str:
    lines = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"]) or "<top level>"
        lines.append(f"{label}: field '{loc}': {err['msg']}")
    return "\n".join(lines)


def builtin_config_names() -> list[str]:
    """Names of the experiment configs shipped with the package (``demo``, ``robust``, ...)."""
    root = _builtin_root()
    return sorted(p.name[:-5] for p in root.iterdir()
                  if p.name.endswith(".yaml") and p.name != CATALOG_FILE)


def _builtin(name: str):
    """The packaged resource for ``demo``, ``demo.yaml`` or ``configs/demo.yaml``, else None."""
    stem = Path(name).name
    stem = stem[:-5] if stem.endswith(".yaml") else stem
    if Path(name).parent not in (Path("."), Path("configs")) or not stem:
        return None
    res = _builtin_root() / f"{stem}.yaml"
    return res if res.is_file() else None


@functools.lru_cache(maxsize=1)
def _builtin_root():
    """The folder of the built-in configs: the package's own folder (a source checkout, an
    editable or a wheel install), else what ``importlib.resources`` gives (a package that
    is not a plain folder on disk). The same files either way; the first saves importing
    ``importlib.resources`` and its readers (part of every command's start-up)."""
    pkg = importlib.import_module(BUILTIN_PACKAGE)
    where = getattr(pkg, "__file__", None)
    if where:
        root = Path(where).parent
        if root.is_dir():
            return root
    return resources.files(BUILTIN_PACKAGE)


def config_source(ref: str | Path) -> tuple[str, str]:
    """``(text, label)`` of a config: a file that exists, else a built-in of that name.
    The label names the file in messages."""
    p = Path(ref).expanduser()
    if p.is_file():
        try:
            return p.read_text(), str(p)
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{p}: cannot read the config ({exc})") from None
    res = _builtin(str(ref))
    if res is not None:
        return res.read_text(), f"{Path(str(ref)).name.removesuffix('.yaml')}.yaml (built-in)"
    raise ConfigError(f"{ref}: config file not found (built-in configs: "
                      f"{', '.join(builtin_config_names())})")


def load_yaml(ref: str | Path) -> tuple[dict, str]:
    """The mapping a YAML config holds and its label (see :func:`config_source`)."""
    text, label = config_source(ref)
    try:
        raw = parse_yaml(text)
    except YamlSyntaxError as exc:
        where = f" line {exc.line}" if exc.line else ""
        raise ConfigError(f"{label}{where}: not valid YAML ({exc.problem})") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{label}: top level must be a mapping, got {type(raw).__name__}")
    return raw, label


def _validate(model: type[StrictSettings], raw: dict, label: str):
    try:
        return model.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError(_format_errors(label, exc)) from None


def catalog_paths(paths: Sequence[str | Path] = (), env: bool = True) -> list[str]:
    """User catalog files: ``$GNSS_OUTLIERS_CATALOG`` (a path list) first, then ``paths``."""
    out = [p for p in os.environ.get(CATALOG_ENV, "").split(os.pathsep) if p] if env else []
    return [*out, *(str(p) for p in paths)]


def load_catalog(paths: Sequence[str | Path] = (), env: bool = True) -> Catalog:
    """The built-in catalog merged with the user catalogs (:func:`catalog_paths`); a user
    entry with a built-in name replaces it."""
    raw, label = load_yaml(CATALOG_FILE)
    base = _validate(CatalogFile, raw, label)
    datasets = dict(base.datasets)
    sources = {n: "built-in" for n in datasets}
    for path in catalog_paths(paths, env):
        if not Path(path).expanduser().is_file():
            raise ConfigError(f"{path}: catalog file not found")
        raw, label = load_yaml(path)
        user = _validate(CatalogFile, raw, label)
        for name, entry in user.datasets.items():
            if name in datasets:
                log.info("catalog %s: dataset '%s' replaces the one from %s", label, name,
                         sources[name])
            datasets[name] = entry
            sources[name] = label
    return Catalog(datasets, sources)


def load_experiment(ref: str | Path = DEFAULT_CONFIG,
                    catalog: Catalog | None = None) -> ExperimentConfig:
    """Load and validate an experiment config (a path, or a built-in name such as ``demo``);
    dataset names must be in the catalog."""
    raw, label = load_yaml(ref)
    cfg = _validate(ExperimentConfig, raw, label)
    check_datasets(cfg, catalog or load_catalog(), label)
    return cfg


def check_datasets(cfg: ExperimentConfig, catalog: Catalog, label: str = "config") -> None:
    """Every dataset the config names is in the catalog; else a ConfigError naming them."""
    train_sets = (*cfg.stages.train.train_sets, *cfg.stages.evaluate.train_sets)
    named = set(cfg.datasets) | {part for name in train_sets for part in name.split("+")} | set(
        cfg.stages.evaluate.test_sets) | set(cfg.stages.localize.datasets)
    unknown = sorted(n for n in named if n not in catalog.datasets)
    if unknown:
        raise ConfigError(f"{label}: field 'datasets': unknown dataset(s) {unknown}; "
                          f"the catalog has {sorted(catalog.datasets)}")


def resolve_data_dir(cli_value: str | Path | None = None) -> Path:
    """--data-dir, else $GNSS_OUTLIERS_DATA, else the shared data folder beside a source
    checkout, else ./data."""
    if cli_value:
        return Path(cli_value).expanduser()
    env = os.environ.get(DATA_ENV)
    if env:
        return Path(env).expanduser()
    if CHECKOUT_DATA_DIR.is_dir():
        return CHECKOUT_DATA_DIR
    return Path("data")


def resolve_workspace(cli_value: str | Path | None = None,
                      cfg: ExperimentConfig | None = None) -> Path:
    """--workspace, else $GNSS_OUTLIERS_WORKSPACE, else the config's ``workspace``, else
    ./artifacts."""
    for v in (cli_value, os.environ.get(WORKSPACE_ENV), cfg.workspace if cfg else None):
        if v:
            return Path(v).expanduser()
    return Path(DEFAULT_WORKSPACE)


def missing_files(entry: DatasetEntry, data_dir: Path) -> list[Path]:
    out = []
    for rel in entry.files.values():
        for r in ([rel] if isinstance(rel, str) else rel):
            p = data_dir / r
            if not p.is_file():
                out.append(p)
    return out


def config_hash(obj) -> str:
    """Stable short hash of a JSON-able settings object."""
    if isinstance(obj, StrictSettings):
        obj = obj.model_dump(mode="json")
    blob = json.dumps(obj, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]
