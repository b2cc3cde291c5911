"""RINEX navigation reader: GPS/QZSS LNAV, BeiDou D1/D2, Galileo and GLONASS (RINEX 3.0x mixed
or single-system; RINEX 2 GPS and GLONASS files).

Several files merge into one ``NavData``. Header ionosphere coefficients are read from
``IONOSPHERIC CORR`` (GPSA/GPSB/BDSA/BDSB/GAL) and RINEX 2 ``ION ALPHA``/``ION BETA``; Fortran
``D`` exponents are accepted everywhere.

Times: every epoch is converted to continuous GPS seconds. BeiDou records are in BDT
(BDT = GPST - 14 s; BDT week = GPS week - 1356); Galileo GST is aligned to GPST. GLONASS
records are state vectors (PZ-90 position, velocity and lunisolar acceleration at t_b,
km-based in the file, SI here) whose epoch t_b is UTC: GPS = UTC + leap seconds, from the
file's ``LEAP SECONDS`` line where it has one, else from the leap-second table.

Error policy: a damaged record (unreadable epoch or number, record cut short) raises
``InputFileError`` naming the file and line; SBAS/IRNSS records are skipped and counted
(``report['unsupported_<S>']``), as are exact duplicate records (``duplicate_records``) and
records that do not fit their satellite's orbit as its neighbouring records give it
(``inconsistent_records``: merged broadcast files carry GLONASS state vectors under a wrong
epoch and stray Keplerian sets, see ``features.ephemeris.consistent_glonass_records`` and
``consistent_kepler_records``).
A file is first read whole, its records' numbers in one conversion; at anything that is not
plainly well-formed it is read again record by record, which names the damage.
A satellite number must be two digits (a blank counts as a leading zero). A file whose header
is followed by no record is valid: it gives empty tables with the dtypes of full ones
(string ids, float64 values, bool ``healthy``), so that lookups answer "no ephemeris".
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..columns import Columns
from ..constants import GPS_BDS_OFFSET_S, SECONDS_PER_WEEK
from ..ephemeris import consistent_glonass_records, consistent_kepler_records
from ..errors import InputFileError
from ..timescales import calendar_to_gps_s, gps_minus_utc_s

# names of the broadcast orbit values after the three clock terms (RINEX 3 order)
_ORBIT_NAMES = ("iode", "crs", "delta_n", "m0", "cuc", "e", "cus", "sqrt_a", "toe_sow", "cic",
                "omega0", "cis", "i0", "crc", "omega", "omega_dot", "idot", "codes", "week",
                "flag", "accuracy", "health", "tgd1", "tgd2", "t_trans", "extra")
# GLONASS: the three clock terms, then X, Xdot, Xacc, health, Y, Ydot, Yacc, channel, Z, ...
_GLONASS_NAMES = ("x_km", "vx_kmps", "ax_kmps2", "health", "y_km", "vy_kmps", "ay_kmps2",
                  "channel", "z_km", "vz_kmps", "az_kmps2", "age_days")
# GLONASS orbits have a radius of 25,500 km (eccentricity < 0.01): a state elsewhere is damage
GLONASS_RADIUS_KM = (20000.0, 30000.0)
_LINES = {"G": 8, "J": 8, "C": 8, "E": 8, "R": 4, "S": 4, "I": 8}
SUPPORTED = ("G", "J", "C", "E", "R")
KEPLER = ("G", "J", "C", "E")

KEPLER_COLUMNS = ["sv_id", "gnss", "toc_gps_s", "toe_gps_s", "af0", "af1", "af2", *_ORBIT_NAMES,
                  "tgd_s", "healthy"]
GLONASS_COLUMNS = ["sv_id", "gnss", "toe_gps_s", "clock_bias_s", "rel_freq_bias",
                   "frame_time_s", "x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps", "ax_mps2",
                   "ay_mps2", "az_mps2", "channel", "age_days", "healthy"]


@dataclass
class NavData:
    """Broadcast ephemerides and header ionosphere terms.

    ``table`` (GPS, QZSS, BeiDou, Galileo; one row per record): sv_id, gnss, toc_gps_s,
    toe_gps_s (both continuous GPS s), af0 (s), af1 (s/s), af2 (s/s^2), the Keplerian set
    (``_ORBIT_NAMES``, SI/radians), tgd_s (the group delay that applies to the
    single-frequency code this package uses: GPS/QZSS TGD, BeiDou TGD1, Galileo BGD E5b/E1),
    healthy (bool).

    ``glonass`` (one row per record): sv_id, gnss, toe_gps_s (t_b in GPS s), clock_bias_s
    (-tau_n), rel_freq_bias (+gamma_n), frame_time_s, PZ-90 position / velocity / lunisolar
    acceleration at t_b (x_m ... az_mps2), channel (FDMA frequency number k: G1 = 1602 MHz +
    k * 562.5 kHz), age_days, healthy.

    ``iono``: dict with keys among 'GPSA', 'GPSB', 'BDSA', 'BDSB' (4 floats each) and 'GAL'
    (3 floats).

    Both are held as :class:`~..columns.Columns` (``kepler_records``, ``glonass_records``:
    what the ephemeris code reads, without pandas); ``table`` and ``glonass`` are them as
    DataFrames.
    """

    kepler_records: Columns
    iono: dict = field(default_factory=dict)
    report: dict = field(default_factory=dict)
    paths: tuple = ()
    glonass_records: Columns = field(default_factory=lambda: _empty_table(GLONASS_COLUMNS))

    @property
    def table(self):
        """The Keplerian records as a DataFrame (imports pandas)."""
        return self.kepler_records.frame()

    @property
    def glonass(self):
        """The GLONASS records as a DataFrame (imports pandas)."""
        return self.glonass_records.frame()


def _num(s: str, path, line_no: int, what: str) -> float:
    t = s.strip()
    if not t:
        return np.nan
    try:
        return float(t.replace("D", "E").replace("d", "e"))
    except ValueError:
        raise InputFileError(path, f"unreadable number '{t}'", line=line_no, field=what) from None


def _read_header(lines: list[str], path, iono: dict) -> tuple[float, str, int, int | None]:
    """(version, file system letter, number of header lines, leap seconds or None)."""
    try:
        version = float(lines[0][:9])
    except ValueError:
        raise InputFileError(path, "unreadable RINEX version", line=1) from None
    if lines[0][60:].strip() != "RINEX VERSION / TYPE" or lines[0][20:21] not in ("N", "G", "L"):
        raise InputFileError(path, "not a RINEX navigation file", line=1)
    file_sys = lines[0][40:41] if version >= 3 else {"N": "G", "G": "R", "L": "E"}[lines[0][20]]
    leap = None
    for i, line in enumerate(lines):
        label = line[60:].strip()
        if label == "END OF HEADER":
            return version, file_sys, i + 1, leap
        if label == "IONOSPHERIC CORR":
            key = line[:4].strip()
            iono[key] = [_num(line[5 + 12 * k:17 + 12 * k], path, i + 1, key) for k in range(4)]
            if key == "GAL":
                iono[key] = iono[key][:3]
        elif label in ("ION ALPHA", "ION BETA"):
            key = "GPSA" if label == "ION ALPHA" else "GPSB"
            iono[key] = [_num(line[2 + 12 * k:14 + 12 * k], path, i + 1, key) for k in range(4)]
        elif label == "LEAP SECONDS":
            try:
                leap = int(line[:6])
            except ValueError:
                raise InputFileError(path, "unreadable LEAP SECONDS", line=i + 1) from None
    raise InputFileError(path, "no END OF HEADER")


def _record_epoch(line: str, v3: bool) -> tuple:
    """(year, month, day, hour, minute, second) of a record's first line; ValueError if a
    number is unreadable."""
    if v3:
        return (int(line[4:8]), int(line[9:11]), int(line[12:14]), int(line[15:17]),
                int(line[18:20]), float(line[21:23]))
    yy = int(line[3:5])
    return (yy + (2000 if yy < 80 else 1900), int(line[6:8]), int(line[9:11]),
            int(line[12:14]), int(line[15:17]), float(line[17:22]))


def _epoch_in_range(y, mo, d, h, mi, s) -> bool:
    return 1 <= mo <= 12 and 1 <= d <= 31 and 0 <= h <= 23 and 0 <= mi <= 59 and 0 <= s < 61


def _read_one(path, iono: dict, report: dict) -> tuple[Columns | None, Columns | None]:
    """Records of one file: (Keplerian records, GLONASS records) as columns (None: none)."""
    path = Path(path)
    text = path.read_text(encoding="ascii", errors="replace")
    lines = text.splitlines()
    if not lines or not text.strip():
        raise InputFileError(path, "empty file")
    version, file_sys, n_hdr, leap = _read_header(lines, path, iono)
    n_lines = dict(_LINES, R=5 if version >= 3.05 else 4)
    # NUL bytes: numpy's text-to-number conversion would drop them at a field's end
    fast = None if "\x00" in text else _records_fast(lines, n_hdr, version, file_sys,
                                                      n_lines, leap)
    if fast is not None:
        kepler, glonass, skipped = fast
        for k, n in skipped.items():
            report[k] = report.get(k, 0) + n
        return kepler, glonass
    kepler, glonass = _read_records_checked(path, lines, n_hdr, version, file_sys, n_lines,
                                            leap, report)
    return (_records(kepler) if kepler else None), (_records(glonass) if glonass else None)


_FIELD_W = 19       # D19.12: one broadcast orbit value
_BLANK_START = (" ", "")   # how a RINEX 3 continuation line starts


def _field_values(texts: list[str], n_fields: int) -> np.ndarray | None:
    """Records' fields (each record's text: ``n_fields`` fields of 19 characters) as a
    (records, n_fields) float64 array, NaN where blank, as ``_num`` reads each (Fortran D
    exponents included); None where a field is not a number (or not ASCII)."""
    try:
        block = "".join(texts).replace("D", "E").replace("d", "e").encode("ascii")
    except UnicodeEncodeError:
        return None
    fields = np.array([block]).view(f"S{_FIELD_W}")
    blank = fields == b" " * _FIELD_W
    values = _decimal_fields(fields, blank)
    if values is None:
        fields[blank] = b"0"
        try:
            values = fields.astype(np.float64)   # float() of each field's bytes
        except ValueError:
            return None
    values[blank] = np.nan
    return values.reshape(len(texts), n_fields)


# the exactly representable powers of ten (a correctly rounded product or quotient of an
# integer below 2**53 and one of them is the correctly rounded decimal: float()'s value)
_POW10 = np.array([float(f"1e{k}") for k in range(23)])
# a field laid out as the format writes it: [sign]d.dddddddddddd[E|e][+|-]dd
_DIGITS = [1, *range(3, 15), 17, 18]


def _decimal_fields(fields: np.ndarray, blank: np.ndarray) -> np.ndarray | None:
    """``float()`` of each field (``S19``; blank ones give anything), from its digits: an
    integer mantissa of 13 digits times an exact power of ten; fields whose power is not
    exact through ``float()`` one by one. None unless every field that is not blank has the
    layout [sign]d.dddddddddddd[Ee][+-]dd (then the caller converts them all)."""
    u = fields.view(np.uint8).reshape(-1, _FIELD_W)
    digits = u[:, _DIGITS] - np.uint8(48)              # wraps: non-digits are > 9
    sign, exp_sign = u[:, 0], u[:, 16]
    laid_out = ((digits.max(axis=1) <= 9) & ((sign == 32) | (sign == 45)) & (u[:, 2] == 46)
                & ((u[:, 15] == 69) | (u[:, 15] == 101)) & ((exp_sign == 43) | (exp_sign == 45)))
    if not (laid_out | blank).all():
        return None
    mantissa = digits[:, :13].astype(np.float64) @ _POW10[12::-1]    # exact: integers < 2**53
    exponent = digits[:, 13].astype(np.int64) * 10 + digits[:, 14]
    p = np.where(exp_sign == 45, -exponent, exponent) - 12
    k = np.minimum(np.abs(p), 22)
    values = np.where(p >= 0, mantissa * _POW10[k], mantissa / _POW10[k])
    values = np.where(sign == 45, -values, values)
    rest = np.flatnonzero((np.abs(p) > 22) & (mantissa != 0) & ~blank)
    if len(rest):
        values[rest] = fields[rest].astype(np.float64)
    return values


def _records_fast(lines: list[str], i: int, version: float, file_sys: str, n_lines: dict,
                  leap: int | None):
    """The records of a file whose records are all well-formed, read with one conversion
    of all their numbers: (Keplerian columns or None, GLONASS columns or None, counted
    skips); None at the first thing :func:`_read_records_checked` would raise on (or might:
    that reader then reads the file and names the damage)."""
    v3 = version >= 3
    first_col, cont_col, sv_col = (23, 4, 1) if v3 else (22, 3, 0)
    n = len(lines)
    skipped: dict[str, int] = {}
    recs = {"K": ([], [], [], [], []), "R": ([], [], [], [], [])}  # sv, sys, line, epoch, text
    width = {}
    while i < n:
        line = lines[i]
        if not line.strip():
            i += 1
            continue
        sysl = line[0] if v3 else file_sys
        nl = n_lines.get(sysl)
        num = line[sv_col:sv_col + 2].replace(" ", "0")
        if nl is None or not (len(num) == 2 and num.isdigit() and num.isascii()) or i + nl > n:
            return None
        if sysl not in SUPPORTED:
            skipped[f"unsupported_{sysl}"] = skipped.get(f"unsupported_{sysl}", 0) + 1
            i += nl
            continue
        cont = lines[i + 1:i + nl]
        if v3 and not all([cl[:1] in _BLANK_START for cl in cont]):
            return None
        parts = [line[first_col:first_col + 3 * _FIELD_W].ljust(3 * _FIELD_W),
                 *[cl[cont_col:cont_col + 4 * _FIELD_W].ljust(4 * _FIELD_W) for cl in cont]]
        kind = "R" if sysl == "R" else "K"
        width[kind] = 3 + 4 * (nl - 1)
        for col, v in zip(recs[kind], (sysl + num, sysl, i + 1, line, "".join(parts))):
            col.append(v)
        i += nl
    out = []
    for kind in ("K", "R"):
        sv, sysl, line_no, first_lines, texts = recs[kind]
        if not sv:
            out.append(None)
            continue
        epoch = _record_epochs(first_lines, v3)
        if epoch is None:
            return None
        vals = _field_values(texts, width[kind])
        if vals is None:
            return None
        t_epoch = calendar_to_gps_s(*epoch)
        tab = Columns({"sv_id": np.array(sv), "gnss": np.array(sysl),
                       "_line": np.array(line_no, dtype=np.int64),
                       "af0": vals[:, 0], "af1": vals[:, 1], "af2": vals[:, 2]})
        if kind == "K":
            tab["toc_sys_s"] = t_epoch
            for k, name in enumerate(_ORBIT_NAMES):
                tab[name] = vals[:, 3 + k]
            if not (np.isfinite(tab["sqrt_a"]).all() and np.isfinite(tab["toe_sow"]).all()):
                return None
        else:
            for k, name in enumerate(_GLONASS_NAMES):
                tab[name] = vals[:, 3 + k]
            if not _glonass_states_plain(tab):
                return None
            tab["toe_gps_s"] = t_epoch + (leap if leap is not None
                                          else gps_minus_utc_s(t_epoch))
        out.append(tab)
    return out[0], out[1], skipped


# a RINEX 3 record's epoch: year, month, day, hour, minute, second at these columns
_V3_EPOCH = ((4, 8), (9, 11), (12, 14), (15, 17), (18, 20), (21, 23))


def _record_epochs(first_lines: list[str], v3: bool):
    """The epochs of records (their first lines) as (years, months, days, hours, minutes:
    int64; seconds: float64) arrays, what :func:`_record_epoch` reads from each; None where
    one is unreadable or out of range. RINEX 3 epochs whose numbers are digits after
    leading blanks are read from their digits, the others one by one."""
    fast = _v3_epoch_digits(first_lines) if v3 else None
    if fast is None:
        try:
            epoch = [_record_epoch(line, v3) for line in first_lines]
        except ValueError:
            return None
        ymdhm = np.array([e[:5] for e in epoch], dtype=np.int64).reshape(-1, 5).T
        fast = (*ymdhm, np.array([e[5] for e in epoch], dtype=np.float64))
    y, mo, d, h, mi, sec = fast
    if not ((1 <= mo) & (mo <= 12) & (1 <= d) & (d <= 31) & (0 <= h) & (h <= 23)
            & (0 <= mi) & (mi <= 59) & (0 <= sec) & (sec < 61)).all():
        return None
    return y, mo, d, h, mi, sec


def _v3_epoch_digits(first_lines: list[str]):
    """:func:`_record_epochs` of RINEX 3 first lines from the digits, or None unless every
    number is one or more ASCII digits after leading blanks (int() and float() give the
    digits' value then)."""
    try:
        text = np.array([line[4:23] for line in first_lines], dtype="U19").astype("S19")
    except UnicodeEncodeError:
        return None
    u = text.view(np.uint8).reshape(len(first_lines), 19)
    values = []
    for lo, hi in _V3_EPOCH:
        f = u[:, lo - 4:hi - 4].astype(np.int64)
        digit = (f >= 48) & (f <= 57)
        blank = f == 32
        # digits after leading blanks: no blank after a digit, at least one digit (the last)
        if not (digit | blank).all() or not digit[:, -1].all() or (
                blank[:, 1:] & digit[:, :-1]).any():
            return None
        v = np.zeros(len(first_lines), dtype=np.int64)
        for k in range(hi - lo):
            v = np.where(digit[:, k], v * 10 + (f[:, k] - 48), v)
        values.append(v)
    return (*values[:5], values[5].astype(np.float64))


def _glonass_states_plain(tab: Columns) -> bool:
    """Whether every GLONASS record has its state vector, an orbit's radius and speed and
    an integer frequency number (what :func:`_read_records_checked` checks one by one)."""
    names = _GLONASS_NAMES[:3] + _GLONASS_NAMES[4:7] + _GLONASS_NAMES[8:11]
    if not all(np.isfinite(tab[k]).all() for k in names):
        return False
    r_km = np.sqrt(tab["x_km"] ** 2 + tab["y_km"] ** 2 + tab["z_km"] ** 2)
    v_kmps = np.sqrt(tab["vx_kmps"] ** 2 + tab["vy_kmps"] ** 2 + tab["vz_kmps"] ** 2)
    ch = tab["channel"]
    return bool(((GLONASS_RADIUS_KM[0] <= r_km) & (r_km <= GLONASS_RADIUS_KM[1])
                 & (v_kmps < 10.0)).all()
                and (np.isfinite(ch) & (ch == np.round(ch)) & (-7 <= ch) & (ch <= 13)).all())


def _read_records_checked(path, lines: list[str], n_hdr: int, version: float, file_sys: str,
                          n_lines: dict, leap: int | None,
                          report: dict) -> tuple[list[dict], list[dict]]:
    """Records of one file read one by one (:func:`_num` per field), raising at the first
    damage with its line: (Keplerian records, GLONASS records)."""
    kepler, glonass = [], []
    i = n_hdr
    n = len(lines)
    while i < n:
        line = lines[i]
        if not line.strip():
            i += 1
            continue
        if version >= 3:
            sysl = line[0]
            if sysl not in n_lines:
                raise InputFileError(path, f"garbled record start '{line[:3]}'", line=i + 1)
            first_col, cont_col = 23, 4
            sv = f"{sysl}{line[1:3].replace(' ', '0')}"
        else:
            sysl = file_sys
            first_col, cont_col = 22, 3
            sv = f"{sysl}{line[0:2].replace(' ', '0')}"
        nl = n_lines[sysl]
        if not (len(sv) == 3 and sv[1:].isdigit() and sv[1:].isascii()):
            raise InputFileError(path, f"garbled satellite number '{sv[1:]}'", line=i + 1)
        if i + nl > n:
            raise InputFileError(path, f"record cut short ({n - i} of {nl} lines)", line=i + 1)
        if sysl not in SUPPORTED:
            report[f"unsupported_{sysl}"] = report.get(f"unsupported_{sysl}", 0) + 1
            i += nl
            continue
        try:
            y, mo, d, h, mi, s = _record_epoch(line, version >= 3)
        except ValueError:
            raise InputFileError(path, "unreadable record epoch", line=i + 1) from None
        if not _epoch_in_range(y, mo, d, h, mi, s):
            raise InputFileError(path, "record epoch out of range", line=i + 1)
        vals = [_num(line[first_col + 19 * k:first_col + 19 * (k + 1)], path, i + 1, sv)
                for k in range(3)]
        for j in range(1, nl):
            cl = lines[i + j]
            if version >= 3 and cl[:1] not in (" ", ""):
                raise InputFileError(path, f"record of {sv} cut short", line=i + j + 1)
            vals.extend(_num(cl[cont_col + 19 * k:cont_col + 19 * (k + 1)], path, i + j + 1, sv)
                        for k in range(4))
        t_epoch = float(calendar_to_gps_s(y, mo, d, h, mi, s))
        rec = {"sv_id": sv, "gnss": sysl, "_line": i + 1,
               "af0": vals[0], "af1": vals[1], "af2": vals[2]}
        if sysl == "R":
            rec.update(zip(_GLONASS_NAMES, vals[3:]))
            if not all(np.isfinite(rec[k]) for k in _GLONASS_NAMES[:3] + _GLONASS_NAMES[4:7]
                       + _GLONASS_NAMES[8:11]):
                raise InputFileError(path, f"record of {sv} lacks its state vector", line=i + 1)
            r_km = np.sqrt(rec["x_km"] ** 2 + rec["y_km"] ** 2 + rec["z_km"] ** 2)
            v_kmps = np.sqrt(rec["vx_kmps"] ** 2 + rec["vy_kmps"] ** 2 + rec["vz_kmps"] ** 2)
            if not (GLONASS_RADIUS_KM[0] <= r_km <= GLONASS_RADIUS_KM[1] and v_kmps < 10.0):
                raise InputFileError(path, f"state vector of {sv} is no GLONASS orbit (radius "
                                           f"{r_km:.0f} km, speed {v_kmps:.2f} km/s)", line=i + 2)
            ch = rec["channel"]
            if not (np.isfinite(ch) and ch == round(ch) and -7 <= ch <= 13):
                raise InputFileError(path, f"GLONASS frequency number {ch!r} of {sv} is not "
                                           "an integer in -7..13", line=i + 3, field=sv)
            # t_b is UTC(SU): the file's leap seconds, else the table's
            rec["toe_gps_s"] = t_epoch + (leap if leap is not None
                                          else float(gps_minus_utc_s(t_epoch)))
            glonass.append(rec)
        else:
            rec["toc_sys_s"] = t_epoch
            rec.update(zip(_ORBIT_NAMES, vals[3:]))
            if not np.isfinite(rec["sqrt_a"]) or not np.isfinite(rec["toe_sow"]):
                raise InputFileError(path, f"record of {sv} lacks sqrt(A) or toe", line=i + 1)
            kepler.append(rec)
        i += nl
    return kepler, glonass


_DTYPES = {"sv_id": "U3", "gnss": "U1", "healthy": bool, "_line": np.int64,
           "channel": np.int64}


def _empty_table(cols: list[str]) -> Columns:
    """The table of a file without records, with the dtypes a non-empty one has."""
    return Columns({c: np.zeros(0, dtype=_DTYPES.get(c, np.float64)) for c in cols + ["_line"]})


def _records(recs: list[dict]) -> Columns:
    """Records (dicts) as columns, in order of first appearance of each key; a key a record
    lacks is NaN there."""
    keys = list(dict.fromkeys(k for r in recs for k in r))
    out = Columns()
    for k in keys:
        vals = [r.get(k, np.nan) for r in recs]
        out[k] = (np.array(vals, dtype=str) if isinstance(vals[0], str)
                  else np.array(vals, dtype=np.float64 if k != "_line" else np.int64))
    return out


def _drop_duplicates(tab: Columns, keys: list[str], report: dict) -> Columns:
    keep = ~tab.duplicated(keys)
    if not keep.all():
        report["duplicate_records"] = report.get("duplicate_records", 0) + int((~keep).sum())
        tab = tab.where(keep)
    return tab.sorted_by("sv_id", "toe_gps_s")


def _nan_to(a: np.ndarray, value: float) -> np.ndarray:
    return np.where(np.isnan(a), value, a)


def _kepler_table(parts: list[Columns], report: dict) -> Columns:
    if not parts:
        return _empty_table(KEPLER_COLUMNS)
    tab = Columns.concat(parts)
    for k in _ORBIT_NAMES:   # a name no record reached (a short last line) is NaN throughout
        if k not in tab:
            tab[k] = np.full(len(tab), np.nan)
    g = tab["gnss"]
    is_c = g == "C"
    # toc/toe in the satellite's own time scale -> GPS time
    offs = np.where(is_c, GPS_BDS_OFFSET_S, 0.0)
    toc_sys = tab["toc_sys_s"]
    # toe is seconds of the system's week; anchor it to the week holding toc (robust to
    # week-number conventions and roll-overs: toe and toc lie within hours of each other).
    # Calendar seconds of a BDT epoch counted from 1980-01-06 put BDT week starts on
    # multiples of a week too, since BDT week 0 began on a Sunday (2006-01-01).
    toe = tab["toe_sow"]
    toe_cont = np.floor(toc_sys / SECONDS_PER_WEEK) * SECONDS_PER_WEEK + toe
    toe_cont += SECONDS_PER_WEEK * np.round((toc_sys - toe_cont) / SECONDS_PER_WEEK)
    tab["toc_gps_s"] = toc_sys + offs
    tab["toe_gps_s"] = toe_cont + offs
    tab["tgd_s"] = _nan_to(np.where(g == "E", tab["tgd2"], tab["tgd1"]), 0.0)
    tab["healthy"] = _nan_to(tab["health"], 0.0) == 0
    tab = _drop_duplicates(tab, ["sv_id", "toe_gps_s", "toc_gps_s", "iode"], report)
    fits = consistent_kepler_records(tab)
    if not fits.all():
        report["inconsistent_records"] = int((~fits).sum())
        tab = tab.where(fits)
    return tab.select(KEPLER_COLUMNS + ["_line"])


def _glonass_table(parts: list[Columns], report: dict) -> Columns:
    if not parts:
        return _empty_table(GLONASS_COLUMNS)
    rec = Columns.concat(parts)
    for k in _GLONASS_NAMES:
        if k not in rec:
            rec[k] = np.full(len(rec), np.nan)
    out = Columns({"sv_id": rec["sv_id"], "gnss": rec["gnss"],
                   "toe_gps_s": rec["toe_gps_s"].astype(np.float64),
                   "clock_bias_s": rec["af0"], "rel_freq_bias": rec["af1"],
                   "frame_time_s": rec["af2"]})
    for axis in "xyz":
        out[f"{axis}_m"] = rec[f"{axis}_km"] * 1e3
        out[f"v{axis}_mps"] = rec[f"v{axis}_kmps"] * 1e3
        out[f"a{axis}_mps2"] = _nan_to(rec[f"a{axis}_kmps2"] * 1e3, 0.0)
    out["channel"] = rec["channel"].astype(np.float64).astype(np.int64)
    out["age_days"] = _nan_to(rec["age_days"], 0.0)
    out["healthy"] = _nan_to(rec["health"], 0.0) == 0
    out["_line"] = rec["_line"].astype(np.int64)
    out = _drop_duplicates(out, ["sv_id", "toe_gps_s"], report)
    fits = consistent_glonass_records(out)
    if not fits.all():
        report["inconsistent_records"] = report.get("inconsistent_records", 0) + int((~fits).sum())
        out = out.where(fits)
    return out.select(GLONASS_COLUMNS + ["_line"])


def read_rinex_nav(paths) -> NavData:
    """Read and merge one or more RINEX navigation files (path or list of paths)."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    iono: dict = {}
    report: dict = {}
    kepler: list[Columns] = []
    glonass: list[Columns] = []
    for p in paths:
        k, g = _read_one(p, iono, report)
        kepler += [k] if k is not None else []
        glonass += [g] if g is not None else []
    names = tuple(map(str, paths))
    return NavData(_kepler_table(kepler, report), iono, report, names,
                   _glonass_table(glonass, report))
