"""Catalog reader ``rinex``: a RINEX observation file, broadcast navigation files and,
optionally, an UrbanNav ground-truth CSV (UrbanNav Hong Kong TST 2019)."""

from __future__ import annotations

from ..ingest import IngestResult, IngestSettings, ingest_rinex
from .rinex_nav import read_rinex_nav
from .rinex_obs import read_rinex_obs
from .urbannav_gt import read_urbannav_gt


def read(files: dict, options: dict, settings: IngestSettings) -> IngestResult:
    """Catalog reader ``rinex``."""
    raw = read_rinex_obs(files["obs"], settings.constellations)
    nav = read_rinex_nav(files["nav"])
    gt = read_urbannav_gt(files["ground_truth"]) if "ground_truth" in files else None
    return ingest_rinex(raw, nav, gt, None, settings)
