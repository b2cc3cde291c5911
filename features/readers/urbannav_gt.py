"""UrbanNav ground truth: the 2019 CSV (no header: GPS week, TOW s, lat deg, lon deg, h m) and
the 2021 NovAtel SPAN-CPT text files (``UTCTime Week GPSTime Latitude Longitude H-Ell ...``,
latitude and longitude as signed degrees, minutes, seconds)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..constants import SECONDS_PER_WEEK
from ..errors import InputFileError
from .text_table import headerless_numbers
from .truth_table import geodetic_truth


def read_urbannav_gt(path, *, as_frame: bool = True):
    """Read an UrbanNav ground-truth CSV into a GROUND_TRUTH table (ECEF, continuous GPS s):
    a DataFrame, or with ``as_frame=False`` Columns (``truth_table.ecef_truth``).

    Raises InputFileError naming the line for a row that does not hold exactly five finite
    numbers (an integer GPS week first), whose latitude/longitude/height is out of range
    (``truth_table.check_geodetic``), for a repeated time (the table is keyed by time) and for an empty
    file.
    """
    path = Path(path)
    a, line_no = headerless_numbers(path, 5, empty="empty ground-truth file")
    bad = (a[:, 0] != np.round(a[:, 0])) | (a[:, 0] < 0) | (a[:, 0] >= 1e5) | (a[:, 1] < 0) \
        | (a[:, 1] >= 604800)
    if bad.any():
        raise InputFileError(path, "GPS week/time of week out of range",
                             line=int(line_no[np.argmax(bad)]))
    return geodetic_truth(path, a[:, 0] * SECONDS_PER_WEEK + a[:, 1], a[:, 2], a[:, 3], a[:, 4],
                          line_no, as_frame=as_frame)


def _dms(d: str, m: str, s: str) -> float:
    """Signed degrees, minutes, seconds -> degrees (the sign is that of the degrees, which
    may be '-0')."""
    v = abs(float(d)) + float(m) / 60.0 + float(s) / 3600.0
    return -v if d.strip().startswith("-") else v


def read_urbannav_span(path):
    """Read an UrbanNav 2021 SPAN truth file into a GROUND_TRUTH table (ECEF, continuous GPS s).

    Lines before the first data row that do not start with a number are header lines; after
    it, every non-blank line must hold at least ten values (UTC s, week, TOW, latitude D M S,
    longitude D M S, ellipsoidal height, ...), else InputFileError names it; so do values out
    of range (``truth_table.check_geodetic``) and a repeated time.
    """
    path = Path(path)
    text = path.read_text(encoding="ascii", errors="replace")
    data, line_no = [], []
    for i, ln in enumerate(text.splitlines()):
        parts = ln.split()
        if not parts:
            continue
        try:
            float(parts[0])
        except ValueError:
            if not data:
                continue                    # header line
            raise InputFileError(path, "unreadable line after the data began", line=i + 1) \
                from None
        if len(parts) < 10:
            raise InputFileError(path, f"expected at least 10 values, got {len(parts)}",
                                 line=i + 1)
        try:
            week, tow = float(parts[1]), float(parts[2])
            vals = (week, tow, _dms(*parts[3:6]), _dms(*parts[6:9]), float(parts[9]))
        except ValueError:
            raise InputFileError(path, "unreadable number", line=i + 1) from None
        if not np.isfinite(vals).all():
            raise InputFileError(path, "non-finite number", line=i + 1)
        if week != round(week) or not 0 <= week < 1e5 or not 0 <= tow < SECONDS_PER_WEEK:
            raise InputFileError(path, "GPS week/time of week out of range", line=i + 1)
        data.append(vals)
        line_no.append(i + 1)
    if not data:
        raise InputFileError(path, "no ground-truth rows")
    a = np.asarray(data)
    return geodetic_truth(path, a[:, 0] * SECONDS_PER_WEEK + a[:, 1], a[:, 2], a[:, 3], a[:, 4],
                          line_no)
