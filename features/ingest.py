"""What every catalog reader returns (:class:`IngestResult`), its settings, and the shared last
steps: RINEX preprocessing and the per-epoch WLS with its summary against the truth.

A table here is a pandas DataFrame or, on the RINEX path (which imports no pandas), a
:class:`~.columns.Columns`; ``Columns.of`` / ``Columns.frame`` turn one into the other."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from .columns import Columns
from .preprocess import PreprocessSettings, preprocess_rinex
from .readers.rinex_nav import NavData
from .readers.rinex_obs import RinexObs
from .wls import WlsSettings, solve_wls, wls_summary

if TYPE_CHECKING:  # the annotations only: this module imports no pandas
    import pandas as pd


@dataclass
class IngestSettings:
    """Settings of the ingest stage (preprocessing and WLS)."""

    preprocess: PreprocessSettings = field(default_factory=PreprocessSettings)
    wls: WlsSettings = field(default_factory=WlsSettings)

    @property
    def constellations(self) -> tuple | None:
        return self.preprocess.constellations


@dataclass
class IngestResult:
    """Tables of one ingested sequence (DataFrames, or Columns from the RINEX path: see the
    module docstring). ``observations`` carry residual_ls_m and rss_ls_m."""

    observations: pd.DataFrame | Columns
    ground_truth: pd.DataFrame | Columns | None
    odometry: pd.DataFrame | Columns | None
    wls: pd.DataFrame | Columns
    report: dict

    def frames(self) -> IngestResult:
        """The same result with every table a DataFrame (imports pandas)."""
        f = lambda t: t.frame() if isinstance(t, Columns) else t  # noqa: E731
        return IngestResult(f(self.observations), f(self.ground_truth), f(self.odometry),
                            f(self.wls), self.report)


def finish_ingest(observations, ground_truth, odometry, settings: IngestSettings, report: dict,
                  x0=None) -> IngestResult:
    """Per-epoch WLS over ready observations; the report gains the epoch counts and, with
    ground truth, ``wls_summary`` (availability and 2-D error over the truth's epochs)."""
    wls, obs = solve_wls(observations, settings.wls, x0)
    report = {**report, "observations": len(obs), "epochs": len(wls),
              "wls_ok_epochs": int(wls["ok"].sum())}
    if ground_truth is not None:
        report["wls_summary"] = wls_summary(wls, ground_truth)
    return IngestResult(obs, ground_truth, odometry, wls, report)


def ingest_rinex(raw: RinexObs, nav: NavData, ground_truth, odometry, settings: IngestSettings,
                 report: dict | None = None) -> IngestResult:
    """Parsed RINEX observations + navigation -> satellite states, corrections, masks
    (``preprocess_rinex``), then :func:`finish_ingest`: observations and WLS as Columns."""
    obs, prep_report = preprocess_rinex(raw, nav, settings.preprocess, settings.wls)
    report = {**(report or {}), "reader": raw.report, "nav": nav.report,
              "preprocess": prep_report, "raw_observations": len(raw.data)}
    return finish_ingest(obs, ground_truth, odometry, settings, report,
                         raw.header.get("approx_xyz"))
