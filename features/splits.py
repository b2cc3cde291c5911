"""How labelled data is split, for every consumer alike: drives, time blocks, train sets,
leave-one-out folds and the rows a comparison may score on.

Training, cross-evaluation, the leave-one-out folds, the closed loop and retraining all split
through this module, so that one rule holds everywhere:

- **A drive is the unit of independence.** A drive is one recording: the datasets recorded
  together, on one vehicle, at one time (the catalog's ``drive``; the receivers of one
  UrbanNav 2021 place share one, and so do the three preprocessings of the smartLoc Berlin
  drive). Receivers on one car see the same satellites at the same epochs, and a 3-D-map label
  belongs to (time, satellite), not to the receiver: a row of a sibling receiver is the same
  data. So an out-of-distribution test never trains on a dataset that shares a drive with it.
- **Time blocks are cut per drive**, at the same GPS times for every dataset of the drive:
  training, then validation, then test, in that order, each separated from the next by a
  guard gap (rows inside a gap belong to no block). The test block comes after all training
  and validation time of its drive; nothing interleaves.
- **Folds** hold out one value of a catalog property (``receiver``, ``place``, ``city``) and
  train on every dataset with another value that shares no drive with the held-out datasets;
  the ``cell`` axis holds out one dataset and trains on every dataset of another receiver and
  another drive ("a receiver and a drive it never saw").

Pure numpy / pandas: the data layer, importable by every room.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Iterable, Mapping

import numpy as np
import pandas as pd

BLOCKS = ("train", "val", "test")
#: the catalog properties a leave-one-out fold can hold out (columns of the features table)
PROPERTY_AXES = ("receiver", "place", "city")
#: every fold axis: the properties and ``cell`` (one dataset: a receiver and a drive never seen)
FOLD_AXES = (*PROPERTY_AXES, "cell")
DEFAULT_FRACTIONS = (0.7, 0.15, 0.15)
#: seconds between blocks by default: longer than any model's window of past epochs
DEFAULT_GUARD_S = 20.0
#: a pooled train set's joined name longer than this gets a short stable name
MAX_TRAIN_SET_NAME = 48


# --------------------------------------------------------------------------- train sets

@dataclass(frozen=True)
class TrainSet:
    """The datasets one model trains on, in the order given, without repeats.

    ``TrainSet.parse('a+b')``, ``'a,b'`` or ``['a', 'b']``; ``str()`` is ``a+b``; ``name`` the
    stable name (the dataset, ``a+b`` for a short pool, else ``pool<N>-<hash8>`` of the sorted
    names: the same datasets in any order give the same name)."""

    datasets: tuple[str, ...]

    @classmethod
    def parse(cls, value: "str | Iterable[str] | TrainSet") -> "TrainSet":
        if isinstance(value, TrainSet):
            return value
        parts = value.replace(",", "+").split("+") if isinstance(value, str) else list(value)
        names = tuple(dict.fromkeys(str(p).strip() for p in parts if str(p).strip()))
        if not names:
            raise ValueError(f"empty train set {value!r}")
        return cls(names)

    def __str__(self) -> str:
        return "+".join(self.datasets)

    def __iter__(self):
        return iter(self.datasets)

    def __len__(self) -> int:
        return len(self.datasets)

    def __contains__(self, dataset: object) -> bool:
        return dataset in self.datasets

    @property
    def name(self) -> str:
        joined = str(self)
        if len(self.datasets) == 1 or len(joined) <= MAX_TRAIN_SET_NAME:
            return joined
        digest = hashlib.sha256("+".join(sorted(self.datasets)).encode()).hexdigest()[:8]
        return f"pool{len(self.datasets)}-{digest}"


# --------------------------------------------------------------------------- drives

def drive_column(df: pd.DataFrame) -> np.ndarray:
    """The drive of every row: the ``drive`` column, else the row's dataset (a dataset whose
    catalog entry names no drive is a drive of its own)."""
    if "drive" in df.columns:
        d = df["drive"].astype(object).to_numpy()
        if "dataset" in df.columns:
            missing = pd.isna(d) | (d == "")
            d = np.where(missing, df["dataset"].astype(object).to_numpy(), d)
        return d.astype(str)
    if "dataset" in df.columns:
        return df["dataset"].astype(str).to_numpy()
    return np.full(len(df), "", dtype=object).astype(str)


def dataset_drives(tables: Mapping[str, pd.DataFrame]) -> dict[str, str]:
    """``{dataset: drive}`` of feature tables keyed by dataset (one drive per table)."""
    out = {}
    for name, df in tables.items():
        values = np.unique(drive_column(df)) if len(df) else np.array([name])
        if len(values) != 1:
            raise ValueError(f"features of '{name}' hold {len(values)} drives: "
                             f"{sorted(values)[:5]}")
        out[name] = str(values[0]) or name
    return out


def sharing_drive(datasets: Iterable[str], drives: Mapping[str, str],
                  others: Iterable[str]) -> list[str]:
    """Those of ``others`` that share a drive with any of ``datasets``."""
    taken = {drives.get(d, d) for d in datasets}
    return [o for o in others if drives.get(o, o) in taken]


# --------------------------------------------------------------------------- time blocks

@dataclass(frozen=True)
class DriveBlocks:
    """The cut times of one drive: block ``i`` is ``[cut[i-1], cut[i] - guard_s)`` (the first
    starts at the drive's first epoch, the last runs to its end); rows in
    ``[cut[i] - guard_s, cut[i])`` belong to no block."""

    cuts_gps_s: tuple[float, ...]
    guard_s: float
    epoch_s: float          # the drive's median epoch interval

    def assign(self, t: np.ndarray) -> np.ndarray:
        """Block index of every time (``-1`` inside a guard gap)."""
        t = np.asarray(t, np.float64)
        cuts = np.asarray(self.cuts_gps_s, np.float64)
        block = np.searchsorted(cuts, t, side="right")
        if len(cuts) and self.guard_s > 0:
            # the next cut after t: inside its guard gap when closer than guard_s
            nxt = np.minimum(block, len(cuts) - 1)
            gap = (block < len(cuts)) & (t >= cuts[nxt] - self.guard_s)
            block = np.where(gap, -1, block)
        return block


def check_fractions(fractions) -> tuple[float, ...]:
    fr = tuple(float(f) for f in fractions)
    if len(fr) < 1 or any(f < 0 for f in fr) or not np.isclose(sum(fr), 1.0):
        raise ValueError(f"split fractions must be non-negative and sum to 1, got {list(fr)}")
    return fr


def drive_blocks(epochs: np.ndarray, fractions=DEFAULT_FRACTIONS,
                 guard_s: float = DEFAULT_GUARD_S) -> DriveBlocks:
    """The blocks of one drive from its epoch times (every dataset of the drive together):
    cut at the cumulative ``fractions`` of its distinct epochs."""
    fr = check_fractions(fractions)
    times = np.unique(np.asarray(epochs, np.float64))
    if not len(times):
        return DriveBlocks((), float(guard_s), 0.0)
    edges = np.cumsum(fr)[:-1]
    idx = (edges * len(times)).round().astype(int)
    # a cut sits on an epoch; a cut past the last epoch leaves the later blocks empty
    cuts = tuple(float(times[i]) if i < len(times) else float("inf") for i in idx)
    dt = float(np.median(np.diff(times))) if len(times) > 1 else 0.0
    return DriveBlocks(cuts, float(guard_s), dt)


@dataclass(frozen=True)
class TimeSplit:
    """Train / validation / test blocks of every drive (plain data: a job ships it)."""

    drives: Mapping[str, DriveBlocks]
    fractions: tuple[float, ...] = DEFAULT_FRACTIONS
    guard_s: float = DEFAULT_GUARD_S

    @classmethod
    def from_epochs(cls, epochs_by_drive: Mapping[str, np.ndarray], fractions=DEFAULT_FRACTIONS,
                    guard_s: float = DEFAULT_GUARD_S) -> "TimeSplit":
        fr = check_fractions(fractions)
        if guard_s < 0:
            raise ValueError(f"guard_s must be >= 0, got {guard_s}")
        return cls({d: drive_blocks(t, fr, guard_s) for d, t in sorted(epochs_by_drive.items())},
                   fr, float(guard_s))

    @classmethod
    def from_frames(cls, frames: Iterable[pd.DataFrame], fractions=DEFAULT_FRACTIONS,
                    guard_s: float = DEFAULT_GUARD_S,
                    drive_epochs: Mapping[str, np.ndarray] | None = None) -> "TimeSplit":
        """Blocks of every drive in ``frames``: cut over the union of the epochs of the
        drive's rows, and of ``drive_epochs`` (the epochs of sibling datasets not at hand)."""
        epochs: dict[str, list[np.ndarray]] = {}
        for df in frames:
            if not len(df):
                continue
            d = drive_column(df)
            t = df["time_gps_s"].to_numpy(np.float64)
            for name in np.unique(d):
                epochs.setdefault(str(name), []).append(np.unique(t[d == name]))
        for name, t in (drive_epochs or {}).items():
            if name in epochs:
                epochs[name].append(np.asarray(t, np.float64))
        return cls.from_epochs({k: np.concatenate(v) for k, v in epochs.items()}, fractions,
                               guard_s)

    def block_index(self, df: pd.DataFrame) -> np.ndarray:
        """Block of every row of ``df`` (``-1``: a guard gap, or a drive this split lacks)."""
        out = np.full(len(df), -1, dtype=np.int64)
        if not len(df):
            return out
        d = drive_column(df)
        t = df["time_gps_s"].to_numpy(np.float64)
        for name in np.unique(d):
            blocks = self.drives.get(str(name))
            if blocks is None:
                raise ValueError(f"the time split has no blocks for drive '{name}' (known: "
                                 f"{sorted(self.drives)[:8]})")
            sel = d == name
            out[sel] = blocks.assign(t[sel])
        return out

    def split(self, df: pd.DataFrame) -> dict[str, pd.DataFrame]:
        """``{'train', 'val', 'test'}`` (for three fractions; ``block0..`` otherwise)."""
        b = self.block_index(df)
        names = BLOCKS if len(self.fractions) == 3 else tuple(
            f"block{i}" for i in range(len(self.fractions)))
        return {n: df[b == i] for i, n in enumerate(names)}

    def test_rows(self, df: pd.DataFrame) -> pd.DataFrame:
        """The rows of ``df`` in the last block of their drive."""
        return df[self.block_index(df) == len(self.fractions) - 1]

    def check_window(self, window_epochs: int, what: str = "a model") -> None:
        """ValueError when a window of ``window_epochs`` past epochs spans more than the guard
        gap on some drive (a training window would then overlap the next block)."""
        for name, b in self.drives.items():
            need = window_epochs * b.epoch_s
            if need > self.guard_s + 1e-9:
                raise ValueError(f"{what} reads {window_epochs} epochs ({need:g} s on drive "
                                 f"'{name}'), longer than the split's guard gap of "
                                 f"{self.guard_s:g} s: raise guard_s")


def seen_spans(blocks: Mapping[str, pd.DataFrame]) -> dict[str, list[list[float]]]:
    """Per drive, the span ``[t_first, t_last]`` (GPS s) of the training and validation
    blocks: what a model has seen, so that a later comparison can leave it out (siblings
    included: a span is a time of the drive, not of one receiver)."""
    seen = pd.concat([blocks["train"], blocks["val"]])
    if seen.empty:
        return {}
    d = drive_column(seen)
    t = seen["time_gps_s"].to_numpy(np.float64)
    return {str(name): [[float(t[d == name].min()), float(t[d == name].max())]]
            for name in sorted(np.unique(d))}


def drop_seen(df: pd.DataFrame, spans: Mapping[str, list]) -> pd.DataFrame:
    """``df`` without the rows inside any ``[t_first, t_last]`` of their drive's ``spans``."""
    if not spans or df.empty:
        return df
    d = drive_column(df)
    t = df["time_gps_s"].to_numpy(np.float64)
    seen = np.zeros(len(df), bool)
    for name, ranges in spans.items():
        sel = d == name
        for t0, t1 in ranges:
            seen |= sel & (t >= t0) & (t <= t1)
    return df[~seen]


# --------------------------------------------------------------------------- folds

@dataclass(frozen=True)
class Fold:
    """One out-of-distribution fold: train on ``train``, test on every row of ``test``;
    ``excluded`` are the datasets of another value left out because they share a drive (and,
    for a cell, a receiver) with the test."""

    axis: str
    held_out: str
    train: tuple[str, ...]
    test: tuple[str, ...]
    excluded: tuple[str, ...] = field(default=())

    @property
    def name(self) -> str:
        return f"{self.axis}={self.held_out}"


def leave_one_out(properties: Mapping[str, Mapping[str, str]], axis: str) -> list[Fold]:
    """The folds of ``axis`` over datasets with ``properties`` (``{dataset: {receiver, place,
    city, drive}}``).

    - a property axis: each value held out in turn; train on the datasets of every other value
      that share no drive with a held-out dataset;
    - ``cell``: each dataset held out; train on every dataset of another receiver and another
      drive.

    A fold left with no training dataset is not returned."""
    if axis not in FOLD_AXES:
        raise ValueError(f"unknown leave-one-out axis '{axis}'; known: {list(FOLD_AXES)}")
    names = sorted(properties)
    drives = {n: properties[n].get("drive") or n for n in names}
    if axis == "cell":
        groups = {n: [n] for n in names}
    else:
        groups = {}
        for n in names:
            groups.setdefault(str(properties[n][axis]), []).append(n)
    out = []
    for value, test in sorted(groups.items()):
        others = [n for n in names if n not in test]
        shut = set(sharing_drive(test, drives, others))
        if axis == "cell":
            receiver = properties[test[0]]["receiver"]
            shut |= {n for n in others if properties[n]["receiver"] == receiver}
        train = tuple(n for n in others if n not in shut)
        if train:
            out.append(Fold(axis, value, train, tuple(test), tuple(sorted(shut))))
    return out


def table_properties(tables: Mapping[str, pd.DataFrame]) -> dict[str, dict[str, str]]:
    """``{dataset: {receiver, place, city, drive}}`` read off feature tables (one value of
    each per table; a table without a property column gets ``unknown``)."""
    drives = dataset_drives(tables)
    out = {}
    for name, df in sorted(tables.items()):
        props = {"drive": drives[name]}
        for axis in PROPERTY_AXES:
            if axis not in df.columns:
                props[axis] = "unknown"
                continue
            values = pd.unique(df[axis].astype(str))
            if len(values) != 1:
                raise ValueError(f"features of '{name}' hold {len(values)} values of "
                                 f"'{axis}': {sorted(values)[:5]}")
            props[axis] = str(values[0])
        out[name] = props
    return out


# --------------------------------------------------------------------------- scoring data

def unseen_rows(tables: Mapping[str, pd.DataFrame], train_set: TrainSet, split: TimeSplit,
                where: str = "heldout_and_ood",
                seen: Iterable[Mapping[str, list]] = ()) -> pd.DataFrame:
    """The rows a comparison of models trained on ``train_set`` may score on: the test
    blocks of every dataset sharing a drive with the train set (``heldout``), every row of
    the datasets of other drives (``ood``), or both; less every span of ``seen`` (per drive)."""
    if where not in ("heldout_and_ood", "heldout", "ood"):
        raise ValueError(f"unknown evaluation data '{where}'")
    drives = dataset_drives(tables)
    inside = set(sharing_drive(train_set, drives, tables))
    parts = []
    for name, df in sorted(tables.items()):
        if name in inside and where in ("heldout_and_ood", "heldout"):
            part = split.test_rows(df)
        elif name not in inside and where in ("heldout_and_ood", "ood"):
            part = df
        else:
            continue
        for spans in seen:
            part = drop_seen(part, spans)
        parts.append(part)
    parts = [p for p in parts if len(p)]
    if not parts:
        return pd.DataFrame()
    return pd.concat(parts, ignore_index=True).sort_values(
        ["dataset", "time_gps_s", "sv_id"], kind="stable", ignore_index=True)
