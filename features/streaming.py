"""Features for very long drives in bounded memory: time chunk by time chunk.

Each chunk of observations goes through WLS, labels and feature assembly and is appended to a
partitioned Parquet dataset (:class:`~.tables.PartitionedWriter`), so memory holds one chunk,
whatever the drive's length. The windowed residual ``rss_ls_m`` looks back
``rss_window - 1`` epochs; the last epochs of the previous chunk are carried into the next
chunk's WLS (and their rows dropped after it), and one invariant-feature state
(``features.invariant``) runs through all chunks, so the chunked result equals the one-shot
run.

Labels: ``pr_error_m`` comes from an observations column ``pr_error_m`` when present, else
from ``true_pr_error_m`` (synthetic drives, where the truth is the ideal reference); rules as
in :func:`~.labels.make_labels` (dataset, synthetic truth, threshold).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .assemble import build_features
from .invariant import InvariantFeatureState
from .labels import LabelSettings, make_labels
from .schemas import FEATURES
from .tables import PartitionedWriter
from .wls import WlsSettings, solve_wls


@dataclass(frozen=True)
class StreamSettings:
    """``chunk_s``: chunk length (s) for :func:`chunk_observations`/:func:`generated_chunks`;
    ``carry_epochs``: epochs carried across a boundary (None: ``wls.rss_window - 1``);
    ``partition_cols``: FEATURES columns that name the partition folders."""

    chunk_s: float = 600.0
    carry_epochs: int | None = None
    partition_cols: tuple[str, ...] = ("dataset", "sequence")
    wls: WlsSettings = field(default_factory=WlsSettings)
    labels: LabelSettings = field(default_factory=LabelSettings)

    def carry(self) -> int:
        return max(self.wls.rss_window - 1, 0) if self.carry_epochs is None else \
            int(self.carry_epochs)


def chunk_observations(observations: pd.DataFrame, chunk_s: float) -> Iterator[pd.DataFrame]:
    """Split an in-memory observations table into consecutive time windows of ``chunk_s``."""
    if not chunk_s > 0:
        raise ValueError(f"chunk_s must be positive, got {chunk_s}")
    obs = observations.sort_values(["time_gps_s", "sv_id"], kind="stable")
    t = obs["time_gps_s"].to_numpy(dtype=np.float64)
    if not len(t):
        return
    k = np.floor((t - t[0]) / chunk_s).astype(np.int64)
    bounds = np.flatnonzero(np.diff(k)) + 1
    for a, b in zip(np.r_[0, bounds], np.r_[bounds, len(t)]):
        yield obs.iloc[a:b].reset_index(drop=True)


def generated_chunks(make_chunk: Callable[[float, float], pd.DataFrame], t0_gps_s: float,
                     duration_s: float, chunk_s: float) -> Iterator[pd.DataFrame]:
    """Chunks ``make_chunk(t_start, t_end)`` over ``[t0, t0 + duration)`` (half-open windows),
    for a source that can produce any time window of a drive on demand."""
    if not chunk_s > 0:
        raise ValueError(f"chunk_s must be positive, got {chunk_s}")
    n = int(np.ceil(duration_s / chunk_s - 1e-9))
    for i in range(n):
        a = t0_gps_s + i * chunk_s
        b = min(t0_gps_s + (i + 1) * chunk_s, t0_gps_s + duration_s)
        yield make_chunk(a, b)


def _pr_error(obs: pd.DataFrame) -> np.ndarray:
    for col in ("pr_error_m", "true_pr_error_m"):
        if col in obs.columns:
            return obs[col].to_numpy(dtype=np.float64)
    raise ValueError("observations carry neither 'pr_error_m' nor 'true_pr_error_m'")


def features_for_chunk(chunk: pd.DataFrame, tail: pd.DataFrame | None, dataset: str,
                       settings: StreamSettings, sequences=None,
                       relative_to: float | None = None,
                       invariant_state: InvariantFeatureState | None = None) -> pd.DataFrame:
    """FEATURES rows of ``chunk``; ``tail`` (the previous chunk's last epochs) only feeds the
    residual window; ``invariant_state`` carries the invariant features across chunks."""
    t_first = float(chunk["time_gps_s"].min())
    work = chunk if tail is None or not len(tail) else pd.concat([tail, chunk],
                                                                ignore_index=True)
    wls, obs = solve_wls(work, settings.wls)
    obs = obs[obs["time_gps_s"].to_numpy() >= t_first].reset_index(drop=True)
    labels = make_labels(obs, _pr_error(obs), settings.labels)
    feats = build_features(obs, labels, dataset, sequences, relative_to=relative_to,
                           positions=wls, invariant_state=invariant_state)
    feats.attrs["label_report"] = labels.attrs["report"]
    return feats


def _tail(chunk: pd.DataFrame, n_epochs: int) -> pd.DataFrame | None:
    if n_epochs <= 0 or not len(chunk):
        return None
    times = np.unique(chunk["time_gps_s"].to_numpy())
    cut = times[max(len(times) - n_epochs, 0)]
    return chunk[chunk["time_gps_s"].to_numpy() >= cut].copy()


def stream_features(chunks: Iterable[pd.DataFrame], root: str | Path, dataset: str,
                    settings: StreamSettings | None = None, sequences=None,
                    relative_to: float | None = None, provenance: dict | None = None) -> dict:
    """Build the FEATURES table of a drive given as time-ordered observation ``chunks`` and
    write it under ``root`` as a partitioned dataset (manifest last).

    Chunks must not overlap in time (ValueError). Returns a report: chunks, rows in/out,
    dropped counts, labels by rule, seconds spent per step, and the manifest's row count.
    """
    settings = settings or StreamSettings()
    carry = settings.carry()
    rep = {"chunks": 0, "observations": 0, "rows_out": 0, "dropped_unlabelled": 0,
           "dropped_nonfinite_feature": 0, "rows_undecided": 0, "by_rule": {},
           "seconds": {"source": 0.0, "process": 0.0, "write": 0.0}}
    tail = None
    invariant_state = InvariantFeatureState()
    last_t = -np.inf
    t_src = time.perf_counter()
    with PartitionedWriter(root, FEATURES, settings.partition_cols,
                           {"dataset": dataset, **(provenance or {})}) as writer:
        for chunk in chunks:
            t_proc = time.perf_counter()
            rep["seconds"]["source"] += t_proc - t_src
            if not len(chunk):
                t_src = time.perf_counter()
                continue
            t = chunk["time_gps_s"].to_numpy(dtype=np.float64)
            if t.min() <= last_t:
                raise ValueError(f"chunk {rep['chunks']} starts at {t.min()} s, not after the "
                                 f"previous chunk's end {last_t} s")
            last_t = float(t.max())
            feats = features_for_chunk(chunk, tail, dataset, settings, sequences, relative_to,
                                       invariant_state)
            tail = _tail(chunk, carry)
            t_write = time.perf_counter()
            rep["seconds"]["process"] += t_write - t_proc
            writer.write(feats)
            rep["seconds"]["write"] += time.perf_counter() - t_write
            r, lr = feats.attrs["report"], feats.attrs["label_report"]
            rep["chunks"] += 1
            rep["observations"] += int(len(chunk))
            rep["rows_out"] += int(len(feats))
            rep["dropped_unlabelled"] += r["dropped_unlabelled"]
            rep["dropped_nonfinite_feature"] += r["dropped_nonfinite_feature"]
            rep["rows_undecided"] += lr["rows_undecided"]
            for k, v in lr["by_rule"].items():
                rep["by_rule"][k] = rep["by_rule"].get(k, 0) + v
            del feats, chunk
            t_src = time.perf_counter()
        manifest = writer.close()
    rep["manifest_rows"] = manifest["rows"]
    rep["parts"] = len(manifest["parts"])
    return rep
