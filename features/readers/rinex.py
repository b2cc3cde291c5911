"""Catalog reader ``rinex``: a RINEX observation file, broadcast navigation files and,
optionally, a ground-truth file (UrbanNav's headerless CSV, or any CSV naming its time and
position columns: ``truth_csv.py``)."""

from __future__ import annotations

from ..ingest import IngestResult, IngestSettings, ingest_rinex
from .rinex_nav import read_rinex_nav
from .rinex_obs import read_rinex_obs
from .truth_csv import read_ground_truth_csv


def read(files: dict, options: dict, settings: IngestSettings) -> IngestResult:
    """Catalog reader ``rinex``."""
    raw = read_rinex_obs(files["obs"], settings.constellations)
    nav = read_rinex_nav(files["nav"])
    gt = (read_ground_truth_csv(files["ground_truth"], as_frame=False)
          if "ground_truth" in files else None)
    return ingest_rinex(raw, nav, gt, None, settings)
