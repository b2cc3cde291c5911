"""Mutations of text input files and the oracle that judges a reader's answer to them.

A reader adapter says how to read a file into ``(table, report)``, which columns key a row,
how the file splits into a header and body *units* (an epoch block, a record, a line) and how
to plant an unknown constellation. A mutation returns the damaged bytes and which units it
touched. The oracle accepts:

- ``InputFileError`` naming the file (``.path``) and, when a line is given, a line inside it;
  ``SchemaError`` / ``MissingDataError`` whose message names the file;
- a table whose rows equal the undamaged file's rows, except rows of the touched units
  (a garbled digit is a valid number nobody can tell from the right one), where rows that
  vanish beyond the touched units are counted in the report (a counted skip) or lie after the
  cut of a truncated file.

Anything else fails: another exception type, an error naming no file, a changed value in an
untouched unit, rows that vanish without a count.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd
from hypothesis import strategies as st

from gnss_outliers.features.errors import InputFileError, MissingDataError, SchemaError

ALLOWED = (InputFileError, SchemaError, MissingDataError)
GARBLE_CHARS = "0123456789.-+eEdDxX#;,: \tnNaAiIfF/\\\"'*\x00\x7f\u00e9"
BAD_TOKENS = ("nan", "NaN", "inf", "-inf", "1e999", "-1e999", "-0", "abc", "1.2.3", "",
              "9" * 30, "0x1F", "1,5", "\u22121", "#", "1e", "--1", "1d3", "NULL", "True")


@dataclass
class Reader:
    """How to fuzz one reader (see module doc)."""

    name: str
    read: Callable[[Path], tuple[pd.DataFrame, dict]]
    base: Callable[[Path], str]
    key: tuple[str, ...]
    n_header: Callable[[list[str]], int]
    units: Callable[[list[str], int], list[tuple[int, int]]]
    unknown_constellation: Callable[[list[str], int, Callable], tuple[list[str], int]] | None
    suffix: str = ".txt"
    sep: str | None = None
    time_col: str | None = "time_gps_s"
    invariants: Callable[[pd.DataFrame], None] | None = None
    empty_table_ok: bool = False
    parsed: dict = field(default_factory=dict)


@dataclass
class Mutation:
    kind: str
    data: bytes
    touched: set = field(default_factory=set)   # unit indices; -1 means the header
    truncated: bool = False
    expect_count: bool = False                  # success must show a counted skip


def split_lines(text: str) -> list[str]:
    return text.splitlines(keepends=True)


def unit_of(line_idx: int, n_hdr: int, units: list[tuple[int, int]]) -> int:
    if line_idx < n_hdr:
        return -1
    for k, (a, b) in enumerate(units):
        if a <= line_idx < b:
            return k
    return len(units)


def _tokens(line: str, sep: str | None) -> list[tuple[int, int]]:
    """(start, end) character spans of the fields of a line."""
    spans = []
    if sep is None:
        i = 0
        body = line.rstrip("\r\n")
        while i < len(body):
            if body[i].isspace():
                i += 1
                continue
            j = i
            while j < len(body) and not body[j].isspace():
                j += 1
            spans.append((i, j))
            i = j
    else:
        body = line.rstrip("\r\n")
        i = 0
        for part in body.split(sep):
            spans.append((i, i + len(part)))
            i += len(part) + len(sep)
    return spans


KINDS = ("truncate", "garble_char", "garble_token", "drop_token", "extra_token", "swap_units",
         "duplicate_unit", "unknown_constellation", "empty", "junk_bytes", "crlf")


def draw_mutation(draw, reader: Reader, text: str) -> Mutation:
    """Draw one mutation of ``text`` with the Hypothesis ``draw``."""
    lines = split_lines(text)
    n_hdr = reader.n_header(lines)
    units = reader.units(lines, n_hdr)
    kinds = [k for k in KINDS if k != "unknown_constellation" or reader.unknown_constellation]
    kind = draw(st.sampled_from(kinds), label="kind")
    raw = text.encode()
    if kind == "truncate":
        cut = draw(st.integers(0, max(len(raw) - 1, 0)), label="cut")
        line_idx = text.encode()[:cut].count(b"\n")
        return Mutation(kind, raw[:cut], {unit_of(line_idx, n_hdr, units)}, truncated=True)
    if kind in ("garble_char", "garble_token", "drop_token", "extra_token", "junk_bytes"):
        li = draw(st.integers(0, len(lines) - 1), label="line")
        line = lines[li]
        body_len = len(line.rstrip("\r\n"))
        if kind == "garble_char":
            col = draw(st.integers(0, max(body_len - 1, 0)), label="col")
            ch = draw(st.sampled_from(GARBLE_CHARS), label="char")
            new = line[:col] + ch + line[col + 1:]
        elif kind == "junk_bytes":
            col = draw(st.integers(0, body_len), label="col")
            junk = draw(st.text(min_size=1, max_size=4), label="junk")
            new = line[:col] + junk + line[col:]
        else:
            spans = _tokens(line, reader.sep) or [(0, 0)]
            a, b = spans[draw(st.integers(0, len(spans) - 1), label="token")]
            if kind == "garble_token":
                tok = draw(st.sampled_from(BAD_TOKENS), label="bad")
                if reader.sep is None and b - a > len(tok):
                    tok = tok.rjust(b - a)       # keep fixed-width columns aligned
                new = line[:a] + tok + line[b:]
            elif kind == "drop_token":
                cut_b = b + (len(reader.sep) if reader.sep and b < body_len else 0)
                new = line[:a] + line[cut_b:]
            else:
                extra = (reader.sep or " ") + draw(st.sampled_from(("0", "1.5", "x", "-7")))
                new = line[:b] + extra + line[b:]
        lines = lines[:li] + [new] + lines[li + 1:]
        return Mutation(kind, "".join(lines).encode("utf-8", "surrogatepass"),
                        {unit_of(li, n_hdr, units)})
    if kind in ("swap_units", "duplicate_unit"):
        if len(units) < 2:
            return Mutation("crlf", text.replace("\n", "\r\n").encode())
        i = draw(st.integers(0, len(units) - 2), label="unit")
        a0, a1 = units[i]
        if kind == "swap_units":
            j = draw(st.integers(i + 1, len(units) - 1), label="unit2")
            b0, b1 = units[j]
            new = lines[:a0] + lines[b0:b1] + lines[a1:b0] + lines[a0:a1] + lines[b1:]
            return Mutation(kind, "".join(new).encode(), set(), expect_count=False)
        new = lines[:a1] + lines[a0:a1] + lines[a1:]
        return Mutation(kind, "".join(new).encode(), set(), expect_count=True)
    if kind == "unknown_constellation":
        new, li = reader.unknown_constellation(lines, n_hdr, draw)
        return Mutation(kind, "".join(new).encode(), {unit_of(li, n_hdr, units)})
    if kind == "empty":
        variant = draw(st.sampled_from(("nothing", "blank", "header_only")), label="empty")
        if variant == "nothing":
            return Mutation("empty", b"")
        if variant == "blank":
            return Mutation("empty", b"\n  \n\t\n")
        return Mutation("header_only", "".join(lines[:n_hdr]).encode(), {-1}, truncated=True)
    return Mutation("crlf", text.replace("\n", "\r\n").encode())


def _equal_rows(a: pd.DataFrame, b: pd.DataFrame) -> np.ndarray:
    """Row-wise equality of two aligned frames, NaN equal to NaN."""
    same = np.ones(len(a), dtype=bool)
    for c in a.columns:
        x, y = a[c].to_numpy(), b[c].to_numpy()
        eq = x == y
        if x.dtype.kind == "f" or y.dtype.kind == "f":
            with np.errstate(invalid="ignore"):
                eq = eq | (pd.isna(x) & pd.isna(y))
        same &= np.asarray(eq, dtype=bool)
    return same


def _report_grew(base: dict, got: dict) -> bool:
    return any(int(v) > int(base.get(k, 0)) for k, v in got.items())


def judge(reader: Reader, path: Path, mut: Mutation, base_table: pd.DataFrame,
          base_report: dict, units: list[tuple[int, int]]) -> str:
    """Read the mutated file at ``path`` and return the outcome name, or raise AssertionError
    explaining why the answer is not acceptable."""
    n_lines = mut.data.count(b"\n") + 1
    try:
        table, report = reader.read(path)
    except ALLOWED as exc:
        if isinstance(exc, InputFileError):
            assert exc.path == str(path), f"InputFileError names {exc.path!r}, not {path}"
            if exc.line is not None:
                assert 1 <= exc.line <= n_lines + 1, f"line {exc.line} outside 1..{n_lines}"
        else:
            assert path.name in str(exc), f"{type(exc).__name__} does not name the file: {exc}"
        return type(exc).__name__
    # any other exception propagates and fails the case

    key = list(reader.key)
    assert not table.duplicated(key).any(), "duplicate keys in the output"
    if reader.time_col and len(table):
        t = table[reader.time_col].to_numpy(dtype=np.float64)
        assert np.isfinite(t).all(), "non-finite times in the output"
    if reader.invariants:
        reader.invariants(table)
    if mut.kind == "empty":
        raise AssertionError("an empty file was read without an error")

    if -1 in mut.touched:
        # a damaged header may reinterpret every row; only the invariants above apply
        return "ok_header_damage" if len(table) or reader.empty_table_ok else "ok_empty"

    cols = [c for c in base_table.columns if c in table.columns]
    assert set(base_table.columns) <= set(table.columns), \
        f"columns lost: {sorted(set(base_table.columns) - set(table.columns))}"
    m = base_table[cols].merge(table[cols], on=key, how="outer", suffixes=("_b", "_m"),
                               indicator=True)
    both = m[m["_merge"] == "both"]
    other = [c for c in cols if c not in key]
    a = both[[c + "_b" for c in other]].set_axis(other, axis=1)
    b = both[[c + "_m" for c in other]].set_axis(other, axis=1)
    n_changed = int((~_equal_rows(a, b)).sum())
    n_missing = int((m["_merge"] == "left_only").sum())
    n_extra = int((m["_merge"] == "right_only").sum())
    bound = sum(units[u][1] - units[u][0] for u in mut.touched if 0 <= u < len(units))
    if mut.truncated:
        bound = max(bound, max((b_ - a_ for a_, b_ in units), default=0))
    assert n_changed + n_extra <= bound, (
        f"{n_changed} changed and {n_extra} new rows outside the {bound} rows of the touched "
        f"units {sorted(mut.touched)}")
    grew = _report_grew(base_report, report)
    if n_missing > bound and not mut.truncated:
        assert grew, f"{n_missing} rows vanished without a counted skip (report {report})"
    if mut.expect_count:
        assert grew, f"{mut.kind}: accepted without a counted skip (report {report})"
    if n_changed == n_missing == n_extra == 0:
        return "ok_counted_skip" if grew else "ok_identical"
    if grew:
        return "ok_counted_skip"
    return "ok_fewer_rows" if n_missing and not (n_changed or n_extra) else "ok_changed_rows"
