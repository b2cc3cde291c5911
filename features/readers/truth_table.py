"""The GROUND_TRUTH table every truth reader returns: range checks on geodetic positions, one
row per time, ECEF in metres, sorted by continuous GPS time."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..columns import Columns
from ..errors import InputFileError
from ..geometry import geodetic_to_ecef
from ..schemas import GROUND_TRUTH

# Plausible receiver heights above the ellipsoid (m): below the Dead Sea shore to well above
# any road or airfield. A value outside is a damaged file, not a place.
HEIGHT_RANGE_M = (-1000.0, 20000.0)


def check_geodetic(path, lat_deg, lon_deg, h_m, line_no) -> None:
    """Raise InputFileError naming the first line whose latitude (deg, [-90, 90]), longitude
    (deg, [-180, 360]) or height (m, ``HEIGHT_RANGE_M``) is non-finite or out of range."""
    lat, lon, h = (np.asarray(v, dtype=np.float64) for v in (lat_deg, lon_deg, h_m))
    with np.errstate(invalid="ignore"):
        bad_ll = ~((np.abs(lat) <= 90.0) & (lon >= -180.0) & (lon <= 360.0))
        bad_h = ~((h >= HEIGHT_RANGE_M[0]) & (h <= HEIGHT_RANGE_M[1]))
    bad = bad_ll | bad_h
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        what = ("latitude/longitude" if bad_ll[k] else "height") + " out of range"
        raise InputFileError(path, f"{what} ({lat[k]!r}, {lon[k]!r}, {h[k]!r})",
                             line=int(np.asarray(line_no)[k]))


def ecef_truth(path, t_gps_s, xyz, line_no, *, as_frame: bool = True):
    """GROUND_TRUTH from times (continuous GPS s) and ECEF positions (N, 3) read from
    ``path`` at ``line_no``; a repeated time is an InputFileError naming its line. A DataFrame,
    or with ``as_frame=False`` :class:`~..columns.Columns` (no pandas)."""
    t = np.asarray(t_gps_s, np.float64)
    xyz = np.asarray(xyz, np.float64)
    gt = Columns({"time_gps_s": t, "x_m": xyz[:, 0], "y_m": xyz[:, 1], "z_m": xyz[:, 2]})
    rep = gt.duplicated(["time_gps_s"])
    if rep.any():
        raise InputFileError(path, "repeated ground-truth time",
                             line=int(np.asarray(line_no)[np.flatnonzero(rep)[0]]))
    gt = GROUND_TRUTH.validate(gt.sorted_by("time_gps_s"), str(Path(path)))
    return gt.frame() if as_frame else gt


def geodetic_truth(path, t_gps_s, lat_deg, lon_deg, h_m, line_no, *, as_frame: bool = True):
    """GROUND_TRUTH from WGS 84 latitude, longitude (deg) and ellipsoidal height (m), range
    checked (:func:`check_geodetic`); ``as_frame`` as in :func:`ecef_truth`."""
    check_geodetic(path, lat_deg, lon_deg, h_m, line_no)
    xyz = geodetic_to_ecef(np.radians(np.asarray(lat_deg, np.float64)),
                           np.radians(np.asarray(lon_deg, np.float64)),
                           np.asarray(h_m, np.float64))
    return ecef_truth(path, t_gps_s, xyz, line_no, as_frame=as_frame)
