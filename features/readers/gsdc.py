"""Google Smartphone Decimeter Challenge 2021 truth files, and the catalog reader ``gsdc``
(a phone's RINEX observations + GPS broadcast navigation + the GSDC truth).

- ``ground_truth.csv``: header line; ``millisSinceGpsEpoch`` (GPS ms), ``latDeg``,
  ``lngDeg``, ``heightAboveWgs84EllipsoidM`` per epoch;
- ``SPAN_*_10Hz.csv``: the NovAtel SPAN trajectory the truth comes from, NMEA GGA fields
  without the sentence tag and hemisphere letters: UTC ``hhmmss.ss``, latitude ``ddmm.mmmm``,
  longitude ``dddmm.mmmm``, quality, satellites, HDOP, altitude above the geoid, geoid
  separation, age, station. The hemispheres are taken from the truth's signs; the day from
  the truth's first epoch (UTC = GPS - leap seconds).

On the Pixel 5 drive of 2021-04-28 the truth's horizontal track equals SPAN to 1.5 cm, but
its height is SPAN's ellipsoidal height (altitude + geoid separation) plus a constant
63.18 m (std 3 mm); the phone's own pseudoranges put the antenna near SPAN's height
(docs/datasets.md). With the ``span`` file and ``truth_height: span`` the truth's heights
are replaced by SPAN's; ``report['truth_check']`` always gives the difference.

Error policy: a line with more or fewer fields than its header (GSDC) or than ten (SPAN),
an unreadable or non-finite number, a missing column, values out of range or a repeated
time raise ``InputFileError`` naming the file and line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputFileError
from ..geometry import ecef_to_geodetic, geodetic_to_ecef
from ..ingest import IngestResult, IngestSettings, ingest_rinex
from ..schemas import GROUND_TRUTH
from ..timescales import gps_minus_utc_s
from .rinex_nav import read_rinex_nav
from .rinex_obs import read_rinex_obs
from .text_table import column_index, delimited_rows, headerless_numbers, numeric_column
from .truth_table import geodetic_truth

SIGNAL_CODES = {"L1": {"G": ("C1C",)}, "L5": {"G": ("C5X", "C5Q", "C5I")}}
_SPAN_FIELDS = 10


def read_gsdc_truth(path) -> pd.DataFrame:
    """GSDC ``ground_truth.csv`` -> GROUND_TRUTH (ECEF, continuous GPS s)."""
    path = Path(path)
    header, line_no, df = delimited_rows(path, ",")
    cols = {k: column_index(header, k, path) for k in
            ("millisSinceGpsEpoch", "latDeg", "lngDeg", "heightAboveWgs84EllipsoidM")}
    vals = {k: numeric_column(df, c, k, line_no, path) for k, c in cols.items()}
    t = np.round(vals["millisSinceGpsEpoch"] / 1e3, 3)
    if (t < 0).any():
        k = int(np.flatnonzero(t < 0)[0])
        raise InputFileError(path, "negative time", line=int(line_no[k]),
                             field="millisSinceGpsEpoch")
    return geodetic_truth(path, t, vals["latDeg"], vals["lngDeg"],
                          vals["heightAboveWgs84EllipsoidM"], line_no)


def _degrees_minutes(v: np.ndarray) -> np.ndarray:
    deg = np.floor(v / 100.0)
    return deg + (v - 100.0 * deg) / 60.0


def read_span_gga(path, like: pd.DataFrame) -> pd.DataFrame:
    """SPAN GGA-like file -> GROUND_TRUTH with ellipsoidal heights (altitude + geoid
    separation). ``like``: a GROUND_TRUTH table of the same drive, for the UTC day and the
    hemispheres the file leaves out."""
    path = Path(path)
    a, line_no = headerless_numbers(path, _SPAN_FIELDS, columns=(0, 1, 2, 6, 7),
                                    empty="no SPAN rows")
    bad = (a[:, 0] < 0) | (a[:, 0] >= 240000.0)
    if bad.any():
        raise InputFileError(path, "time of day or value out of range",
                             line=int(line_no[np.argmax(bad)]))
    hh, rest = np.divmod(a[:, 0], 10000.0)
    mm, ss = np.divmod(rest, 100.0)
    tod = hh * 3600.0 + mm * 60.0 + ss
    tod += 86400.0 * np.concatenate([[0], np.cumsum(np.diff(tod) < -43200.0)])  # midnight
    t0 = float(like["time_gps_s"].iloc[0])
    leap = float(gps_minus_utc_s(t0))
    day = np.floor((t0 - leap) / 86400.0) * 86400.0
    lat0, lon0, _ = ecef_to_geodetic(like[["x_m", "y_m", "z_m"]].to_numpy()[0])
    lat = np.sign(lat0) * _degrees_minutes(a[:, 1])
    lon = np.sign(lon0) * _degrees_minutes(a[:, 2])
    h = a[:, 3] + a[:, 4]
    return geodetic_truth(path, np.round(day + tod + leap, 3), lat, lon, h, line_no)


def height_check(truth: pd.DataFrame, span: pd.DataFrame) -> tuple[np.ndarray, dict]:
    """SPAN's ellipsoidal height at the truth's times (interpolated) and how the truth
    differs: horizontal median / p95 (m) and height median / std (m), truth minus SPAN."""
    ts = span["time_gps_s"].to_numpy()
    t = truth["time_gps_s"].to_numpy()
    lat_s, lon_s, h_s = ecef_to_geodetic(span[["x_m", "y_m", "z_m"]].to_numpy())
    lat, lon, h = ecef_to_geodetic(truth[["x_m", "y_m", "z_m"]].to_numpy())
    inside = (t >= ts[0]) & (t <= ts[-1])
    hi = np.interp(t, ts, h_s)
    dn = (lat - np.interp(t, ts, lat_s)) * 6.371e6
    de = (lon - np.interp(t, ts, lon_s)) * 6.371e6 * np.cos(lat)
    d2 = np.hypot(dn, de)[inside]
    dh = (h - hi)[inside]
    check = {"epochs": int(inside.sum()),
             "h_p50_m": float(np.median(d2)) if len(d2) else float("nan"),
             "h_p95_m": float(np.percentile(d2, 95)) if len(d2) else float("nan"),
             "height_minus_span_p50_m": float(np.median(dh)) if len(dh) else float("nan"),
             "height_minus_span_std_m": float(np.std(dh)) if len(dh) else float("nan")}
    return np.where(inside, hi, np.nan), check


def read(files: dict, options: dict, settings: IngestSettings) -> IngestResult:
    """Catalog reader ``gsdc``: the phone's observations on ``signal``, the truth with its
    heights from the file or from SPAN (``truth_height``), and the check of one against the
    other."""
    raw = read_rinex_obs(files["obs"], settings.constellations,
                         SIGNAL_CODES[options["signal"]])
    nav = read_rinex_nav(files["nav"])
    truth = read_gsdc_truth(files["ground_truth"])
    report: dict = {"signal": options["signal"]}
    if "span" in files:
        span_h, report["truth_check"] = height_check(truth, read_span_gga(files["span"], truth))
        if options["truth_height"] == "span":
            lat, lon, _ = ecef_to_geodetic(truth[["x_m", "y_m", "z_m"]].to_numpy())
            keep = np.isfinite(span_h)
            xyz = geodetic_to_ecef(lat[keep], lon[keep], span_h[keep])
            truth = GROUND_TRUTH.validate(pd.DataFrame({
                "time_gps_s": truth["time_gps_s"].to_numpy()[keep], "x_m": xyz[:, 0],
                "y_m": xyz[:, 1], "z_m": xyz[:, 2]}), str(files["span"]))
    elif options["truth_height"] == "span":
        raise InputFileError(files["ground_truth"], "option truth_height: span needs the span "
                                                    "file", field="truth_height")
    return ingest_rinex(raw, nav, truth, None, settings, report)
