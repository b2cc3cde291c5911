"""Fast RINEX 2.11 and 3.0x observation reader (fixed-width slicing over a byte matrix, numpy).

RINEX 3 records start with the satellite (``G05  20604864.859 ...``) under ``>`` epoch lines.
RINEX 2 epoch lines list the satellites (12 per line, continuation lines indented 32
columns) and each satellite's record follows in that order, five observations per line
(more types continue on the next lines); its two-letter types (``C1 L1 S1 D1 P2``) are
mapped to RINEX 3 codes (``C1C L1C S1C D1C C2P``: C/A for C1 and the band-1 L/D/S, P for
P1/P2). A blank system letter is GPS. Both give one table of the preferred code per system.

What raises and what is a counted skip (``RinexObs.report``):

- Structural damage raises ``InputFileError(path, reason, line=N)``: no ``END OF HEADER``, a
  malformed ``SYS / # / OBS TYPES`` or ``# / TYPES OF OBSERV`` code, an unreadable epoch line,
  a body line that is neither an epoch line nor a satellite record (garbled), a numeric field
  that is not F14.3 (garbled, a blank inside the number, or truncated inside a value), an
  unsupported time system, an empty body; RINEX 2 also: a satellite list that is not
  letter + two digits, and a file that ends inside an epoch's records (RINEX 2 has no record
  marker to resynchronise on).
- Missing or duplicated content is skipped and counted: blank/zero pseudorange
  (``missing_pseudorange``), blank or NaN C/N0 (``missing_cn0``), a satellite listed twice in
  one epoch (``duplicate_satellite``), an epoch repeating the previous time
  (``duplicate_epoch``) or earlier than it (``epoch_out_of_order``; the earlier epoch is dropped
  so time stays increasing), event records (``event_records``: flags 2-5 carry header-like
  lines, whose epoch may be blank, and flag 6 cycle-slip records), satellites of a system
  with no usable code observation or not declared in the header (``no_code_<S>``,
  ``undeclared_system``), RINEX 3 epoch lines whose satellite count differs from the records
  that follow (``epoch_count_mismatch``; records are read up to the next epoch line), systems
  not requested (``not_requested``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..columns import Columns, distinct
from ..constants import GPS_BDS_OFFSET_S
from ..errors import InputFileError
from ..timescales import calendar_to_gps_s

# Code preference per system (first present wins); S/D/L use the same band+attribute.
CODE_PREFERENCE = {
    "G": ("C1C",), "R": ("C1C",), "E": ("C1C", "C1X", "C1B"), "J": ("C1C",),
    "C": ("C2I", "C1I"), "S": ("C1C",), "I": ("C5A",),
}
_OBS_CODE_RE = re.compile(r"^[CLDSIX][1-9][A-Z]$")
_V2_TYPE_RE = re.compile(r"^[CPLDS][125678]$")
_FIELD_W = 16   # F14.3 + LLI + SSI
_V2_LINE_W = 80
_V2_PER_LINE = 5
_V2_SATS_PER_LINE = 12
# RINEX 2 file system letter -> the systems its records may carry (M: mixed)
_V2_SYSTEMS = {"G": "G", " ": "G", "R": "R", "S": "S", "E": "E", "M": "GRSEJC"}
_SYSTEM_TIME = {"G": "GPS", "R": "GLO", "E": "GAL", "C": "BDT", "J": "QZS"}


@dataclass
class RinexObs:
    """Parsed observations: ``data`` (:class:`~..columns.Columns`: time_gps_s, sv_id, gnss,
    pseudorange_m, cn0_dbhz, doppler_hz, carrier_cyc; a DataFrame given is read into
    Columns), ``header`` dict (``codes``: the code read per system), ``report`` dict of
    counted skips, ``path``. ``table`` is ``data`` as a DataFrame."""

    data: Columns
    header: dict
    report: dict = field(default_factory=dict)
    path: str = ""

    def __post_init__(self):
        self.data = Columns.of(self.data)

    @property
    def table(self):
        """The observations as a DataFrame (imports pandas)."""
        return self.data.frame()


def rinex2_code(obs_type: str) -> str:
    """A RINEX 2 observation type ('C1', 'P2', 'L1', 'S5') as a RINEX 3 code ('C1C', 'C2P',
    'L1C', 'S5X'): C/A for C1 and band-1 phase/Doppler/SNR, P for P1/P2 and band 2, X
    (combined tracking) for the other bands."""
    kind, band = obs_type[0], obs_type[1]
    if kind == "P":
        return f"C{band}P"
    if band == "1":
        return f"{kind}1C"
    if band == "2":
        return f"{kind}2{'C' if kind == 'C' else 'P'}"
    return f"{kind}{band}X"


def _label_lines(lines: list[bytes], path):
    """(index, text, label) of each header line up to END OF HEADER; raises if absent."""
    for i, raw in enumerate(lines):
        line = raw.decode("ascii", errors="replace").rstrip("\r\n")
        label = line[60:].strip()
        yield i, line, label
        if label == "END OF HEADER":
            return
    raise InputFileError(path, "no END OF HEADER")


def _parse_version_line(line: str, path) -> float:
    if line[60:].strip() != "RINEX VERSION / TYPE":
        raise InputFileError(path, "first line is not RINEX VERSION / TYPE", line=1)
    try:
        version = float(line[:9])
    except ValueError:
        raise InputFileError(path, "unreadable RINEX version", line=1) from None
    if not (2.0 <= version < 4.0):
        raise InputFileError(path, f"RINEX version {version} not supported (2.1x and 3.0x)",
                             line=1)
    if line[20:21] != "O":
        raise InputFileError(path, "not an observation file", line=1)
    return version


def _common_header_line(hdr: dict, i: int, line: str, label: str, path) -> None:
    if label == "APPROX POSITION XYZ":
        try:
            hdr["approx_xyz"] = np.array([float(line[k:k + 14]) for k in (0, 14, 28)])
        except ValueError:
            raise InputFileError(path, "unreadable APPROX POSITION XYZ", line=i + 1) from None
    elif label == "TIME OF FIRST OBS":
        hdr["time_system"] = line[48:51].strip() or None
    elif label == "LEAP SECONDS":
        try:
            hdr["leap_seconds"] = int(line[:6])
        except ValueError:
            pass


def _parse_header(lines: list[bytes], path) -> tuple[dict, int]:
    hdr: dict = {"obs_types": {}, "time_system": None, "approx_xyz": None, "version": None,
                 "leap_seconds": None}
    first = lines[0].decode("ascii", errors="replace").rstrip("\r\n")
    hdr["version"] = _parse_version_line(first, path)
    v2 = hdr["version"] < 3.0
    v2_types: list[str] = []
    v2_n = 0
    pending_sys = None
    pending_n = 0
    for i, line, label in _label_lines(lines, path):
        if label == "END OF HEADER":
            if v2:
                if not v2_types:
                    raise InputFileError(path, "no # / TYPES OF OBSERV in header", line=i + 1)
                if len(v2_types) != v2_n:
                    raise InputFileError(path, f"{len(v2_types)} observation types listed, "
                                               f"{v2_n} declared", field="# / TYPES OF OBSERV")
                systems = _V2_SYSTEMS.get(first[40:41] or " ")
                if systems is None:
                    raise InputFileError(path, f"unknown satellite system '{first[40:41]}'",
                                         line=1)
                codes = [rinex2_code(t) for t in v2_types]
                hdr["obs_types"] = {s: codes for s in systems}
                hdr["rinex2_types"] = v2_types
                if hdr["time_system"] is None:
                    hdr["time_system"] = _SYSTEM_TIME.get(systems, "GPS")
            elif not hdr["obs_types"]:
                raise InputFileError(path, "no SYS / # / OBS TYPES in header", line=i + 1)
            return hdr, i + 1
        _common_header_line(hdr, i, line, label, path)
        if v2 and label == "# / TYPES OF OBSERV":
            if line[:6].strip():
                try:
                    v2_n = int(line[:6])
                except ValueError:
                    raise InputFileError(path, "unreadable number of observation types",
                                         line=i + 1) from None
            for t in line[6:60].split():
                if not _V2_TYPE_RE.match(t):
                    raise InputFileError(path, f"unknown observation type '{t}'", line=i + 1,
                                         field="# / TYPES OF OBSERV")
                v2_types.append(t)
            if len(v2_types) > v2_n:
                raise InputFileError(path, f"more observation types than declared ({v2_n})",
                                     line=i + 1)
        elif not v2 and label == "SYS / # / OBS TYPES":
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
    raise AssertionError("unreachable")  # _label_lines raises without END OF HEADER


def _time_system_offset(hdr: dict, path) -> float:
    """Seconds to add to epochs to get GPS time."""
    ts = hdr["time_system"]
    if ts is None:
        # RINEX 3: defaults to the system of a single-system file, GPS for mixed
        systems = list(hdr["obs_types"])
        ts = _SYSTEM_TIME.get(systems[0], "GPS") if len(systems) == 1 else "GPS"
        hdr["time_system"] = ts
    if ts in ("GPS", "GAL", "QZS", "IRN"):
        return 0.0
    if ts == "BDT":
        return GPS_BDS_OFFSET_S
    if ts in ("GLO", "UTC") and hdr.get("leap_seconds") is not None:
        return float(hdr["leap_seconds"]) - (3 * 3600.0 if ts == "GLO" else 0.0)
    raise InputFileError(path, f"time system '{ts}' needs LEAP SECONDS in the header",
                         field="TIME OF FIRST OBS")


_ALLOWED = np.zeros(256, dtype=bool)
for _ch in b"0123456789 -.":
    _ALLOWED[_ch] = True


# Byte classes of the vectorised parsers: a field's class string names its layout, and a
# base-5 number of it (exact in float64 up to 22 bytes) tells the accepted layouts apart.
_DIG, _BLANK, _MINUS, _POINT = 1, 2, 3, 4        # any other byte: 0


def _byte_classes(sub: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(class of each byte, its digit value or 0) of a uint8 array."""
    d = sub - np.uint8(48)
    dig = d < 10
    cls = (dig.view(np.uint8) | ((sub == 32).view(np.uint8) << 1)
           | ((sub == 45).view(np.uint8) * np.uint8(3)) | ((sub == 46).view(np.uint8) << 2))
    return cls, d * dig


def _layout_keys(layouts) -> np.ndarray:
    """The keys (:func:`_keys`) of class strings (sequences of the classes above)."""
    return np.array([float(np.dot(np.asarray(c, np.float64), 5.0 ** np.arange(len(c))))
                     for c in layouts])


def _keys(cls: np.ndarray) -> np.ndarray:
    """The key of each row of a class array (n, w)."""
    return cls.astype(np.float64) @ (5.0 ** np.arange(cls.shape[1]))


def _digits_value(dv: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The integer of each row's digits (n, w) as float64: exact below 2**53."""
    return dv.astype(np.float64) @ weights


# F14.3 as written: [blanks][-]digits.ddd (digits may be none), or 14 blanks
_F14_LAYOUTS = [(_BLANK,) * a + (_MINUS,) * m + (_DIG,) * (10 - a - m) + (_POINT,) + (_DIG,) * 3
                for a in range(11) for m in (0, 1) if a + m <= 10]
_F14_LAYOUTS.append((_BLANK,) * 14)
_F14_ORDER = np.argsort(_layout_keys(_F14_LAYOUTS))
_F14_KEYS = _layout_keys(_F14_LAYOUTS)[_F14_ORDER]
_F14_NEG = np.array([_MINUS in c for c in _F14_LAYOUTS])[_F14_ORDER]
_F14_BLANK = np.array([c[10] == _BLANK for c in _F14_LAYOUTS])[_F14_ORDER]
_F14_WEIGHTS = np.array([10.0 ** k for k in range(12, 2, -1)] + [0.0, 100.0, 10.0, 1.0])


def _f14_3_fast(sub: np.ndarray) -> np.ndarray | None:
    """F14.3 fields (n, 14) as float64 (NaN when blank), or None when a field is neither
    blank nor ``[blanks][-]digits.ddd``: exactly the fields :func:`_fields_to_float` reads,
    and the same values (the integer of the digits, exact, over 1000: correctly rounded)."""
    cls, dv = _byte_classes(sub)
    key = _keys(cls)
    at = np.minimum(np.searchsorted(_F14_KEYS, key), len(_F14_KEYS) - 1)
    if not (_F14_KEYS[at] == key).all():    # another layout: the text parser's turn
        return None
    value = _digits_value(dv, _F14_WEIGHTS) / 1000.0
    value = np.where(_F14_NEG[at], -value, value)
    value[_F14_BLANK[at]] = np.nan
    return value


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
    fast = _f14_3_fast(sub)
    if fast is not None:
        return fast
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


def _byte_matrix(body: list[bytes], min_width: int) -> np.ndarray:
    """Lines as a blank-padded (n, W) uint8 matrix."""
    arr = np.array(body, dtype=bytes)
    if arr.dtype.itemsize < min_width:
        arr = arr.astype(f"S{min_width}")
    mat = arr.view(np.uint8).reshape(len(body), arr.dtype.itemsize)
    mat[mat == 0] = 32          # NUL (the padding among them) -> blank
    return mat


def _check_dates(fields: np.ndarray, line_no: np.ndarray, path) -> None:
    """Calendar fields (year, month, day, hour, minute, second) in range, else raise."""
    bad = ((fields[:, 1] < 1) | (fields[:, 1] > 12) | (fields[:, 2] < 1) | (fields[:, 2] > 31)
           | (fields[:, 3] > 23) | (fields[:, 4] > 59) | (fields[:, 5] >= 61)
           | (fields[:, 3] < 0) | (fields[:, 4] < 0) | (fields[:, 5] < 0))
    if bad.any():
        raise InputFileError(path, "epoch date out of range",
                             line=int(line_no[np.flatnonzero(bad)[0]]))


@dataclass
class _Records:
    """One logical row per satellite record: ``mat`` (R, W) bytes whose field k starts at
    ``field_start[k]`` and lies on line ``line[r] + field_line[k]``; system letter and PRN
    bytes per record; the epoch index of each record; epoch times and which are kept."""

    mat: np.ndarray
    line: np.ndarray
    field_start: np.ndarray
    field_line: np.ndarray
    system: np.ndarray
    prn: np.ndarray
    epoch: np.ndarray
    times: np.ndarray


def _keep_increasing(times: np.ndarray, keep: np.ndarray, skip) -> None:
    """Drop (in ``keep``) epochs repeating the previous kept time or earlier than it.

    The previous kept time is the largest of all earlier candidates' (one that was dropped
    was not above it), so one running maximum decides every epoch."""
    idx = np.flatnonzero(keep)
    if len(idx) < 2:
        return
    t = times[idx]
    last = np.maximum.accumulate(t)[:-1]
    repeat = np.concatenate(([False], t[1:] == last))
    earlier = np.concatenate(([False], t[1:] < last))
    keep[idx[repeat | earlier]] = False
    # counted in the order the first of each kind appears, as one by one
    counts = [(int(np.argmax(m)), k, int(m.sum())) for m, k in
              ((repeat, "duplicate_epoch"), (earlier, "epoch_out_of_order")) if m.any()]
    for _, k, n in sorted(counts):
        skip(k, n)


def _uint_layouts(w: int):
    """Class strings of a right-aligned unsigned integer of ``w`` bytes (one digit at least)."""
    return [(_BLANK,) * a + (_DIG,) * (w - a) for a in range(w)]


# an epoch line '> yyyy mm dd hh mm ss.sssssss  f nnn': its integers' (start, width)
_V3_EPOCH_INTS = [(2, 4), (7, 2), (10, 2), (13, 2), (16, 2), (29, 3), (32, 3)]
_V3_EPOCH_KEYS = {w: np.sort(_layout_keys(_uint_layouts(w))) for w in (2, 3, 4)}
_V3_SECONDS_KEYS = np.sort(_layout_keys(
    [c + (_POINT,) + (_DIG,) * 7 for c in _uint_layouts(3)]))
_V3_SECONDS_WEIGHTS = np.array([1e9, 1e8, 1e7, 0.0, 1e6, 1e5, 1e4, 1e3, 1e2, 1e1, 1.0])


def _in_sorted(keys: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    """Which ``keys`` are among the sorted ``allowed``."""
    at = np.minimum(np.searchsorted(allowed, keys), len(allowed) - 1)
    return allowed[at] == keys


def _v3_epoch_lines(em: np.ndarray):
    """(calendar fields (n, 6), flags, satellite counts, which lines have the plain layout)
    of epoch lines (n, W) bytes. The plain layout has every number right-aligned in its
    columns, the seconds with seven decimals; the numbers of the others are left for the
    text parser (and their values here are meaningless). The values are those ``int`` and
    ``float`` give: the seconds are the integer of their digits over 10**7, both exact, so
    correctly rounded."""
    if em.shape[1] < 35:
        em = np.hstack([em, np.full((len(em), 35 - em.shape[1]), 32, dtype=np.uint8)])
    cls, dv = _byte_classes(np.ascontiguousarray(em[:, :35]))
    plain = _in_sorted(_keys(cls[:, 18:29]), _V3_SECONDS_KEYS)
    ints = []
    for start, w in _V3_EPOCH_INTS:
        plain &= _in_sorted(_keys(cls[:, start:start + w]), _V3_EPOCH_KEYS[w])
        ints.append(_digits_value(dv[:, start:start + w], 10.0 ** np.arange(w - 1, -1, -1)))
    fields = np.empty((len(em), 6), dtype=np.float64)
    for i in range(5):
        fields[:, i] = ints[i]
    fields[:, 5] = _digits_value(dv[:, 18:29], _V3_SECONDS_WEIGHTS) / 1e7
    return fields, ints[5].astype(np.int64), ints[6].astype(np.int64), plain


def _body_v3(body: list[bytes], line_no: np.ndarray, n_types_max: int, offset_s: float,
             path, skip) -> _Records:
    mat = _byte_matrix(body, 3)
    is_epoch = mat[:, 0] == ord(">")
    if not is_epoch[0]:
        raise InputFileError(path, "first body line is not an epoch line ('>')",
                             line=int(line_no[0]))
    epoch_rows = np.flatnonzero(is_epoch)
    ep_keep = np.ones(len(epoch_rows), dtype=bool)
    special = np.zeros(len(body), dtype=bool)
    fields, flags, counts, plain = _v3_epoch_lines(mat[epoch_rows])
    for j in np.flatnonzero(~plain):   # another layout: read as text (or raise)
        r = epoch_rows[j]
        s = body[r]
        try:
            flags[j], counts[j] = int(s[29:32]), int(s[32:35])
            if flags[j] <= 1 or flags[j] == 6 or s[2:29].strip():
                fields[j] = (int(s[2:6]), int(s[7:9]), int(s[10:12]), int(s[13:15]),
                             int(s[16:18]), float(s[18:29]))
            else:                   # event epochs 2-5 may leave the time blank
                fields[j] = (1980, 1, 6, 0, 0, 0.0)
        except ValueError:
            raise InputFileError(path, "unreadable epoch line", line=int(line_no[r])) from None
    _check_dates(fields, line_no[epoch_rows], path)
    ep_time = calendar_to_gps_s(*fields.T) + offset_s
    # event records (flags 2..5 carry header-like lines, 6 cycle-slip records): skip them
    for j in np.flatnonzero(flags > 1):
        r = epoch_rows[j]
        special[r + 1:r + 1 + counts[j]] = True
        ep_keep[j] = False
        skip("event_records")
    _keep_increasing(ep_time, ep_keep, skip)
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
    k = np.arange(n_types_max)
    return _Records(m, ln, 3 + _FIELD_W * k, np.zeros(n_types_max, dtype=np.int64), sysc,
                    m[:, 1:3].copy(), ep_idx[rows], ep_time)


_DIGIT = np.zeros(256, dtype=bool)
_DIGIT[48:58] = True


def _v2_epoch_line(s: bytes) -> tuple[int, int] | None:
    """(flag, satellite count) if ``s`` has the shape of a RINEX 2 epoch line, else None."""
    if len(s) < 32 or s[28:29] not in b"0123456" or not s[29:32].strip().isdigit():
        return None
    if s[0:1] != b" " or s[3:4] != b" " or s[6:7] != b" " or s[9:10] != b" ":
        return None
    return int(s[28:29]), int(s[29:32])


def _body_v2(body: list[bytes], line_no: np.ndarray, n_types: int, offset_s: float, path,
             skip) -> _Records:
    n_cont = -(-n_types // _V2_PER_LINE)                 # lines per satellite record
    n = len(body)
    ep_fields, ep_lines, ep_flags = [], [], []
    rec_first, rec_sat, rec_epoch = [], [], []
    i = 0
    while i < n:
        s = body[i]
        if not s.strip():               # blank lines between epochs (or trailing) carry nothing
            i += 1
            continue
        head = _v2_epoch_line(s)
        if head is None:
            raise InputFileError(path, "unreadable epoch line (or a satellite record where an "
                                       "epoch line belongs)", line=int(line_no[i]))
        flag, count = head
        if 2 <= flag <= 5:              # header-like records follow: skip them
            if i + 1 + count > n:
                raise InputFileError(path, f"file ends inside the event records of the epoch "
                                           f"at line {int(line_no[i])}", line=int(line_no[-1]))
            skip("event_records")
            i += 1 + count
            continue
        try:
            yy = int(s[1:3])
            fields = (yy + (2000 if yy < 80 else 1900), int(s[4:6]), int(s[7:9]),
                      int(s[10:12]), int(s[13:15]), float(s[15:26]))
        except ValueError:
            raise InputFileError(path, "unreadable epoch line", line=int(line_no[i])) from None
        n_sat_lines = max(-(-count // _V2_SATS_PER_LINE), 1)
        if i + n_sat_lines + count * n_cont > n:
            raise InputFileError(path, f"file ends inside the epoch at line {int(line_no[i])} "
                                       f"({count} satellites of {n_cont} line(s) each)",
                                 line=int(line_no[-1]))
        sats = b""
        for k in range(n_sat_lines):
            t = body[i + k]
            if k and t[:32].strip():
                raise InputFileError(path, "satellite list continuation line must start with "
                                           "32 blanks", line=int(line_no[i + k]))
            sats += t[32:68].ljust(36)
        sats = sats[:3 * count]
        first = i + n_sat_lines
        if flag == 6:                   # cycle-slip records: same layout, not observations
            skip("event_records")
        else:
            ep_fields.append(fields)
            ep_lines.append(i)
            ep_flags.append(flag)
            rec_first.append(first + n_cont * np.arange(count))
            rec_sat.append(sats)
            rec_epoch.append(np.full(count, len(ep_fields) - 1))
        i = first + count * n_cont
    if not ep_fields:
        raise InputFileError(path, "no observation epochs after the header",
                             line=int(line_no[0]) - 1)
    fields = np.array(ep_fields, dtype=np.float64)
    _check_dates(fields, line_no[np.array(ep_lines)], path)
    ep_time = calendar_to_gps_s(*fields.T) + offset_s
    ep_keep = np.ones(len(ep_time), dtype=bool)
    _keep_increasing(ep_time, ep_keep, skip)
    first = np.concatenate(rec_first).astype(np.int64)
    epoch = np.concatenate(rec_epoch).astype(np.int64)
    sat = np.frombuffer(b"".join(rec_sat), dtype=np.uint8).reshape(-1, 3).copy()
    sysc = np.where(sat[:, 0] == 32, ord("G"), sat[:, 0]).astype(np.uint8)
    prn_ok = ((sat[:, 1] == 32) | _DIGIT[sat[:, 1]]) & _DIGIT[sat[:, 2]]
    bad = ~(((sysc >= 65) & (sysc <= 90)) & prn_ok)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InputFileError(path, f"garbled satellite '{sat[k].tobytes().decode('ascii', 'replace')}'"
                                   " in the epoch's satellite list",
                             line=int(line_no[ep_lines[epoch[k]]]))
    keep = ep_keep[epoch]
    first, epoch, sysc, sat = first[keep], epoch[keep], sysc[keep], sat[keep]
    # one logical row per record: its n_cont lines side by side, each padded to 80 columns
    lines = _byte_matrix(body, _V2_LINE_W)[:, :_V2_LINE_W]
    mat = np.concatenate([lines[first + k] for k in range(n_cont)], axis=1) if len(first) \
        else np.zeros((0, _V2_LINE_W * n_cont), dtype=np.uint8)
    k = np.arange(n_types)
    return _Records(mat, line_no[first], _V2_LINE_W * (k // _V2_PER_LINE)
                    + _FIELD_W * (k % _V2_PER_LINE), k // _V2_PER_LINE, sysc, sat[:, 1:3],
                    epoch, ep_time)


_KINDS = (("pseudorange_m", "C"), ("cn0_dbhz", "S"), ("doppler_hz", "D"), ("carrier_cyc", "L"))


def _field_bytes(mat: np.ndarray, rows, start: int) -> np.ndarray:
    """The 14 bytes of the field at ``start`` of ``mat``'s rows ``rows`` (a slice or
    indices), blank where the lines end before it."""
    sub = np.ascontiguousarray(mat[rows, start:start + 14])
    if sub.shape[1] < 14:
        sub = np.hstack([sub, np.full((len(sub), 14 - sub.shape[1]), 32, dtype=np.uint8)])
    return sub


def _observation_values(rec: _Records, rows: np.ndarray, plan, codes: dict, path):
    """The four observation columns (``_KINDS``) of the records ``rows`` (whose systems are
    those of ``plan``), each field read once for all systems that have it at one place;
    the text parser's checks and messages (system by system, in ``_KINDS`` order) where a
    field has another form than F14.3 or blank."""
    sysc = rec.system[rows]
    out = {}
    for name, kind in _KINDS:
        col = np.full(len(rows), np.nan)
        places: dict = {}        # field start -> systems that have this observation there
        for sys_b, types in plan:
            c2 = kind + codes[chr(sys_b)][1:]
            if c2 in types:
                places.setdefault(int(rec.field_start[types.index(c2)]), []).append(sys_b)
        for start, systems in places.items():
            if len(systems) == len(plan):
                at = slice(None)
            else:
                member = np.zeros(256, dtype=bool)
                member[systems] = True
                at = np.flatnonzero(member[sysc])
            values = _f14_3_fast(_field_bytes(rec.mat, rows[at], start))
            if values is None:
                return _observation_values_checked(rec, rows, plan, codes, path)
            col[at] = values
        out[name] = col
    return out


def _observation_values_checked(rec: _Records, rows: np.ndarray, plan, codes: dict, path):
    """As :func:`_observation_values`, through :func:`_fields_to_float` system by system
    (which names the first bad field's line)."""
    sysc = rec.system[rows]
    out = {name: np.full(len(rows), np.nan) for name, _ in _KINDS}
    for sys_b, types in plan:
        at = np.flatnonzero(sysc == sys_b)
        ms, lns = rec.mat[rows[at]], rec.line[rows[at]]
        for name, kind in _KINDS:
            c2 = kind + codes[chr(sys_b)][1:]
            if c2 in types:
                k = types.index(c2)
                out[name][at] = _fields_to_float(ms, int(rec.field_start[k]),
                                                 lns + rec.field_line[k], path, c2)
    return out


def _observations(rec: _Records, plan, codes: dict, path, skip) -> Columns:
    """The observations of the systems of ``plan``, by time and then line (the file's order:
    kept epochs are increasing), repeated satellites of an epoch and rows without
    pseudorange or C/N0 dropped and counted."""
    member = np.zeros(256, dtype=bool)
    member[[sys_b for sys_b, _ in plan]] = True
    rows = np.flatnonzero(member[rec.system])
    times = rec.times[rec.epoch[rows]]
    lines = rec.line[rows]
    if not ((np.diff(times) >= 0).all() and (np.diff(lines) > 0).all()):
        rows = rows[np.lexsort((lines, times))]
        times = rec.times[rec.epoch[rows]]
    values = _observation_values(rec, rows, plan, codes, path)
    sysc = rec.system[rows]
    prn = rec.prn[rows]
    prn[prn == 32] = 48
    letters = np.empty((len(rows), 3), dtype=np.uint32)
    letters[:, 0] = sysc
    letters[:, 1:] = prn
    # a satellite twice in one epoch (kept epochs have distinct times): all but the first
    key = ((rec.epoch[rows].astype(np.int64) << 24) | (letters[:, 0].astype(np.int64) << 16)
           | (letters[:, 1].astype(np.int64) << 8) | letters[:, 2])
    order = np.argsort(key, kind="stable")
    dup = np.zeros(len(rows), dtype=bool)
    dup[order[1:][key[order][1:] == key[order][:-1]]] = True
    skip("duplicate_satellite", int(dup.sum()))
    pr = values["pseudorange_m"]
    miss_pr = ~dup & (~np.isfinite(pr) | (pr <= 0))
    skip("missing_pseudorange", int(miss_pr.sum()))
    miss_cn0 = ~dup & ~miss_pr & ~np.isfinite(values["cn0_dbhz"])
    skip("missing_cn0", int(miss_cn0.sum()))
    keep = np.flatnonzero(~dup & ~miss_pr & ~miss_cn0)
    return Columns({
        "time_gps_s": times[keep],
        "sv_id": letters[keep].view("U3").ravel(),
        "gnss": letters[keep, 0].view("U1"),
        **{name: values[name][keep] for name, _ in _KINDS},
    }, len(keep))


def _split_lines(raw: bytes) -> list[bytes]:
    """The file's lines (split at LF) without their trailing CRs. Where every CR ends a line
    (CR LF files) that is ``bytes.splitlines``, one pass, half the cost of splitting and
    stripping each line; a CR elsewhere takes the line by line way."""
    if raw.find(b"\r") < 0:
        return raw.split(b"\n")
    b = np.frombuffer(raw, dtype=np.uint8)
    cr = np.flatnonzero(b == 13)
    if cr[-1] + 1 < len(b) and (b[cr + 1] == 10).all():
        lines = raw.splitlines()
        if raw.endswith(b"\n"):
            lines.append(b"")       # split() gives the empty text after the last LF
        return lines
    return [ln.rstrip(b"\r") for ln in raw.split(b"\n")]


def read_rinex_obs(path, constellations=None, code_preference: dict | None = None) -> RinexObs:
    """Read a RINEX 2.11 or 3.0x observation file into a RinexObs (see module doc for the
    error policy).

    ``constellations``: iterable of system letters to keep (default all with a usable code).
    ``code_preference``: per-system overrides of :data:`CODE_PREFERENCE` (e.g.
    ``{"G": ("C5X",)}`` for GPS L5). Times are converted to continuous GPS seconds from the
    header's time system.
    """
    path = Path(path)
    raw = path.read_bytes()
    if not raw.strip():
        raise InputFileError(path, "empty file")
    lines = _split_lines(raw)
    hdr, n_hdr = _parse_header(lines, path)
    offset_s = _time_system_offset(hdr, path)
    want = set(constellations) if constellations else None
    prefs = {**CODE_PREFERENCE, **(code_preference or {})}
    report: dict[str, int] = {}

    def skip(key, n=1):
        if n:
            report[key] = report.get(key, 0) + int(n)

    body = lines[n_hdr:]
    # RINEX 3: drop trailing blank lines only (an interior blank line is garbled structure);
    # RINEX 2 records may end in blank lines (all fields of a line missing): the reader
    # counts lines, and skips blank lines where an epoch line may begin
    while hdr["version"] >= 3.0 and body and not body[-1].strip():
        body.pop()
    if not any(ln.strip() for ln in body):
        raise InputFileError(path, "no observation epochs after the header", line=n_hdr)
    line_no = np.arange(len(body)) + n_hdr + 1
    n_types = max(len(t) for t in hdr["obs_types"].values())
    if hdr["version"] < 3.0:
        rec = _body_v2(body, line_no, n_types, offset_s, path, skip)
    else:
        rec = _body_v3(body, line_no, n_types, offset_s, path, skip)

    hdr["codes"] = {}
    plan = []       # the systems read: (system byte, observation types)
    for sys_b in distinct(rec.system):
        s = chr(int(sys_b))
        if s not in hdr["obs_types"]:
            skip("undeclared_system", int(np.sum(rec.system == sys_b)))
            continue
        if want is not None and s not in want:
            skip("not_requested", int(np.sum(rec.system == sys_b)))
            continue
        types = hdr["obs_types"][s]
        code = next((c for c in prefs.get(s, ("C1C",)) if c in types), None)
        if code is None:
            skip(f"no_code_{s}", int(np.sum(rec.system == sys_b)))
            continue
        hdr["codes"][s] = code
        plan.append((int(sys_b), types))
    if not plan:
        obs = Columns({"time_gps_s": np.zeros(0), "sv_id": np.zeros(0, "U3"),
                       "gnss": np.zeros(0, "U1"), "pseudorange_m": np.zeros(0),
                       "cn0_dbhz": np.zeros(0), "doppler_hz": np.zeros(0),
                       "carrier_cyc": np.zeros(0)})
    else:
        obs = _observations(rec, plan, hdr["codes"], path, skip)
    hdr["n_epochs"] = int(len(distinct(rec.epoch))) if len(rec.epoch) else 0
    return RinexObs(data=obs, header=hdr, report=report, path=str(path))
