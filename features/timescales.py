"""Time scales: calendar dates as continuous seconds, and the leap seconds between GPS time
and UTC (GLONASS broadcasts its ephemeris epochs in UTC(SU); GLONASS time = UTC(SU) + 3 h).

GPS - UTC in whole seconds from the IERS bulletins.
"""

from __future__ import annotations

import datetime as dt

import numpy as np


def calendar_to_gps_s(year, month, day, hour, minute, sec) -> np.ndarray:
    """Calendar date/time (arrays) in a GPS-like scale -> continuous seconds since 1980-01-06."""
    y = np.asarray(year, dtype=np.int64)
    m = np.asarray(month, dtype=np.int64)
    d = np.asarray(day, dtype=np.int64)
    # days from civil (Howard Hinnant's algorithm), vectorised
    y2 = y - (m <= 2)
    era = np.floor_divide(y2, 400)
    yoe = y2 - era * 400
    doy = (153 * (m + np.where(m > 2, -3, 9)) + 2) // 5 + d - 1
    doe = yoe * 365 + yoe // 4 - yoe // 100 + doy
    days = era * 146097 + doe - 719468 - 3657          # 3657 = days 1970-01-01 .. 1980-01-06
    return (days * 86400 + np.asarray(hour, dtype=np.int64) * 3600
            + np.asarray(minute, dtype=np.int64) * 60).astype(np.float64) + np.asarray(
                sec, dtype=np.float64)


# (UTC date the value took effect, GPS - UTC in s)
_LEAP_SECONDS = ((1981, 7, 1, 1), (1982, 7, 1, 2), (1983, 7, 1, 3), (1985, 7, 1, 4),
                 (1988, 1, 1, 5), (1990, 1, 1, 6), (1991, 1, 1, 7), (1992, 7, 1, 8),
                 (1993, 7, 1, 9), (1994, 7, 1, 10), (1996, 1, 1, 11), (1997, 7, 1, 12),
                 (1999, 1, 1, 13), (2006, 1, 1, 14), (2009, 1, 1, 15), (2012, 7, 1, 16),
                 (2015, 7, 1, 17), (2017, 1, 1, 18))
_LEAP_T = np.array([calendar_to_gps_s(y, m, d, 0, 0, 0.0) for y, m, d, _ in _LEAP_SECONDS])
_LEAP_N = np.array([n for *_, n in _LEAP_SECONDS], dtype=np.float64)
GLONASS_UTC_OFFSET_S = 3 * 3600.0    # GLONASS time (Moscow) - UTC(SU)


def gps_minus_utc_s(t_utc_s) -> np.ndarray:
    """GPS - UTC (s) at UTC instants given as calendar seconds since 1980-01-06 (the
    ``calendar_to_gps_s`` of a UTC date): 0 before mid-1981, 18 since 2017."""
    t = np.asarray(t_utc_s, dtype=np.float64)
    i = np.searchsorted(_LEAP_T, t, side="right")
    return np.where(i > 0, _LEAP_N[np.maximum(i - 1, 0)], 0.0)


def gps_span_text(t0_gps_s: float, t1_gps_s: float) -> str:
    """A time span in GPS seconds as readable text: ``2019-04-28 12:44:34 to 13:13:53 GPST
    (week 2051, TOW 45874-47633)``."""
    epoch = dt.datetime(1980, 1, 6)
    a = epoch + dt.timedelta(seconds=float(t0_gps_s))
    b = epoch + dt.timedelta(seconds=float(t1_gps_s))
    end = b.strftime("%H:%M:%S") if a.date() == b.date() else b.strftime("%Y-%m-%d %H:%M:%S")
    w0, w1 = int(t0_gps_s // 604800), int(t1_gps_s // 604800)
    tow0, tow1 = t0_gps_s - w0 * 604800, t1_gps_s - w1 * 604800
    weeks = (f"week {w0}, TOW {tow0:.0f}-{tow1:.0f}" if w0 == w1 else
             f"week {w0} TOW {tow0:.0f} to week {w1} TOW {tow1:.0f}")
    return f"{a:%Y-%m-%d %H:%M:%S} to {end} GPST ({weeks})"

