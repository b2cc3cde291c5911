"""Fast RINEX 3.0x observation reader (fixed-width slicing over a byte matrix, numpy).

What raises and what is a counted skip (``RinexObs.report``):

- Structural damage raises ``InputFileError(path, reason, line=N)``: no ``END OF HEADER``, a
  malformed ``SYS / # / OBS TYPES`` code, an unreadable epoch line, a body line that is
  neither an epoch line nor a satellite record (garbled), a numeric field that is not F14.3
  (garbled, a blank inside the number, or truncated inside a value), an unsupported time system, an empty body.
- Missing or duplicated content is skipped and counted: blank/zero pseudorange
  (``missing_pseudorange``), blank or NaN C/N0 (``missing_cn0``), a satellite listed twice in
  one epoch (``duplicate_satellite``), an epoch repeating the previous time
  (``duplicate_epoch``) or earlier than it (``epoch_out_of_order``; the earlier epoch is dropped
  so time stays increasing), event records (``event_records``), satellites of a system with no
  usable code observation or not declared in the header (``no_code_<S>``, ``undeclared_system``),
  epoch lines whose satellite count differs from the records that follow
  (``epoch_count_mismatch``; records are read up to the next epoch line), systems not
  requested (``not_requested``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..constants import GPS_BDS_OFFSET_S
from ..errors import InputFileError

# Code preference per system (first present wins); S/D/L use the same band+attribute.
CODE_PREFERENCE = {
    "G": ("C1C",), "R": ("C1C",), "E": ("C1C", "C1X", "C1B"), "J": ("C1C",),
    "C": ("C2I", "C1I"), "S": ("C1C",), "I": ("C5A",),
}
_OBS_CODE_RE = re.compile(r"^[CLDSIX][1-9][A-Z]$")
_GPS_EPOCH = np.datetime64("1980-01-06T00:00:00", "s")
_FIELD_W = 16   # F14.3 + LLI + SSI


@dataclass
class RinexObs:
    """Parsed observations: ``table`` (time_gps_s, sv_id, gnss, pseudorange_m, cn0_dbhz,
    doppler_hz, carrier_cyc), ``header`` dict, ``report`` dict of counted skips, ``path``."""

    table: pd.DataFrame
    header: dict
    report: dict = field(default_factory=dict)
    path: str = ""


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


def _parse_header(lines: list[bytes], path) -> tuple[dict, int]:
    hdr: dict = {"obs_types": {}, "time_system": None, "approx_xyz": None, "version": None,
                 "leap_seconds": None}
    pending_sys = None
    pending_n = 0
    for i, raw in enumerate(lines):
        line = raw.decode("ascii", errors="replace").rstrip("\r\n")
        label = line[60:].strip()
        if label == "END OF HEADER":
            if hdr["version"] is None:
                raise InputFileError(path, "missing RINEX VERSION / TYPE", line=1)
            if not hdr["obs_types"]:
                raise InputFileError(path, "no SYS / # / OBS TYPES in header", line=i + 1)
            return hdr, i + 1
        if i == 0:
            if label != "RINEX VERSION / TYPE":
                raise InputFileError(path, "first line is not RINEX VERSION / TYPE", line=1)
            try:
                hdr["version"] = float(line[:9])
            except ValueError:
                raise InputFileError(path, "unreadable RINEX version", line=1) from None
            if not 3.0 <= hdr["version"] < 4.0:
                raise InputFileError(path, f"RINEX version {hdr['version']} not supported "
                                           "(3.0x only)", line=1)
            if line[20:21] != "O":
                raise InputFileError(path, "not an observation file", line=1)
        elif label == "APPROX POSITION XYZ":
            try:
                hdr["approx_xyz"] = np.array([float(line[k:k + 14]) for k in (0, 14, 28)])
            except ValueError:
                raise InputFileError(path, "unreadable APPROX POSITION XYZ", line=i + 1) from None
        elif label == "SYS / # / OBS TYPES":
            if line[0] != " ":
                pending_sys = line[0]
                try:
                    pending_n = int(line[3:6])
                except ValueError:
                    raise InputFileError(path, "unreadable number of observation types",
                                         line=i + 1) from None
                hdr["obs_types"][pending_sys] = []
            elif pending_sys is None:
                raise InputFileError(path, "continuation line without a system", line=i + 1)
            codes = line[7:58].split()
            for c in codes:
                if not _OBS_CODE_RE.match(c):
                    raise InputFileError(path, f"unknown observation code '{c}'", line=i + 1,
                                         field="SYS / # / OBS TYPES")
            hdr["obs_types"][pending_sys].extend(codes)
            if len(hdr["obs_types"][pending_sys]) > pending_n:
                raise InputFileError(path, f"more observation codes than declared ({pending_n})",
                                     line=i + 1)
        elif label == "TIME OF FIRST OBS":
            hdr["time_system"] = line[48:51].strip() or None
        elif label == "LEAP SECONDS":
            try:
                hdr["leap_seconds"] = int(line[:6])
            except ValueError:
                pass
    raise InputFileError(path, "no END OF HEADER")


def _time_system_offset(hdr: dict, path) -> float:
    """Seconds to add to epochs to get GPS time."""
    ts = hdr["time_system"]
    if ts is None:
        # RINEX 3: defaults to the system of a single-system file, GPS for mixed
        systems = list(hdr["obs_types"])
        ts = {"C": "BDT", "R": "GLO", "E": "GAL", "J": "QZS"}.get(systems[0], "GPS") \
            if len(systems) == 1 else "GPS"
        hdr["time_system"] = ts
    if ts in ("GPS", "GAL", "QZS", "IRN"):
        return 0.0
    if ts == "BDT":
        return GPS_BDS_OFFSET_S
    if ts in ("GLO", "UTC") and hdr.get("leap_seconds") is not None:
        return float(hdr["leap_seconds"]) - (3 * 3600.0 if ts == "GLO" else 0.0)
    raise InputFileError(path, f"time system '{ts}' needs LEAP SECONDS in the header",
                         field="TIME OF FIRST OBS")


def _fields_to_float(mat: np.ndarray, start: int, line_no: np.ndarray, path, code: str):
    """Slice F14.3 fields at byte ``start`` out of ``mat`` (n, W) -> float64 (NaN when blank)."""
    sub = np.ascontiguousarray(mat[:, start:start + 14])
    n = sub.shape[0]
    if n == 0:
        return np.empty(0)
    if sub.shape[1] < 14:
        # every line ends before this field does (trailing blanks dropped): pad with blanks
        sub = np.hstack([sub, np.full((n, 14 - sub.shape[1]), 32, dtype=np.uint8)])
    blank = (sub == 32).all(axis=1)
    ok_char = _ALLOWED[sub].all(axis=1)
    digits = (sub[:, 11:14] >= 48) & (sub[:, 11:14] <= 57)
    well_formed = ok_char & (sub[:, 10] == 46) & digits.all(axis=1)
    bad = ~blank & ~well_formed
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InputFileError(path, f"garbled or truncated {code} value "
                                   f"'{sub[k].tobytes().decode('ascii', 'replace')}'",
                             line=int(line_no[k]), field=code)
    # F14.3 is right-aligned: once a field has begun, no blank may follow ('0 23364005.976')
    nonblank = sub != 32
    inner_blank = (np.logical_or.accumulate(nonblank, axis=1) & ~nonblank).any(axis=1)
    if inner_blank.any():
        k = int(np.flatnonzero(inner_blank)[0])
        raise InputFileError(path, f"garbled {code} value (blank inside the number) "
                                   f"'{sub[k].tobytes().decode('ascii', 'replace')}'",
                             line=int(line_no[k]), field=code)
    sub[blank] = np.frombuffer(b"           nan", dtype=np.uint8)
    s14 = sub.view("S14").ravel()
    try:
        return s14.astype(np.float64)
    except ValueError:
        # a sign or point in the wrong place ('12-45678.123'): find the first bad field
        for k, v in enumerate(s14):
            try:
                float(v)
            except ValueError:
                raise InputFileError(path, f"garbled {code} value "
                                           f"'{v.decode('ascii', 'replace')}'",
                                     line=int(line_no[k]), field=code) from None
        raise InputFileError(path, f"unreadable {code} values", field=code) from None


_ALLOWED = np.zeros(256, dtype=bool)
for _ch in b"0123456789 -.":
    _ALLOWED[_ch] = True


def read_rinex_obs(path, constellations=None) -> RinexObs:
    """Read a RINEX 3.0x observation file into a RinexObs (see module doc for error policy).

    ``constellations``: iterable of system letters to keep (default all with a usable code).
    Times are converted to continuous GPS seconds from the header's time system.
    """
    path = Path(path)
    raw = path.read_bytes()
    if not raw.strip():
        raise InputFileError(path, "empty file")
    lines = raw.split(b"\n")
    hdr, n_hdr = _parse_header(lines, path)
    offset_s = _time_system_offset(hdr, path)
    want = set(constellations) if constellations else None
    report: dict[str, int] = {}

    def skip(key, n=1):
        if n:
            report[key] = report.get(key, 0) + int(n)

    body = [ln.rstrip(b"\r") for ln in lines[n_hdr:]]
    # drop trailing blank lines only; an interior blank line is garbled structure
    while body and not body[-1].strip():
        body.pop()
    if not body:
        raise InputFileError(path, "no observation epochs after the header", line=n_hdr)
    arr = np.array(body, dtype=bytes)
    width = max(arr.dtype.itemsize, 3)
    mat = np.frombuffer(arr.astype(f"S{width}").tobytes(), dtype=np.uint8).reshape(len(body),
                                                                                 width).copy()
    mat[mat == 0] = 32
    line_no = np.arange(len(body)) + n_hdr + 1

    is_epoch = mat[:, 0] == ord(">")
    if not is_epoch[0]:
        raise InputFileError(path, "first body line is not an epoch line ('>')",
                             line=int(line_no[0]))
    epoch_rows = np.flatnonzero(is_epoch)
    ep_time = np.empty(len(epoch_rows))
    ep_keep = np.ones(len(epoch_rows), dtype=bool)
    special = np.zeros(len(body), dtype=bool)
    fields = np.empty((len(epoch_rows), 8), dtype=np.float64)
    for j, r in enumerate(epoch_rows):
        s = body[r]
        try:
            fields[j] = (int(s[2:6]), int(s[7:9]), int(s[10:12]), int(s[13:15]), int(s[16:18]),
                         float(s[18:29]), int(s[29:32]), int(s[32:35]))
        except ValueError:
            raise InputFileError(path, "unreadable epoch line", line=int(line_no[r])) from None
    flags = fields[:, 6].astype(int)
    counts = fields[:, 7].astype(int)
    if ((fields[:, 1] < 1) | (fields[:, 1] > 12) | (fields[:, 2] < 1) | (fields[:, 2] > 31)
            | (fields[:, 3] > 23) | (fields[:, 4] > 59) | (fields[:, 5] >= 61)).any():
        k = int(np.flatnonzero((fields[:, 1] < 1) | (fields[:, 1] > 12) | (fields[:, 2] < 1)
                               | (fields[:, 2] > 31) | (fields[:, 3] > 23) | (fields[:, 4] > 59)
                               | (fields[:, 5] >= 61))[0])
        raise InputFileError(path, "epoch date out of range", line=int(line_no[epoch_rows[k]]))
    ep_time = calendar_to_gps_s(fields[:, 0], fields[:, 1], fields[:, 2], fields[:, 3],
                                fields[:, 4], fields[:, 5]) + offset_s
    # event records (flags 2..5 carry header-like lines, 6 cycle-slip records): skip them
    for j in np.flatnonzero(flags > 1):
        r = epoch_rows[j]
        special[r + 1:r + 1 + counts[j]] = True
        ep_keep[j] = False
        skip("event_records")
    # duplicate and out-of-order epochs
    last = -np.inf
    for j in range(len(epoch_rows)):
        if not ep_keep[j]:
            continue
        if ep_time[j] == last:
            ep_keep[j] = False
            skip("duplicate_epoch")
        elif ep_time[j] < last:
            ep_keep[j] = False
            skip("epoch_out_of_order")
        else:
            last = ep_time[j]

    ep_idx = np.cumsum(is_epoch) - 1
    sat = ~is_epoch & ~special
    n_per_epoch = np.bincount(ep_idx[sat], minlength=len(epoch_rows))
    skip("epoch_count_mismatch", int(np.sum((n_per_epoch != counts) & (flags <= 1))))
    sat &= ep_keep[ep_idx]
    rows = np.flatnonzero(sat)
    m = mat[rows]
    ln = line_no[rows]
    sysc = m[:, 0]
    is_letter = (sysc >= 65) & (sysc <= 90)
    prn_ok = (((m[:, 1] == 32) | ((m[:, 1] >= 48) & (m[:, 1] <= 57)))
              & (m[:, 2] >= 48) & (m[:, 2] <= 57))
    bad = ~(is_letter & prn_ok)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InputFileError(path, "garbled line: neither an epoch nor a satellite record",
                             line=int(ln[k]))

    tables = []
    for sys_b in np.unique(sysc):
        s = chr(int(sys_b))
        sel = sysc == sys_b
        if s not in hdr["obs_types"]:
            skip("undeclared_system", int(sel.sum()))
            continue
        if want is not None and s not in want:
            skip("not_requested", int(sel.sum()))
            continue
        types = hdr["obs_types"][s]
        code = next((c for c in CODE_PREFERENCE.get(s, ("C1C",)) if c in types), None)
        if code is None:
            skip(f"no_code_{s}", int(sel.sum()))
            continue
        ms, lns = m[sel], ln[sel]

        def col(kind, _types=types, _code=code, _ms=ms, _lns=lns):
            c2 = kind + _code[1:]
            if c2 not in _types:
                return np.full(len(_ms), np.nan)
            return _fields_to_float(_ms, 3 + _FIELD_W * _types.index(c2), _lns, path, c2)

        prn = ms[:, 1:3].copy()
        prn[prn == 32] = 48
        sv = np.char.add(s, prn.view("S2").ravel().astype(str))
        tables.append(pd.DataFrame({
            "time_gps_s": ep_time[ep_idx[rows[sel]]],
            "sv_id": sv.astype(object),
            "gnss": s,
            "pseudorange_m": col("C"),
            "cn0_dbhz": col("S"),
            "doppler_hz": col("D"),
            "carrier_cyc": col("L"),
            "_line": lns,
        }))
    if not tables:
        df = pd.DataFrame({k: pd.Series(dtype=t) for k, t in (
            ("time_gps_s", float), ("sv_id", object), ("gnss", object), ("pseudorange_m", float),
            ("cn0_dbhz", float), ("doppler_hz", float), ("carrier_cyc", float))})
    else:
        df = pd.concat(tables, ignore_index=True)
        df = df.sort_values(["time_gps_s", "_line"], kind="stable")
        dup = df.duplicated(["time_gps_s", "sv_id"], keep="first")
        skip("duplicate_satellite", int(dup.sum()))
        df = df[~dup]
        pr = df["pseudorange_m"].to_numpy()
        miss_pr = ~np.isfinite(pr) | (pr <= 0)
        skip("missing_pseudorange", int(miss_pr.sum()))
        miss_cn0 = ~miss_pr & ~np.isfinite(df["cn0_dbhz"].to_numpy())
        skip("missing_cn0", int(miss_cn0.sum()))
        df = df[~miss_pr & ~miss_cn0].drop(columns="_line").reset_index(drop=True)
    hdr["n_epochs"] = int(ep_keep.sum())
    return RinexObs(table=df, header=hdr, report=report, path=str(path))
