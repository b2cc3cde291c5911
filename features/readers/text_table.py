"""Delimited text tables with a header line, read strictly: every line has as many fields as
the header (else the line is named), columns are found by name, numbers are checked."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputFileError
from ..lazy import lazy_module

pd = lazy_module("pandas")


def delimited_rows(path, sep: str) -> tuple[list[str], np.ndarray, pd.DataFrame]:
    """(header names, line numbers, body as a string DataFrame) of a delimited text file with
    a header line. Split by hand, not with a CSV parser: no quoting across fields (a stray
    '"' must not join lines) and a line with more or fewer fields than the header is named.
    Surrounding double quotes of a field are removed."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputFileError(path, f"not UTF-8 text ({exc.reason})") from None
    if not text.strip():
        raise InputFileError(path, "empty file")
    lines = [ln[:-1] if ln.endswith("\r") else ln for ln in text.split("\n")]
    header = [unquote(h) for h in lines[0].split(sep)]
    if len(header) < 2:
        raise InputFileError(path, f"first line is not a '{sep}'-separated header", line=1)
    body = [(i + 1, ln.split(sep)) for i, ln in enumerate(lines[1:], 1) if ln.strip()]
    for ln_no, parts in body:
        if len(parts) != len(header):
            raise InputFileError(path, f"line has {len(parts)} fields, the header "
                                       f"{len(header)}", line=ln_no)
    if not body:
        raise InputFileError(path, "no data rows")
    line_no = np.array([r[0] for r in body], dtype=np.int64)
    df = pd.DataFrame([[unquote(p) for p in r[1]] for r in body], columns=range(len(header)),
                      dtype=object)
    return header, line_no, df


def unquote(s: str) -> str:
    """``s`` without surrounding blanks and double quotes."""
    s = s.strip()
    return s[1:-1] if len(s) >= 2 and s[0] == s[-1] == '"' else s


def column_index(header: list[str], key: str, path) -> int:
    """Index of the header column named ``key`` or whose name starts with ``key + ' '`` or
    holds ``(key)``."""
    for k, c in enumerate(header):
        if c == key or c.startswith(key + " ") or f"({key})" in c:
            return k
    raise InputFileError(path, f"no column for '{key}' in the header", line=1, field=key)


def numeric_column(df: pd.DataFrame, k: int, name: str, line_no, path, integer: bool = False,
                   allow_nan: bool = False) -> np.ndarray:
    """Column ``k`` of ``df`` as float64. InputFileError naming the line and ``name`` for a
    value that is not a finite number (not an integer with ``integer``); with ``allow_nan``
    the literal 'nan' passes as NaN."""
    raw = df[k].str.strip()
    s = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=np.float64)
    bad = ~np.isfinite(s)
    if allow_nan:
        bad &= ~raw.str.lower().eq("nan").to_numpy()
    if integer:
        bad |= np.isfinite(s) & (s != np.round(s))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        what = "an integer" if integer and np.isfinite(s[i]) else "a finite number"
        raise InputFileError(path, f"'{raw.iloc[i]}' is not {what}", line=int(line_no[i]),
                             field=name)
    return s


def headerless_numbers(path, n_fields: int, columns: tuple[int, ...] | None = None,
                       empty: str = "no rows") -> tuple[np.ndarray, np.ndarray]:
    """(values, line numbers) of a comma-separated text file without a header, every
    non-blank line holding exactly ``n_fields`` fields, the ``columns`` kept (all by default)
    finite numbers; else ``InputFileError`` naming the line (``empty``: the message for a file
    without rows)."""
    path = Path(path)
    keep = tuple(range(n_fields)) if columns is None else columns
    text = path.read_text(encoding="ascii", errors="replace")
    rows, line_no = [], []
    for i, ln in enumerate(text.splitlines()):
        if not ln.strip():
            continue
        parts = ln.split(",")
        if len(parts) != n_fields:
            raise InputFileError(path, f"expected {n_fields} comma-separated values, got "
                                       f"{len(parts)}", line=i + 1)
        try:
            vals = [float(parts[k]) for k in keep]
        except ValueError:
            raise InputFileError(path, "unreadable number", line=i + 1) from None
        if not np.isfinite(vals).all():
            raise InputFileError(path, "non-finite number", line=i + 1)
        rows.append(vals)
        line_no.append(i + 1)
    if not rows:
        raise InputFileError(path, empty)
    return np.asarray(rows), np.asarray(line_no)
