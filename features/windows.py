"""Causal sequence windows over per-satellite tracks, and epoch sets for attention.

A *track* is the run of rows of one satellite (``sv_id``; within one ``dataset`` and
``sequence`` when those columns exist) at increasing ``time_gps_s`` where no two successive
rows are more than ``max_gap_s`` apart. A larger gap (or a repeated time) starts a new track.

``track_windows`` gives one window per row of the input, *ending* at that row: slot ``T-1``
holds the row itself, slot ``T-1-k`` the k-th previous row of the same track. Slots before the
track's start are zero with ``mask`` False (left padding), so a window for epoch t never uses
data after t. Feature values stay in their raw units (no normalisation here).

``epoch_sets`` groups those windows by epoch (``dataset``, ``sequence``, ``time_gps_s``) for
models that attend across the satellites visible at one epoch (TE-LSTM). Slots within an
epoch are ordered by ``sv_id``; epochs with fewer satellites are padded with mask False.

Shapes: N rows, T window length, F features, E epochs, S the most satellites in one epoch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .lazy import lazy_module
from .schemas import FEATURE_NAMES

pd = lazy_module("pandas")

DEFAULT_MAX_GAP_S = 3.0
"""Largest time step (s) that still continues a track: tolerates a missed epoch or two at 1 Hz."""

_GROUP_COLS = ("dataset", "sequence")


def _group_codes(df: pd.DataFrame, cols: list[str]) -> np.ndarray:
    if not cols:
        return np.zeros(len(df), dtype=np.int64)
    return df.groupby(cols, sort=False, dropna=False).ngroup().to_numpy(np.int64)


def _feature_matrix(df: pd.DataFrame, feature_names) -> np.ndarray:
    missing = [f for f in feature_names if f not in df.columns]
    if missing:
        raise ValueError(f"features table lacks feature column(s) {missing}")
    return df.loc[:, list(feature_names)].to_numpy(np.float64)


def track_positions(df: pd.DataFrame, max_gap_s: float = DEFAULT_MAX_GAP_S):
    """Sort order and position within the track of every row.

    Returns ``(order, pos)``: ``order`` (N,) row indices sorted by track then time;
    ``pos`` (N,) int, the 0-based position of row ``order[i]`` within its track.
    """
    n = len(df)
    keys = [c for c in _GROUP_COLS if c in df.columns] + ["sv_id"]
    codes = _group_codes(df, keys)
    t = df["time_gps_s"].to_numpy(np.float64)
    order = np.lexsort((t, codes))
    c_s, t_s = codes[order], t[order]
    new = np.ones(n, dtype=bool)
    if n > 1:
        dt = np.diff(t_s)
        new[1:] = (c_s[1:] != c_s[:-1]) | (dt > max_gap_s) | (dt <= 0)
    idx = np.arange(n)
    start = np.maximum.accumulate(np.where(new, idx, 0)) if n else idx
    return order, idx - start


def track_windows(df: pd.DataFrame, length: int, feature_names=FEATURE_NAMES,
                  max_gap_s: float = DEFAULT_MAX_GAP_S, dtype=np.float32):
    """One causal window per row of ``df`` (row order preserved).

    Returns ``X`` (N, T, F) of ``dtype`` in raw units, zero where padded, and ``mask`` (N, T)
    bool, True where a slot holds a real observation; ``mask[:, -1]`` is always True.
    """
    if length < 1:
        raise ValueError(f"window length must be >= 1, got {length}")
    feats = _feature_matrix(df, feature_names)
    n, f = feats.shape
    order, pos = track_positions(df, max_gap_s)
    fs = feats[order]
    xs = np.zeros((n, length, f), dtype=dtype)
    ms = np.zeros((n, length), dtype=bool)
    for k in range(length):  # loop over lags only, vectorised over rows
        ok = np.nonzero(pos >= k)[0]
        xs[ok, length - 1 - k] = fs[ok - k]
        ms[ok, length - 1 - k] = True
    x = np.empty_like(xs)
    m = np.empty_like(ms)
    x[order] = xs
    m[order] = ms
    return x, m


@dataclass(frozen=True)
class EpochSets:
    """Windows grouped by epoch.

    ``x`` (E, S, T, F) raw units; ``mask`` (E, S, T) bool; ``rows`` (E, S) int64, the row of
    the input frame each slot holds, -1 for padding; ``time_gps_s`` (E,) the epoch times.
    """

    x: np.ndarray
    mask: np.ndarray
    rows: np.ndarray
    time_gps_s: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        """(E, S) bool: slots that hold a row."""
        return self.rows >= 0


def epoch_sets(df: pd.DataFrame, length: int, feature_names=FEATURE_NAMES,
               max_gap_s: float = DEFAULT_MAX_GAP_S, dtype=np.float32) -> EpochSets:
    """Group the causal windows of ``df`` by epoch; see the module docstring for shapes."""
    x, m = track_windows(df, length, feature_names, max_gap_s, dtype)
    n = len(df)
    keys = [c for c in _GROUP_COLS if c in df.columns]
    codes = _group_codes(df, keys)
    t = df["time_gps_s"].to_numpy(np.float64)
    sv = df["sv_id"].astype(str).to_numpy()
    order = np.lexsort((sv, t, codes))
    c_s, t_s = codes[order], t[order]
    new = np.ones(n, dtype=bool)
    if n > 1:
        new[1:] = (c_s[1:] != c_s[:-1]) | (t_s[1:] != t_s[:-1])
    epoch = np.cumsum(new) - 1
    idx = np.arange(n)
    slot = idx - np.maximum.accumulate(np.where(new, idx, 0)) if n else idx
    e = int(epoch[-1]) + 1 if n else 0
    s = int(slot.max()) + 1 if n else 0
    f = x.shape[2]
    xe = np.zeros((e, s, length, f), dtype=dtype)
    me = np.zeros((e, s, length), dtype=bool)
    rows = np.full((e, s), -1, dtype=np.int64)
    xe[epoch, slot] = x[order]
    me[epoch, slot] = m[order]
    rows[epoch, slot] = order
    times = t_s[new]
    return EpochSets(xe, me, rows, times)
