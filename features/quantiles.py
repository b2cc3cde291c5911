"""Quantiles by partial sorting, with numpy's default (linear) method: one array, the rows
of a matrix, the groups of an array. Faster than ``np.quantile`` on the short windows the
invariant features take them over, and without its ``np.unique`` (which imports ``numpy.ma``
on first use: part of a command's start-up)."""

from __future__ import annotations

import numpy as np


def quantile_position(n, q: float):
    """``(k, frac, last)`` of the ``q`` quantile of ``n`` values (numpy's default linear
    method): the value is ``x_(k) + frac * (x_(k+1) - x_(k))`` over the sorted values, or
    ``x_(k)`` where ``last`` (no ``k + 1``). Scalars or arrays of ``n``."""
    h = q * (n - 1)
    if np.ndim(h):
        k = h.astype(np.int64)
    else:
        k = int(h)
    return k, h - k, k + 1 >= n


def quantile_rows(values: np.ndarray, q: float, overwrite: bool = False) -> np.ndarray:
    """The ``q`` quantile of each row of a 2-D array (linear between order statistics,
    numpy's default method), by partial sorting (in place where ``overwrite``)."""
    n = values.shape[1]
    k, frac, last = quantile_position(n, q)
    kth = n - 1 if last else k
    if overwrite:
        values.partition(kth, axis=1)
        part = values
    else:
        part = np.partition(values, kth, axis=1)     # one kth: much faster than (k, k + 1)
    if last:
        return part[:, n - 1].copy()
    lo, hi = part[:, k], part[:, k + 1:].min(axis=1)
    return lo + frac * (hi - lo)


def quantile(values: np.ndarray, q: float) -> float:
    """The ``q`` quantile of a 1-D array, linear between order statistics (numpy's default
    method), by partial sorting: :func:`quantile_rows` for one row, without its overhead."""
    n = len(values)
    h = q * (n - 1)
    k = int(h)
    if k + 1 >= n:
        return float(np.partition(values, n - 1)[n - 1])
    part = np.partition(values, k)
    lo = part[k]
    return float(lo + (h - k) * (part[k + 1:].min() - lo))


def median(x: np.ndarray) -> float:
    """The median of a 1-D array (:func:`quantile` at 0.5)."""
    return quantile(x, 0.5)


def group_quantile(values: np.ndarray, groups: np.ndarray, q: float):
    """``(group ids, quantile of each)``: the ``q`` quantile of ``values`` per group id
    (finite values; the same order statistics and arithmetic as :func:`quantile`), each
    group's values sorted as one row of a padded matrix."""
    if not len(values):
        return np.empty(0, np.int64), np.empty(0)
    o = np.argsort(groups, kind="stable")
    g = groups[o]
    starts = np.flatnonzero(np.r_[True, g[1:] != g[:-1]])
    counts = np.diff(np.r_[starts, len(g)])
    rows = np.repeat(np.arange(len(starts)), counts)
    pad = np.full((len(starts), int(counts.max())), np.inf)
    pad[rows, np.arange(len(g)) - starts[rows]] = values[o]
    pad.sort(axis=1)
    k, frac, last = quantile_position(counts, q)
    r = np.arange(len(starts))
    lo = pad[r, k]
    hi = pad[r, np.minimum(k + 1, counts - 1)]
    return g[starts], np.where(last, lo, lo + frac * (hi - lo))
