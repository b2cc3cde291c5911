"""What every pipeline function needs, in one object: the experiment config, the dataset
catalog, the data directory and the workspace root.

Pipeline functions take a :class:`PipelineContext` (never a config path to re-read), so a
config changed in memory is the one used, in this process and in every worker.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

from gnss_outliers.features.lazy import lazy_module

from .config import (DEFAULT_CONFIG, Catalog, ExperimentConfig, check_datasets, config_source,
                     load_catalog, load_experiment, resolve_data_dir, resolve_workspace)

# loaded where a command tracks runs (subprocess, shutil): no part of an ``ingest``
tracking = lazy_module("gnss_outliers.pipelines.tracking")


@dataclass(frozen=True)
class PipelineContext:
    config: ExperimentConfig
    catalog: Catalog
    data_dir: Path
    workspace: Path
    #: where the config came from, for messages ("demo.yaml (built-in)", a path, "in memory")
    config_label: str = "config (in memory)"

    @property
    def experiment_dir(self) -> Path:
        """``<workspace>/<experiment>``: where this experiment's outputs go."""
        return self.workspace / self.config.experiment

    def tracking_uri(self) -> str:
        """The MLflow store: the config's URI, else $MLFLOW_TRACKING_URI, else SQLite in the
        workspace."""
        return tracking.tracking_uri(self.config.tracking.uri, self.workspace)

    @property
    def mlflow_experiment(self) -> str:
        return self.config.tracking.experiment or self.config.experiment

    def with_config(self, config: ExperimentConfig) -> PipelineContext:
        """The same catalog, data and workspace with another config (checked against the
        catalog)."""
        check_datasets(config, self.catalog)
        return replace(self, config=config)


def make_context(config: ExperimentConfig | str | Path | None = None, *,
                 catalogs: Sequence[str | Path] = (), catalog: Catalog | None = None,
                 data_dir: str | Path | None = None,
                 workspace: str | Path | None = None) -> PipelineContext:
    """A context from a config object or reference (a path or a built-in name such as
    ``demo``; default: the built-in ``default``), user catalog files (merged over the
    built-in catalog and ``$GNSS_OUTLIERS_CATALOG``), and the data and workspace folders
    (each resolved as its ``resolve_*`` function says)."""
    catalog = catalog or load_catalog(catalogs)
    if isinstance(config, ExperimentConfig):
        check_datasets(config, catalog)
        cfg, label = config, "config (in memory)"
    else:
        ref = config if config is not None else DEFAULT_CONFIG
        cfg, label = load_experiment(ref, catalog), config_source(ref)[1]
    return PipelineContext(cfg, catalog, resolve_data_dir(data_dir),
                           resolve_workspace(workspace, cfg), label)
