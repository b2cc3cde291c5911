"""YAML configs validated on load: the dataset catalog and experiment configs.

Every model forbids unknown keys, so a typo is an error naming the file and the field
(``configs/demo.yaml: field 'stages.train.modles': extra inputs are not permitted``).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from gnss_outliers.estimation import registry

REPO_ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = REPO_ROOT / "configs"
DATA_ENV = "GNSS_OUTLIERS_DATA"
DEFAULT_DATA_DIR = REPO_ROOT.parent / "shared" / "data"

CONSTELLATIONS = ("G", "R", "E", "C", "J")
#: the localizer's names (variants, kernels, online solvers) come from its light registry
VARIANT_KERNELS = registry.KERNELS
VARIANT_EFFICIENCIES = registry.EFFICIENCIES
ONE_SIDED_KERNEL = registry.ONE_SIDED_KERNEL
ONE_SIDED_EFFICIENCIES = registry.ONE_SIDED_EFFICIENCIES
ONE_SIDED_VARIANTS = registry.ONE_SIDED_VARIANTS
VARIANTS = registry.VARIANT_NAMES
MODEL_KINDS = ("cn0_threshold", "elevation_threshold", "svm", "svm_balanced", "xgboost",
               "lstm", "te_lstm")
STRATEGIES = ("exclude", "inflate", "correct", "prior")
ONLINE_SOLVERS = registry.SOLVER_NAMES


class ConfigError(ValueError):
    """A config file that does not parse or validate; the message names file and field."""


def _only_known(values, known, what: str):
    """Pydantic validator body: refuse names not in ``known``, listing the valid ones."""
    vals = (values,) if isinstance(values, str) else values
    bad = [v for v in vals if v not in known]
    if bad:
        raise ValueError(f"unknown {what} {bad}; known: {list(known)}")
    return values


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# --------------------------------------------------------------------------- catalog

class DatasetEntry(_Strict):
    """One dataset of the catalog: how to read it and what it holds."""

    reader: Literal["rinex", "librsf", "smartloc_raw", "synthetic"]
    description: str = ""
    source: str = Field("", description="where the files come from, shown when missing")
    files: dict[str, str | list[str]] = Field(default_factory=dict,
                                              description="role -> path(s) under the data dir")
    optional_files: tuple[str, ...] = ()
    constellations: tuple[str, ...] = ("G",)
    t0_gps_s: float | None = Field(None, description="GPS time of relative t = 0 (libRSF)")
    time_span_gps_s: tuple[float, float] | None = None
    sequences: dict[str, tuple[float, float]] = Field(
        default_factory=dict, description="named windows, seconds from the first epoch")
    label_threshold_m: float | None = None
    synthetic: dict = Field(default_factory=dict, description="SyntheticSettings overrides")

    @field_validator("constellations")
    @classmethod
    def _known_constellations(cls, v):
        return _only_known(v, CONSTELLATIONS, "constellation(s)")

    @field_validator("sequences")
    @classmethod
    def _ordered(cls, v):
        for name, (a, b) in v.items():
            if not b > a:
                raise ValueError(f"sequence '{name}' ends ({b}) before it starts ({a})")
        return v

    @model_validator(mode="after")
    def _files_for_reader(self):
        need = {"rinex": ("obs", "nav"), "librsf": ("input",), "smartloc_raw": ("raw",),
                "synthetic": ()}[self.reader]
        missing = [r for r in need if r not in self.files]
        if missing:
            raise ValueError(f"reader '{self.reader}' needs file role(s) {missing}")
        if self.reader == "librsf" and self.t0_gps_s is None:
            raise ValueError("reader 'librsf' needs t0_gps_s (GPS time of t = 0)")
        return self


class Catalog(_Strict):
    datasets: dict[str, DatasetEntry]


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
    split: tuple[float, float, float] = (0.7, 0.15, 0.15)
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


class EvaluateStage(_Strict):
    train_sets: tuple[str, ...] = Field((), description="dataset names; 'a+b' trains on both")
    test_sets: tuple[str, ...] = ()
    models: tuple[str, ...] = Field((), description="models to evaluate; empty: stages.train.models"
                                    " (both threshold baselines are always added)")
    importance_repeats: int = Field(5, ge=1, le=100)
    importance_rows: int = Field(20000, ge=100)
    scatter_points: int = Field(3000, ge=100, description="points per predicted-vs-true panel")

    @field_validator("models")
    @classmethod
    def _known_models(cls, v):
        return _only_known(v, MODEL_KINDS, "model(s)")


class LocalizeStage(_Strict):
    datasets: tuple[str, ...] = ()
    variants: tuple[str, ...] = ("gaussian", "cauchy_95")
    strategies: tuple[str, ...] = ()
    strategy_base: str = "cauchy_95"
    prior_base: str = Field("mhgmm_mpma", description="base variant of the 'prior' strategy")
    online: bool = True
    batch: bool = Field(False, description="with online: also run batch (summary gets both)")
    odometry: bool = True
    localizer: dict[str, float | int | bool | str] = Field(
        default_factory=dict, description="LocalizerSettings overrides, e.g. fixed_lag_s")

    @field_validator("variants", "strategy_base", "prior_base")
    @classmethod
    def _known_variants(cls, v):
        vals = (v,) if isinstance(v, str) else v
        bad = [x for x in vals if x not in VARIANTS]
        if bad:
            raise ValueError(f"unknown variant(s) {bad}; known: gaussian, "
                             f"<kernel>_<eff> for kernels {list(VARIANT_KERNELS)} and "
                             f"efficiencies {list(VARIANT_EFFICIENCIES)}, "
                             f"{', '.join(ONE_SIDED_VARIANTS)}, "
                             f"{', '.join(registry.MIXTURE_VARIANTS)}")
        return v

    @field_validator("strategies")
    @classmethod
    def _known_strategies(cls, v):
        return _only_known(v, STRATEGIES, "strategy(ies)")

    @field_validator("localizer")
    @classmethod
    def _known_online_solver(cls, v):
        if "online_solver" in v:
            _only_known((v["online_solver"],), ONLINE_SOLVERS, "online solver")
        return v


class Stages(_Strict):
    ingest: IngestSettings = IngestSettings()
    reference: ReferenceStage = ReferenceStage()
    labels: LabelStage = LabelStage()
    windows: WindowSettings = WindowSettings()
    train: TrainStage = TrainStage()
    evaluate: EvaluateStage = EvaluateStage()
    localize: LocalizeStage = LocalizeStage()


class Tracking(_Strict):
    uri: str | None = Field(None, description="MLflow tracking URI; default sqlite under artifacts")
    experiment: str | None = None
    registered_model_prefix: str = "gnss-outliers"


class Promotion(_Strict):
    metric: str = "nlos_f1_ood"
    higher_is_better: bool = True
    min_improvement: float = 0.0
    alias: str = "champion"


class Parallel(_Strict):
    backend: Literal["sequential", "processes", "threads", "dask", "ray"] = "processes"
    n_jobs: int = Field(2, ge=1, le=256)


class ExperimentConfig(_Strict):
    """An experiment: which datasets, which stages with which settings, where results go."""

    experiment: str = Field(pattern=r"^[A-Za-z0-9_.-]+$")
    description: str = ""
    datasets: tuple[str, ...]
    artifacts_dir: str = "artifacts"
    seed: int = 0
    stages: Stages = Stages()
    tracking: Tracking = Tracking()
    promotion: Promotion = Promotion()
    parallel: Parallel = Parallel()
    lock_timeout_s: float = Field(0.0, ge=0)


# --------------------------------------------------------------------------- loading

def _format_errors(path: Path, exc: ValidationError) -> str:
    lines = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"]) or "<top level>"
        lines.append(f"{path}: field '{loc}': {err['msg']}")
    return "\n".join(lines)


def load_yaml(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark else ""
        raise ConfigError(f"{path}{where}: not valid YAML ({getattr(exc, 'problem', exc)})") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: top level must be a mapping, got {type(raw).__name__}")
    return raw


def _validate(model: type[BaseModel], raw: dict, path: Path):
    try:
        return model.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError(_format_errors(path, exc)) from None


def load_catalog(path: str | Path | None = None) -> Catalog:
    path = Path(path) if path else CONFIG_DIR / "datasets.yaml"
    return _validate(Catalog, load_yaml(path), path)


def load_experiment(path: str | Path, catalog: Catalog | None = None) -> ExperimentConfig:
    """Load and validate an experiment config; dataset names must be in the catalog."""
    path = Path(path)
    cfg = _validate(ExperimentConfig, load_yaml(path), path)
    catalog = catalog or load_catalog()
    train_sets = (*cfg.stages.train.train_sets, *cfg.stages.evaluate.train_sets)
    named = set(cfg.datasets) | {part for name in train_sets for part in name.split("+")} | set(
        cfg.stages.evaluate.test_sets) | set(cfg.stages.localize.datasets)
    unknown = sorted(n for n in named if n not in catalog.datasets)
    if unknown:
        raise ConfigError(f"{path}: field 'datasets': unknown dataset(s) {unknown}; "
                          f"the catalog has {sorted(catalog.datasets)}")
    return cfg


def resolve_data_dir(cli_value: str | None = None) -> Path:
    """--data-dir, else $GNSS_OUTLIERS_DATA, else the default beside the repository."""
    if cli_value:
        return Path(cli_value).expanduser()
    env = os.environ.get(DATA_ENV)
    if env:
        return Path(env).expanduser()
    return DEFAULT_DATA_DIR


def missing_files(entry: DatasetEntry, data_dir: Path) -> list[Path]:
    out = []
    for role, rel in entry.files.items():
        if role in entry.optional_files:
            continue
        for r in ([rel] if isinstance(rel, str) else rel):
            p = data_dir / r
            if not p.is_file():
                out.append(p)
    return out


def config_hash(obj) -> str:
    """Stable short hash of a JSON-able settings object."""
    if isinstance(obj, BaseModel):
        obj = obj.model_dump(mode="json")
    blob = json.dumps(obj, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]
