"""A table as named, equal-length numpy columns: what the RINEX ingest path builds instead of
a pandas DataFrame, so ``gnss-outliers ingest`` of a RINEX drive never imports pandas (about
0.3 s of its start-up; ``docs/design.md``, "Start-up").

``Columns`` holds rows in order; ``cols["x"]`` is the column's ndarray, ``len(cols)`` the
number of rows. Row selections (:meth:`Columns.take`, :meth:`Columns.where`,
:meth:`Columns.sorted_by`) return new tables over copied columns. :meth:`Columns.frame` is the
DataFrame (pandas is imported then, not before); :meth:`Columns.of` reads a DataFrame or a
Columns, so a function written over Columns takes either.

Strings are numpy ``str`` (``U``) arrays where the package builds them (fast to sort, compare
and encode), or object arrays of ``str`` where they come from a DataFrame (missing values
stay None there); :func:`str_array` reads either as ``U``; in :meth:`Columns.frame` both are
pandas' string columns.
"""

from __future__ import annotations

from typing import Iterable, Mapping

import numpy as np

from .lazy import lazy_module

pd = lazy_module("pandas")


class Columns:
    """Named numpy columns of one length (see the module docstring)."""

    __slots__ = ("_data", "_n")

    def __init__(self, data: Mapping[str, object] | None = None, n_rows: int | None = None):
        self._data: dict[str, np.ndarray] = {}
        self._n = n_rows
        for name, values in (data or {}).items():
            self[name] = values

    # ------------------------------------------------------------------ columns
    def __getitem__(self, name: str) -> np.ndarray:
        return self._data[name]

    def __setitem__(self, name: str, values) -> None:
        a = np.asarray(values)
        if a.ndim == 0:  # a scalar: the same value in every row
            a = np.full(self._n or 0, a.item(), dtype=a.dtype)
        if a.ndim != 1:
            raise ValueError(f"column '{name}' must be one-dimensional, got shape {a.shape}")
        if self._n is None:
            self._n = len(a)
        elif len(a) != self._n:
            raise ValueError(f"column '{name}' has {len(a)} rows, the table {self._n}")
        self._data[name] = a

    def __contains__(self, name: object) -> bool:
        return name in self._data

    def __len__(self) -> int:
        return self._n or 0   # None: no column yet

    @property
    def columns(self) -> list[str]:
        return list(self._data)

    @property
    def empty(self) -> bool:
        return len(self) == 0

    def drop(self, *names: str) -> Columns:
        """The table without the columns ``names``."""
        return Columns({k: v for k, v in self._data.items() if k not in names}, self._n)

    def select(self, names: Iterable[str]) -> Columns:
        """The columns ``names``, in that order."""
        return Columns({k: self._data[k] for k in names}, self._n)

    # ------------------------------------------------------------------ rows
    def take(self, rows) -> Columns:
        """Rows at the integer positions ``rows``, in that order."""
        rows = np.asarray(rows, dtype=np.int64)
        return Columns({k: v[rows] for k, v in self._data.items()}, len(rows))

    def where(self, mask) -> Columns:
        """The rows where the boolean ``mask`` holds, in order."""
        return self.take(np.flatnonzero(np.asarray(mask, dtype=bool)))

    def sorted_by(self, *keys: str) -> Columns:
        """Rows stably sorted by ``keys`` (the first the primary key)."""
        if not keys or self.empty:
            return self.take(np.arange(len(self)))
        order = np.lexsort(tuple(_order_key(self._data[k]) for k in reversed(keys)))
        return self.take(order)

    def duplicated(self, keys: Iterable[str], keep: str | bool = "first") -> np.ndarray:
        """As pandas' ``DataFrame.duplicated``: True for the rows whose ``keys`` (NaN equal
        to NaN) an earlier row has (``keep="first"``), or that any other row has
        (``keep=False``)."""
        n = len(self)
        out = np.zeros(n, dtype=bool)
        if n < 2:
            return out
        cols = [_order_key(self._data[k]) for k in keys]
        if _nondecreasing(cols):                    # in key order already (tables written
            order = np.arange(n)                    # sorted): lexsort would keep it
            ordered = cols
        else:
            order = np.lexsort(tuple(reversed(cols)))   # stable: equal keys keep their order
            ordered = [c[order] for c in cols]
        same = np.ones(n - 1, dtype=bool)
        for c in ordered:
            a, b = c[1:], c[:-1]
            eq = a == b
            if c.dtype.kind == "f":
                eq |= np.isnan(a) & np.isnan(b)
            same &= eq
        out[order[1:][same]] = True
        if keep is False:
            out[order[:-1][same]] = True
        elif keep != "first":
            raise ValueError(f"keep must be 'first' or False, got {keep!r}")
        return out

    @classmethod
    def concat(cls, parts: list[Columns]) -> Columns:
        """Row-wise concatenation of tables with the same columns."""
        if not parts:
            return cls()
        names = parts[0].columns
        return cls({k: np.concatenate([p[k] for p in parts]) for k in names},
                   sum(len(p) for p in parts))

    # ------------------------------------------------------------------ pandas
    @classmethod
    def of(cls, table) -> Columns:
        """``table`` as Columns: itself, or a DataFrame's columns (strings as object)."""
        if isinstance(table, Columns):
            return table
        data = {}
        for name in table.columns:
            s = table[name]
            data[str(name)] = (s.to_numpy() if s.dtype.kind in "biufcmM"
                               else s.to_numpy(dtype=object))
        return cls(data, len(table))

    def frame(self):
        """The DataFrame of these columns (imports pandas)."""
        return pd.DataFrame(dict(self._data), index=pd.RangeIndex(len(self)))

    def __repr__(self) -> str:
        return f"Columns({len(self)} rows: {', '.join(self._data)})"


def str_array(values) -> np.ndarray:
    """Strings (a ``U`` array, an object array or a list of ``str``) as a ``U`` array."""
    a = np.asarray(values)
    return a if a.dtype.kind == "U" else a.astype(str)


def sort_key(values: np.ndarray) -> np.ndarray:
    """An array ``np.lexsort`` orders as ``values`` (strings compared as ``str``)."""
    return str_array(values) if values.dtype == object else values


def _order_key(values: np.ndarray) -> np.ndarray:
    """:func:`sort_key`, with strings of up to 3 characters (satellite ids, systems) as
    their :func:`string_keys` (integers of the same order and equality)."""
    a = sort_key(values)
    if a.dtype.kind == "U" and a.ndim == 1:
        keys = string_keys(a)
        if keys is not None:
            return keys
    return a


def string_keys(values) -> np.ndarray | None:
    """int64 keys that order and compare as the strings ``values`` where they have at most
    3 characters (satellite ids, system letters): their code points (each below 2^21), NUL
    padded to 3 (numpy orders ``U`` strings so), packed first highest; None for longer
    strings."""
    a = str_array(values)
    if a.dtype.itemsize // 4 > 3:
        return None
    u = np.ascontiguousarray(a, dtype="U3").view(np.uint32).reshape(len(a), 3)
    u = u.astype(np.int64)
    return (u[:, 0] << 42) | (u[:, 1] << 21) | u[:, 2]


def _nondecreasing(cols: list[np.ndarray]) -> bool:
    """Whether the rows of the key columns ``cols`` (the first the primary key) are in
    lexicographic order (NaN anywhere: False)."""
    ok = cols[-1][1:] >= cols[-1][:-1]
    for c in reversed(cols[:-1]):
        a, b = c[1:], c[:-1]
        ok = (a > b) | ((a == b) & ok)
    return bool(ok.all())


def rows_where(table, mask):
    """The rows of ``table`` (a DataFrame or Columns, returned as the same kind, a
    DataFrame with a fresh index) where the boolean ``mask`` holds."""
    mask = np.asarray(mask, dtype=bool)
    if isinstance(table, Columns):
        return table.where(mask)
    return table[mask].reset_index(drop=True)


def distinct(values) -> np.ndarray:
    """The sorted distinct values of a 1-D array, as ``np.unique(values)`` (NaNs last, one
    of them) without its masked-array check: a plain ``np.unique`` imports ``numpy.ma`` on
    first use (16-24 ms of a command's start-up)."""
    a = np.sort(np.asarray(values).ravel(), kind="stable")
    if a.size == 0:
        return a
    keep = np.empty(a.size, dtype=bool)
    keep[0] = True
    if a.dtype.kind in "fc":
        nan = np.isnan(a)
        keep[1:] = (a[1:] != a[:-1]) & ~nan[1:]
        if nan.any():
            keep[np.argmax(nan)] = True   # one NaN, as np.unique's equal_nan
    else:
        keep[1:] = a[1:] != a[:-1]
    return a[keep]


def distinct_codes(values) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(values, return_inverse=True)``, in linear time for what the ingest path
    numbers: numbers already in order (a file's epochs: no sort), and strings of up to 3
    characters (satellite ids, system letters: numbered by their characters, mixed radix
    over the characters present at each place, which is lexicographic order, and counted in
    a table when it is small; else one sort of their :func:`string_keys`)."""
    a = np.asarray(values)
    if a.dtype.kind in "OU":
        return _distinct_strings(str_array(a))
    if a.dtype.kind in "iuf" and a.ndim == 1 and len(a) and bool((a[1:] >= a[:-1]).all()):
        new = np.empty(len(a), dtype=bool)       # sorted (no NaN but maybe a lone one)
        new[0] = True
        np.not_equal(a[1:], a[:-1], out=new[1:])
        return a[new], np.cumsum(new) - 1
    return np.unique(a, return_inverse=True)


def _distinct_strings(sv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`distinct_codes` of a ``U`` array."""
    width = sv.dtype.itemsize // 4
    if len(sv) and 0 < width <= 3:
        u = np.ascontiguousarray(sv).view(np.uint32).reshape(len(sv), width)
        chars = [u[:, i].astype(np.int64) for i in range(width)]
        lo = [int(c.min()) for c in chars]
        radix = [int(c.max()) - m + 1 for c, m in zip(chars, lo)]
        size = int(np.prod(radix))
        if size <= 1 << 16:
            code = chars[0] - lo[0]
            for i in range(1, width):
                code = code * radix[i] + (chars[i] - lo[i])
            rows = np.arange(len(sv))
            first = np.full(size, len(sv))
            first[code[::-1]] = rows[::-1]              # the first row of each code
            slots = np.flatnonzero(first < len(sv))
            rank = np.zeros(size, dtype=np.intp)
            rank[slots] = np.arange(len(slots))
            return sv[first[slots]], rank[code]
    keys = string_keys(sv)
    if keys is None:
        return np.unique(sv, return_inverse=True)
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    return sv[first], inverse
