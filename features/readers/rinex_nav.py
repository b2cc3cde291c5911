"""RINEX navigation reader: GPS/QZSS LNAV, BeiDou D1/D2, Galileo (RINEX 3.0x; RINEX 2 GPS).

Several files merge into one ``NavData``. Header ionosphere coefficients are read from
``IONOSPHERIC CORR`` (GPSA/GPSB/BDSA/BDSB/GAL) and RINEX 2 ``ION ALPHA``/``ION BETA``; Fortran
``D`` exponents are accepted everywhere.

Times: every epoch is converted to continuous GPS seconds. BeiDou records are in BDT
(BDT = GPST - 14 s; BDT week = GPS week - 1356); Galileo GST is aligned to GPST.

Error policy: a damaged record (unreadable epoch or number, record cut short) raises
``InputFileError`` naming the file and line; GLONASS/SBAS/IRNSS records are skipped and
counted (``report['unsupported_<S>']``), as are exact duplicate records (``duplicate_records``).
A satellite number must be two digits (a blank counts as a leading zero). A file whose header
is followed by no record is valid: it gives an empty table with the dtypes of a full one
(string ids, float64 values, bool ``healthy``), so that lookups answer "no ephemeris".
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..constants import GPS_BDS_OFFSET_S, SECONDS_PER_WEEK
from ..errors import InputFileError
from .rinex_obs import calendar_to_gps_s

# names of the broadcast orbit values after the three clock terms (RINEX 3 order)
_ORBIT_NAMES = ("iode", "crs", "delta_n", "m0", "cuc", "e", "cus", "sqrt_a", "toe_sow", "cic",
                "omega0", "cis", "i0", "crc", "omega", "omega_dot", "idot", "codes", "week",
                "flag", "accuracy", "health", "tgd1", "tgd2", "t_trans", "extra")
_LINES = {"G": 8, "J": 8, "C": 8, "E": 8, "R": 4, "S": 4, "I": 8}
SUPPORTED = ("G", "J", "C", "E")


@dataclass
class NavData:
    """Broadcast ephemerides (``table``: one row per record) and header ionosphere terms.

    ``table`` columns: sv_id, gnss, toc_gps_s, toe_gps_s (both continuous GPS s), af0 (s),
    af1 (s/s), af2 (s/s^2), the Keplerian set (``_ORBIT_NAMES``, SI/radians), tgd_s (the
    group delay that applies to the single-frequency code this package uses: GPS/QZSS TGD,
    BeiDou TGD1, Galileo BGD E5b/E1), healthy (bool). ``iono``: dict with keys among
    'GPSA', 'GPSB', 'BDSA', 'BDSB' (4 floats each) and 'GAL' (3 floats).
    """

    table: pd.DataFrame
    iono: dict = field(default_factory=dict)
    report: dict = field(default_factory=dict)
    paths: tuple = ()


def _num(s: str, path, line_no: int, what: str) -> float:
    t = s.strip()
    if not t:
        return np.nan
    try:
        return float(t.replace("D", "E").replace("d", "e"))
    except ValueError:
        raise InputFileError(path, f"unreadable number '{t}'", line=line_no, field=what) from None


def _read_one(path, iono: dict, report: dict) -> list[dict]:
    path = Path(path)
    text = path.read_text(encoding="ascii", errors="replace")
    lines = text.splitlines()
    if not lines or not text.strip():
        raise InputFileError(path, "empty file")
    try:
        version = float(lines[0][:9])
    except ValueError:
        raise InputFileError(path, "unreadable RINEX version", line=1) from None
    if lines[0][60:].strip() != "RINEX VERSION / TYPE" or lines[0][20:21] not in ("N", "G", "L"):
        raise InputFileError(path, "not a RINEX navigation file", line=1)
    file_sys = lines[0][40:41] if version >= 3 else {"N": "G", "G": "R", "L": "E"}[lines[0][20]]
    n_hdr = None
    for i, line in enumerate(lines):
        label = line[60:].strip()
        if label == "END OF HEADER":
            n_hdr = i + 1
            break
        if label == "IONOSPHERIC CORR":
            key = line[:4].strip()
            iono[key] = [_num(line[5 + 12 * k:17 + 12 * k], path, i + 1, key) for k in range(4)]
            if key == "GAL":
                iono[key] = iono[key][:3]
        elif label in ("ION ALPHA", "ION BETA"):
            key = "GPSA" if label == "ION ALPHA" else "GPSB"
            iono[key] = [_num(line[2 + 12 * k:14 + 12 * k], path, i + 1, key) for k in range(4)]
    if n_hdr is None:
        raise InputFileError(path, "no END OF HEADER")

    recs = []
    i = n_hdr
    n = len(lines)
    while i < n:
        line = lines[i]
        if not line.strip():
            i += 1
            continue
        if version >= 3:
            sysl = line[0]
            if sysl not in _LINES:
                raise InputFileError(path, f"garbled record start '{line[:3]}'", line=i + 1)
            nl = _LINES[sysl]
            first_col, cont_col = 23, 4
            sv = f"{sysl}{line[1:3].replace(' ', '0')}"
        else:
            sysl = file_sys
            nl = {"G": 8, "R": 4, "E": 8}[sysl]
            first_col, cont_col = 22, 3
            sv = f"{sysl}{line[0:2].replace(' ', '0')}"
        if not (len(sv) == 3 and sv[1:].isdigit() and sv[1:].isascii()):
            raise InputFileError(path, f"garbled satellite number '{sv[1:]}'", line=i + 1)
        if i + nl > n:
            raise InputFileError(path, f"record cut short ({n - i} of {nl} lines)", line=i + 1)
        if sysl not in SUPPORTED:
            report[f"unsupported_{sysl}"] = report.get(f"unsupported_{sysl}", 0) + 1
            i += nl
            continue
        try:
            if version >= 3:
                y, mo, d, h, mi, s = (int(line[4:8]), int(line[9:11]), int(line[12:14]),
                                      int(line[15:17]), int(line[18:20]), float(line[21:23]))
            else:
                yy = int(line[3:5])
                y = yy + (2000 if yy < 80 else 1900)
                mo, d, h, mi, s = (int(line[6:8]), int(line[9:11]), int(line[12:14]),
                                   int(line[15:17]), float(line[17:22]))
        except ValueError:
            raise InputFileError(path, "unreadable record epoch", line=i + 1) from None
        vals = [_num(line[first_col + 19 * k:first_col + 19 * (k + 1)], path, i + 1, sv)
                for k in range(3)]
        for j in range(1, nl):
            cl = lines[i + j]
            if version >= 3 and cl[:1] not in (" ", ""):
                raise InputFileError(path, f"record of {sv} cut short", line=i + j + 1)
            vals.extend(_num(cl[cont_col + 19 * k:cont_col + 19 * (k + 1)], path, i + j + 1, sv)
                        for k in range(4))
        rec = {"sv_id": sv, "gnss": sysl, "_line": i + 1,
               "toc_sys_s": float(calendar_to_gps_s(y, mo, d, h, mi, s)),
               "af0": vals[0], "af1": vals[1], "af2": vals[2]}
        for name, v in zip(_ORBIT_NAMES, vals[3:]):
            rec[name] = v
        if not np.isfinite(rec["sqrt_a"]) or not np.isfinite(rec["toe_sow"]):
            raise InputFileError(path, f"record of {sv} lacks sqrt(A) or toe", line=i + 1)
        recs.append(rec)
        i += nl
    return recs


def _empty_table(cols: list[str]) -> pd.DataFrame:
    """The table of a file without records, with the dtypes a non-empty one has."""
    dtypes = {"sv_id": "str", "gnss": "str", "healthy": bool, "_line": np.int64}
    return pd.DataFrame({c: pd.Series(dtype=dtypes.get(c, np.float64))
                         for c in cols + ["_line"]})


def read_rinex_nav(paths) -> NavData:
    """Read and merge one or more RINEX navigation files (path or list of paths)."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    iono: dict = {}
    report: dict = {}
    recs: list[dict] = []
    for p in paths:
        recs.extend(_read_one(p, iono, report))
    cols = ["sv_id", "gnss", "toc_gps_s", "toe_gps_s", "af0", "af1", "af2", *_ORBIT_NAMES,
            "tgd_s", "healthy"]
    if not recs:
        return NavData(_empty_table(cols), iono, report, tuple(map(str, paths)))
    df = pd.DataFrame.from_records(recs)
    g = df["gnss"].to_numpy()
    is_c = g == "C"
    # toc/toe in the satellite's own time scale -> GPS time
    offs = np.where(is_c, GPS_BDS_OFFSET_S, 0.0)
    toc_sys = df["toc_sys_s"].to_numpy()
    # toe is seconds of the system's week; anchor it to the week holding toc (robust to
    # week-number conventions and roll-overs: toe and toc lie within hours of each other).
    # Calendar seconds of a BDT epoch counted from 1980-01-06 put BDT week starts on
    # multiples of a week too, since BDT week 0 began on a Sunday (2006-01-01).
    toe = df["toe_sow"].to_numpy()
    toe_cont = np.floor(toc_sys / SECONDS_PER_WEEK) * SECONDS_PER_WEEK + toe
    toe_cont += SECONDS_PER_WEEK * np.round((toc_sys - toe_cont) / SECONDS_PER_WEEK)
    df["toc_gps_s"] = toc_sys + offs
    df["toe_gps_s"] = toe_cont + offs
    df["tgd_s"] = np.where(g == "E", df["tgd2"].to_numpy(), df["tgd1"].to_numpy())
    df["tgd_s"] = df["tgd_s"].fillna(0.0)
    health = df["health"].fillna(0).to_numpy()
    df["healthy"] = health == 0
    dup = df.duplicated(["sv_id", "toe_gps_s", "toc_gps_s", "iode"], keep="first")
    if dup.any():
        report["duplicate_records"] = report.get("duplicate_records", 0) + int(dup.sum())
        df = df[~dup]
    df = df.sort_values(["sv_id", "toe_gps_s"], kind="stable").reset_index(drop=True)
    return NavData(df[cols + ["_line"]], iono, report, tuple(map(str, paths)))
