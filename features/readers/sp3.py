"""SP3 (versions c and d) precise orbit files, and Lagrange interpolation of their positions.

Header: ``#c``/``#d`` first line (version, first epoch, number of epochs), ``%c`` line with
the time system (GPS, GLO, GAL, BDT, UTC, TAI). Body: ``*`` epoch lines and ``P`` lines
(satellite, x, y, z in km, clock in microseconds); ``V`` (velocity) and ``E``/``EP``/``EV``
lines are skipped. A zero position and the clock 999999.999999 are "no value".

Error policy: an unreadable epoch or ``P`` line, or a position beyond 100,000 km, raises
``InputFileError`` naming the line;
missing positions are skipped and counted (``report['missing_position']``), missing clocks
are NaN (``missing_clock``), a satellite repeated within an epoch keeps its first line
(``duplicate_position``); epochs out of time order and lines after ``EOF`` are refused.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..constants import GPS_BDS_OFFSET_S
from ..errors import InputFileError
from ..timescales import GLONASS_UTC_OFFSET_S, calendar_to_gps_s, gps_minus_utc_s

_BAD_CLOCK_US = 999999.0
#: no GNSS orbit reaches this far from the Earth's centre (geostationary: 42,164 km)
_MAX_COORDINATE_KM = 100_000.0


@dataclass
class Sp3Orbits:
    """``table``: time_gps_s, sv_id, x_m, y_m, z_m (ECEF of the epoch), clock_s; ``header``:
    version, time_system, agency, n_epochs; ``report``: counted skips."""

    table: pd.DataFrame
    header: dict
    report: dict = field(default_factory=dict)
    path: str = ""


def _time_offset_s(system: str, t: float) -> float:
    """Seconds to add to an epoch of ``system`` to get GPS time."""
    if system in ("GPS", "GAL", "QZS", "IRN"):
        return 0.0
    if system == "BDT":
        return GPS_BDS_OFFSET_S
    if system == "TAI":
        return -19.0
    utc = float(gps_minus_utc_s(t))
    return utc - (GLONASS_UTC_OFFSET_S if system == "GLO" else 0.0)


def read_sp3(path) -> Sp3Orbits:
    """Read an SP3-c/d file into an :class:`Sp3Orbits` (positions in m, clocks in s)."""
    path = Path(path)
    text = path.read_text(encoding="ascii", errors="replace")
    lines = text.splitlines()
    if not text.strip():
        raise InputFileError(path, "empty file")
    first = lines[0]
    if not (first.startswith("#c") or first.startswith("#d")):
        raise InputFileError(path, "first line is not an SP3-c/d header ('#c' or '#d')", line=1)
    hdr = {"version": first[1], "time_system": "GPS", "agency": first[56:60].strip()}
    report: dict[str, int] = {}

    def count(key, n=1):
        report[key] = report.get(key, 0) + n

    times, svs, xyz, clk, line_no = [], [], [], [], []
    epoch_t = None
    time_system = None
    seen: set = set()
    last_t = -np.inf
    time_offset = None
    for i, line in enumerate(lines[1:], start=2):
        tag = line[:2]
        if tag == "%c" and time_system is None:     # the first %c line holds it
            time_system = line[9:12].strip() or "GPS"
            hdr["time_system"] = time_system
        elif line.startswith("*"):
            try:
                y, mo, d, h, mi = (int(line[3:7]), int(line[8:10]), int(line[11:13]),
                                   int(line[14:16]), int(line[17:19]))
                s = float(line[20:31])
            except ValueError:
                raise InputFileError(path, "unreadable epoch line", line=i) from None
            if not (1 <= mo <= 12 and 1 <= d <= 31 and 0 <= h <= 23 and 0 <= mi <= 59
                    and 0 <= s < 61):
                raise InputFileError(path, "epoch out of range", line=i)
            t = float(calendar_to_gps_s(y, mo, d, h, mi, s))
            if time_offset is None:
                time_offset = _time_offset_s(hdr["time_system"], t)
            epoch_t = t + time_offset
            if epoch_t <= last_t:
                raise InputFileError(path, "epoch not after the previous one", line=i)
            last_t = epoch_t
            seen = set()
        elif tag[:1] == "P" and epoch_t is not None:
            sv = line[1:4].replace(" ", "0")
            if len(sv) != 3 or not sv[0].isalpha() or not sv[1:].isdigit():
                raise InputFileError(path, f"garbled satellite '{line[1:4]}'", line=i)
            try:
                vals = [float(line[4 + 14 * k:18 + 14 * k]) for k in range(3)]
                c = float(line[46:60]) if line[46:60].strip() else _BAD_CLOCK_US
            except ValueError:
                raise InputFileError(path, "unreadable position or clock", line=i) from None
            if not np.isfinite(vals).all() or not np.isfinite(c):
                raise InputFileError(path, "non-finite position or clock", line=i)
            if max(abs(v) for v in vals) > _MAX_COORDINATE_KM:
                raise InputFileError(path, f"satellite position beyond {_MAX_COORDINATE_KM:.0f} km "
                                           "of the Earth's centre", line=i)
            if sv in seen:
                count("duplicate_position")
                continue
            seen.add(sv)
            if all(v == 0.0 for v in vals):
                count("missing_position")
                continue
            if abs(c) >= _BAD_CLOCK_US:
                count("missing_clock")
            times.append(epoch_t)
            svs.append(sv)
            xyz.append(vals)
            clk.append(c * 1e-6 if abs(c) < _BAD_CLOCK_US else np.nan)
            line_no.append(i)
        elif line.startswith("EOF"):
            rest = next((k for k, ln in enumerate(lines[i:], start=i + 1) if ln.strip()), None)
            if rest is not None:
                raise InputFileError(path, "lines after EOF", line=rest)
            break
    if not times:
        raise InputFileError(path, "no satellite positions")
    a = np.asarray(xyz) * 1e3
    hdr["n_epochs"] = int(len(np.unique(times)))
    table = pd.DataFrame({"time_gps_s": np.asarray(times), "sv_id": np.array(svs, dtype=object),
                          "x_m": a[:, 0], "y_m": a[:, 1], "z_m": a[:, 2],
                          "clock_s": np.asarray(clk), "_line": np.asarray(line_no)})
    return Sp3Orbits(table, hdr, report, str(path))


def interpolate_sp3(orbits: Sp3Orbits, sv_ids, t_gps_s, order: int = 10) -> np.ndarray:
    """ECEF positions (N, 3) of satellites at GPS times by Lagrange interpolation of degree
    ``order`` over the nearest ``order + 1`` epochs of each satellite; NaN outside the
    file's span or for satellites it lacks."""
    sv_ids = np.asarray(sv_ids, dtype=object)
    t = np.asarray(t_gps_s, dtype=np.float64)
    out = np.full((len(sv_ids), 3), np.nan)
    tab = orbits.table
    for s in np.unique(sv_ids):
        g = tab[tab["sv_id"] == s]
        q = np.flatnonzero(sv_ids == s)
        if len(g) < order + 1:
            continue
        tg = g["time_gps_s"].to_numpy()
        pg = g[["x_m", "y_m", "z_m"]].to_numpy()
        inside = (t[q] >= tg[0]) & (t[q] <= tg[-1])
        q = q[inside]
        if not len(q):
            continue
        j0 = np.clip(np.searchsorted(tg, t[q]) - (order + 1) // 2, 0, len(tg) - order - 1)
        idx = j0[:, None] + np.arange(order + 1)[None, :]          # (M, order+1)
        tn = tg[idx]
        # Lagrange basis: prod_{m != k} (t - t_m) / (t_k - t_m)
        dt = t[q][:, None] - tn
        w = np.ones_like(tn)
        for k in range(order + 1):
            for m in range(order + 1):
                if m != k:
                    w[:, k] *= dt[:, m] / (tn[:, k] - tn[:, m])
        out[q] = np.einsum("mk,mkc->mc", w, pg[idx])
    return out
