"""Ground truth of a drive from a delimited text file, in the layouts users bring.

- **No header**: UrbanNav's five columns ``GPS week, TOW s, lat deg, lon deg, h m``
  (:func:`features.readers.urbannav_gt.read_urbannav_gt`).
- **A header line naming the columns** (comma, semicolon, tab or space separated; names are
  matched without regard to case, spaces, dashes or underscores):

  - time: ``time_gps_s`` (continuous GPS seconds), or a GPS week (``week``, ``gps_week``)
    with a time of week (``tow``, ``tow_s``, ``gps_tow_s``, ``seconds_of_week``), or
    ``millis_since_gps_epoch`` (the GSDC truth files);
  - position: geodetic ``lat``/``latitude``/``lat_deg``, ``lon``/``longitude``/``lon_deg``
    and ``height``/``h``/``height_m``/``h_ell``/``alt`` (WGS 84 ellipsoidal height, metres),
    or ECEF ``x``/``x_m``/``ecef_x`` (and ``y``, ``z``) in metres.

Every row must hold a finite number in every used column; otherwise InputFileError names the
file, the line and the column. A repeated time is refused too (the table is keyed by time).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..constants import SECONDS_PER_WEEK
from ..errors import InputFileError
from ..lazy import lazy_module
from .truth_table import ecef_truth, geodetic_truth
from .urbannav_gt import read_urbannav_gt

# the header's separator (csv.Sniffer): no part of reading the UrbanNav layout
csv = lazy_module("csv")

ALIASES = {
    "time_gps_s": ("timegpss", "timegps", "gpstime"),
    "week": ("week", "gpsweek", "weeknumber"),
    "tow": ("tow", "tows", "gpstows", "gpstow", "secondsofweek", "timeofweek"),
    "millis": ("millissincegpsepoch",),
    "lat": ("lat", "latitude", "latdeg", "latitudedeg"),
    "lon": ("lon", "longitude", "londeg", "longitudedeg", "lng", "lngdeg"),
    "height": ("height", "h", "heightm", "hell", "heightaboveellipsoid", "alt", "altitude",
               "ellipsoidheight", "heightabovewgs84ellipsoidm"),
    "x": ("x", "xm", "ecefx", "ecefxm"),
    "y": ("y", "ym", "ecefy", "ecefym"),
    "z": ("z", "zm", "ecefz", "ecefzm"),
}


def _norm(name: str) -> str:
    return re.sub(r"[\s_\-\[\]()]", "", name.strip().lower())


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def read_ground_truth_csv(path, *, as_frame: bool = True):
    """A GROUND_TRUTH table (ECEF, continuous GPS s) from either layout (module docstring): a
    DataFrame, or with ``as_frame=False`` Columns (``truth_table.ecef_truth``)."""
    path = Path(path)
    text = path.read_text(encoding="utf-8", errors="replace")
    lines = [(i + 1, ln) for i, ln in enumerate(text.splitlines()) if ln.strip()]
    if not lines:
        raise InputFileError(path, "empty ground-truth file")
    first = lines[0][1]
    if all(_is_number(p) for p in re.split(r"[,;\s]+", first.strip())):
        return read_urbannav_gt(path, as_frame=as_frame)
    try:
        delim = csv.Sniffer().sniff(first, delimiters=",;\t ").delimiter
    except csv.Error:
        raise InputFileError(path, "cannot tell the column separator of the header line",
                             line=lines[0][0]) from None
    header = [h for h in (first.split() if delim == " " else first.split(delim))]
    found = {}
    for j, h in enumerate(header):
        key = _norm(h)
        for role, names in ALIASES.items():
            if key in names and role not in found:
                found[role] = j
    if "time_gps_s" in found:
        time_cols = ["time_gps_s"]
    elif "week" in found and "tow" in found:
        time_cols = ["week", "tow"]
    elif "millis" in found:
        time_cols = ["millis"]
    else:
        raise InputFileError(path, "no time column: need time_gps_s, week + tow, or "
                             f"millis_since_gps_epoch (header: {header})", line=lines[0][0])
    if all(r in found for r in ("lat", "lon", "height")):
        pos_cols = ["lat", "lon", "height"]
    elif all(r in found for r in ("x", "y", "z")):
        pos_cols = ["x", "y", "z"]
    else:
        raise InputFileError(path, "no position columns: need lat, lon, height (WGS 84) or "
                             f"x, y, z (ECEF m) (header: {header})", line=lines[0][0])
    use = time_cols + pos_cols
    rows, line_no = [], []
    for n, ln in lines[1:]:
        parts = ln.split() if delim == " " else ln.split(delim)
        if len(parts) < len(header):
            raise InputFileError(path, f"expected {len(header)} values, got {len(parts)}",
                                 line=n)
        vals = []
        for role in use:
            try:
                v = float(parts[found[role]])
            except ValueError:
                raise InputFileError(path, "unreadable number", line=n,
                                     field=header[found[role]]) from None
            if not np.isfinite(v):
                raise InputFileError(path, "non-finite number", line=n,
                                     field=header[found[role]])
            vals.append(v)
        rows.append(vals)
        line_no.append(n)
    if not rows:
        raise InputFileError(path, "a header but no ground-truth rows")
    a = np.asarray(rows)
    line_no = np.asarray(line_no)
    if time_cols == ["week", "tow"]:
        t = a[:, 0] * SECONDS_PER_WEEK + a[:, 1]
    elif time_cols == ["millis"]:
        t = a[:, 0] / 1e3
    else:
        t = a[:, 0]
    p = a[:, len(time_cols):]
    if pos_cols[0] == "lat":
        return geodetic_truth(path, t, p[:, 0], p[:, 1], p[:, 2], line_no, as_frame=as_frame)
    r = np.linalg.norm(p, axis=1)
    bad = ~((r > 6.2e6) & (r < 6.5e6))
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InputFileError(path, f"ECEF position {r[k]:.0f} m from the Earth's centre is "
                             "not on the ground", line=int(line_no[k]))
    return ecef_truth(path, t, p, line_no, as_frame=as_frame)
