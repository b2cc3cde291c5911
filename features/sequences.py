"""Named time windows ("sequences") of a drive, e.g. open-sky / urban parts or train / test
blocks, assigned to every row by its epoch time."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np


def normalise_windows(sequences) -> list[tuple[str, float, float]]:
    """``[(name, t0_s, t1_s), ...]`` from a dict ``{name: (t0_s, t1_s)}``, a list of such
    triples, or a list of dicts with keys ``name``, ``t0_s``, ``t1_s``; checked for order and
    overlap (ValueError)."""
    if sequences is None:
        return []
    items = []
    if isinstance(sequences, Mapping):
        for name, win in sequences.items():
            if isinstance(win, Mapping):
                win = (win["t0_s"], win["t1_s"])
            if len(win) != 2:
                raise ValueError(f"sequence {name!r}: expected (t0_s, t1_s), got {win!r}")
            items.append((str(name), float(win[0]), float(win[1])))
    elif isinstance(sequences, Sequence) and not isinstance(sequences, str):
        for w in sequences:
            if isinstance(w, Mapping):
                items.append((str(w["name"]), float(w["t0_s"]), float(w["t1_s"])))
            elif len(w) == 3:
                items.append((str(w[0]), float(w[1]), float(w[2])))
            else:
                raise ValueError(f"sequence entry {w!r}: expected (name, t0_s, t1_s)")
    else:
        raise ValueError(f"sequences must be a dict or a list, got {type(sequences).__name__}")
    names = [n for n, _, _ in items]
    if len(set(names)) != len(names):
        raise ValueError(f"sequence names repeat: {names}")
    for name, t0, t1 in items:
        if not (np.isfinite(t0) and np.isfinite(t1) and t1 > t0):
            raise ValueError(f"sequence {name!r}: window [{t0}, {t1}) is empty or not finite")
    s = sorted(items, key=lambda w: w[1])
    for (n0, _, e0), (n1, b1, _) in zip(s, s[1:]):
        if b1 < e0:
            raise ValueError(f"sequences {n0!r} and {n1!r} overlap ({b1} < {e0})")
    return s


def assign_sequences(time_gps_s, sequences, default: str = "all",
                     relative_to: float | None = None) -> np.ndarray:
    """Sequence name of each time (object array); windows are half-open ``[t0_s, t1_s)``.

    Times in no window get ``default``. With ``relative_to`` (s), window bounds are offsets
    from that time (e.g. the drive's first epoch) instead of absolute GPS seconds.
    """
    t = np.asarray(time_gps_s, dtype=np.float64).reshape(-1)
    out = np.full(t.shape, default, dtype=object)
    windows = normalise_windows(sequences)
    if not windows:
        return out
    off = 0.0 if relative_to is None else float(relative_to)
    starts = np.array([w[1] for w in windows]) + off
    ends = np.array([w[2] for w in windows]) + off
    names = np.array([w[0] for w in windows], dtype=object)
    i = np.searchsorted(starts, t, side="right") - 1
    ok = (i >= 0)
    ok[ok] &= t[ok] < ends[i[ok]]
    out[ok] = names[i[ok]]
    return out
