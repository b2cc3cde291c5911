"""UrbanNav ground-truth CSV reader (no header: GPS week, TOW s, lat deg, lon deg, h m)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .constants import SECONDS_PER_WEEK
from .errors import InputFileError
from .geometry import geodetic_to_ecef
from .schemas import GROUND_TRUTH


def read_urbannav_gt(path) -> pd.DataFrame:
    """Read an UrbanNav ground-truth CSV into a GROUND_TRUTH table (ECEF, continuous GPS s).

    Raises InputFileError naming the line for a row that does not hold five numbers or whose
    latitude/longitude is out of range, and for an empty file; a repeated time is an error too
    (the table is keyed by time).
    """
    path = Path(path)
    text = path.read_text(encoding="ascii", errors="replace")
    rows = [ln for ln in text.splitlines()]
    data = []
    for i, ln in enumerate(rows):
        if not ln.strip():
            continue
        parts = ln.split(",")
        if len(parts) < 5:
            raise InputFileError(path, f"expected 5 comma-separated values, got {len(parts)}",
                                 line=i + 1)
        try:
            vals = [float(p) for p in parts[:5]]
        except ValueError:
            raise InputFileError(path, "unreadable number", line=i + 1) from None
        if not (-90 <= vals[2] <= 90 and -180 <= vals[3] <= 360) or not np.isfinite(vals).all():
            raise InputFileError(path, "latitude/longitude out of range", line=i + 1)
        data.append(vals)
    if not data:
        raise InputFileError(path, "empty ground-truth file")
    a = np.asarray(data)
    xyz = geodetic_to_ecef(np.radians(a[:, 2]), np.radians(a[:, 3]), a[:, 4])
    df = pd.DataFrame({"time_gps_s": a[:, 0] * SECONDS_PER_WEEK + a[:, 1],
                       "x_m": xyz[:, 0], "y_m": xyz[:, 1], "z_m": xyz[:, 2]})
    if df["time_gps_s"].duplicated().any():
        k = int(np.flatnonzero(df["time_gps_s"].duplicated().to_numpy())[0])
        raise InputFileError(path, "repeated ground-truth time", line=k + 1)
    return GROUND_TRUTH.validate(df.sort_values("time_gps_s").reset_index(drop=True), str(path))
