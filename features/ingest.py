"""What every catalog reader returns (:class:`IngestResult`), its settings, and the shared last
steps: RINEX preprocessing and the per-epoch WLS with its summary against the truth."""

from __future__ import annotations

from dataclasses import dataclass, field

import pandas as pd

from .preprocess import PreprocessSettings, preprocess_rinex
from .readers.rinex_nav import NavData
from .readers.rinex_obs import RinexObs
from .wls import WlsSettings, solve_wls, wls_summary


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
    """Tables of one ingested sequence. ``observations`` carry residual_ls_m and rss_ls_m."""

    observations: pd.DataFrame
    ground_truth: pd.DataFrame | None
    odometry: pd.DataFrame | None
    wls: pd.DataFrame
    report: dict


def finish_ingest(observations: pd.DataFrame, ground_truth: pd.DataFrame | None,
                  odometry: pd.DataFrame | None, settings: IngestSettings, report: dict,
                  x0=None) -> IngestResult:
    """Per-epoch WLS over ready observations; the report gains the epoch counts and, with
    ground truth, ``wls_summary`` (availability and 2-D error over the truth's epochs)."""
    wls, obs = solve_wls(observations, settings.wls, x0)
    report = {**report, "observations": len(obs), "epochs": int(wls.shape[0]),
              "wls_ok_epochs": int(wls["ok"].sum())}
    if ground_truth is not None:
        report["wls_summary"] = wls_summary(wls, ground_truth)
    return IngestResult(obs, ground_truth, odometry, wls, report)


def ingest_rinex(raw: RinexObs, nav: NavData, ground_truth: pd.DataFrame | None,
                 odometry: pd.DataFrame | None, settings: IngestSettings,
                 report: dict | None = None) -> IngestResult:
    """Parsed RINEX observations + navigation -> satellite states, corrections, masks
    (``preprocess_rinex``), then :func:`finish_ingest`."""
    obs, prep_report = preprocess_rinex(raw, nav, settings.preprocess, settings.wls)
    report = {**(report or {}), "reader": raw.report, "nav": nav.report,
              "preprocess": prep_report, "raw_observations": len(raw.table)}
    return finish_ingest(obs, ground_truth, odometry, settings, report,
                         raw.header.get("approx_xyz"))
