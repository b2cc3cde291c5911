"""Catalog reader ``synthetic``: a generated urban drive (no files), with its exact truth."""

from __future__ import annotations

from ..ingest import IngestResult, IngestSettings, finish_ingest
from ..synthetic.drive import drive_statistics, generate_drive, settings_for


def read(files: dict, options: dict, settings: IngestSettings) -> IngestResult:
    """Catalog reader ``synthetic``: the drive of ``preset`` with the ``settings`` overrides."""
    drive = generate_drive(settings_for(options["preset"], **options["settings"]))
    report = {"synthetic": drive.report, "drive_statistics": drive_statistics(drive.observations)}
    return finish_ingest(drive.observations, drive.ground_truth, drive.odometry, settings, report)
