"""Ingest stage: raw dataset files -> observations, ground truth, odometry, WLS and a report."""

from __future__ import annotations

from dataclasses import dataclass, field

import pandas as pd

from .librsf import read_librsf_gt, read_librsf_input
from .preprocess import PreprocessSettings, preprocess_rinex
from .rinex_nav import read_rinex_nav
from .rinex_obs import read_rinex_obs
from .smartloc_raw import join_smartloc_labels, read_smartloc_raw
from .urbannav_gt import read_urbannav_gt
from .wls import WlsSettings, solve_wls, wls_summary


@dataclass
class IngestSettings:
    """Settings of the ingest stage (preprocessing and WLS)."""

    preprocess: PreprocessSettings = field(default_factory=PreprocessSettings)
    wls: WlsSettings = field(default_factory=WlsSettings)


@dataclass
class IngestResult:
    """Tables of one ingested sequence. ``observations`` carry residual_ls_m and rss_ls_m."""

    observations: pd.DataFrame
    ground_truth: pd.DataFrame | None
    odometry: pd.DataFrame | None
    wls: pd.DataFrame
    report: dict


def ingest_rinex(obs_path, nav_paths, gt_path=None, constellations=None,
                 settings: IngestSettings | None = None) -> IngestResult:
    """RINEX observation + navigation files (+ UrbanNav ground truth) -> IngestResult."""
    settings = settings or IngestSettings()
    raw = read_rinex_obs(obs_path, constellations)
    nav = read_rinex_nav(nav_paths)
    pre = settings.preprocess
    if constellations is not None:
        pre = PreprocessSettings(**{**pre.__dict__, "constellations": tuple(constellations)})
    obs, prep_report = preprocess_rinex(raw, nav, pre, settings.wls)
    wls, obs = solve_wls(obs, settings.wls, raw.header.get("approx_xyz"))
    gt = read_urbannav_gt(gt_path) if gt_path is not None else None
    report = {"reader": raw.report, "nav": nav.report, "preprocess": prep_report,
              "raw_observations": len(raw.table), "observations": len(obs),
              "epochs": int(wls.shape[0]), "wls_ok_epochs": int(wls["ok"].sum())}
    if gt is not None:
        report["wls_summary"] = wls_summary(wls, gt)
    return IngestResult(obs, gt, None, wls, report)


def ingest_librsf(input_path, gt_path, t0_gps_s: float, raw_path=None,
                  settings: IngestSettings | None = None,
                  label_offset_s: float | None = None) -> IngestResult:
    """libRSF input + GT (+ smartLoc raw CSV for NLOS labels) -> IngestResult.

    With ``raw_path`` the raw file's labels are joined (``nlos``: 1/0, -1 unknown); the time
    offset found by pseudorange matching goes to ``report['label_time_offset_s']``.
    """
    settings = settings or IngestSettings()
    obs, odo = read_librsf_input(input_path, t0_gps_s, wls_settings=settings.wls)
    report = {"reader": dict(obs.attrs.get("report", {}))}
    if raw_path is not None:
        raw, _ = read_smartloc_raw(raw_path)
        obs = join_smartloc_labels(obs, raw, t0_gps_s, label_offset_s)
        report["label_time_offset_s"] = obs.attrs["label_time_offset_s"]
        report["labelled"] = int((obs["nlos"] >= 0).sum())
    wls, obs = solve_wls(obs, settings.wls)
    gt = read_librsf_gt(gt_path, t0_gps_s) if gt_path is not None else None
    report.update({"observations": len(obs), "epochs": int(wls.shape[0]),
                   "wls_ok_epochs": int(wls["ok"].sum())})
    if gt is not None:
        report["wls_summary"] = wls_summary(wls, gt)
    return IngestResult(obs, gt, odo, wls, report)
