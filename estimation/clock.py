"""Receiver clock initialisation and jump detection.

Receivers such as the u-blox M8T steer their clock by whole milliseconds (about 300 km of
range); a bias + drift process model must be cut at those resets. A per-epoch clock is taken
as the median over a constellation's satellites of the corrected pseudorange minus the
geometric range (plus Sagnac) at an initial position (WLS), which a single faulty satellite
cannot move.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import pandas as pd

from gnss_outliers.features.constants import C_MPS
from gnss_outliers.features.geometry import sagnac_m

#: A step of the common clock beyond this (m), after removing the drift, is a reset.
DEFAULT_JUMP_THRESHOLD_M = 3000.0


@dataclass
class ClockInit:
    """Per-epoch receiver clocks (m) for each constellation, common drift (m/s) and resets.

    times: (K,) epoch times; gnss: constellation letters, column order of ``clock_m``;
    clock_m: (K, G) receiver bias per constellation, m (filled via the inter-system bias where
    a constellation is absent); drift_mps: (K,); jump: (K,) True where the clock reset between
    epoch k-1 and k; jump_m: (K,) size of that reset, m (0 elsewhere).
    """

    times: np.ndarray
    gnss: list[str]
    clock_m: np.ndarray
    drift_mps: np.ndarray
    jump: np.ndarray
    jump_m: np.ndarray
    #: (K, G) inter-system bias of each constellation against the reference, m, as known
    #: at each epoch (constant over the drive unless causal)
    isb_m: np.ndarray | None = None

    @property
    def n_jumps(self) -> int:
        return int(self.jump.sum())


def corrected_pseudorange(observations: pd.DataFrame) -> np.ndarray:
    """rho + clock_sv - iono - tropo - pr_correction (m): what the pseudorange factor sees."""
    rho = (observations["pseudorange_m"].to_numpy(np.float64)
           + observations["clock_sv_m"].to_numpy(np.float64)
           - observations["iono_m"].to_numpy(np.float64)
           - observations["tropo_m"].to_numpy(np.float64))
    if "pr_correction_m" in observations.columns:
        corr = observations["pr_correction_m"].to_numpy(np.float64)
        rho = rho - np.where(np.isfinite(corr), corr, 0.0)
    return rho


def range_residual_m(observations: pd.DataFrame, rx_xyz: np.ndarray) -> np.ndarray:
    """Corrected pseudorange minus (range + Sagnac) at receiver positions ``rx_xyz`` (N,3),
    one row per observation: the receiver clock (m) plus the pseudorange error."""
    sv = observations[["x_sv_m", "y_sv_m", "z_sv_m"]].to_numpy(np.float64)
    rng = np.linalg.norm(sv - rx_xyz, axis=1) + sagnac_m(rx_xyz, sv)
    return corrected_pseudorange(observations) - rng


def epoch_clocks(observations: pd.DataFrame, epoch_times: np.ndarray,
                 epoch_xyz: np.ndarray) -> pd.DataFrame:
    """Median clock (m) per epoch and constellation at the given epoch positions (K,3).

    Returns a DataFrame indexed by epoch time with one column per constellation (NaN where a
    constellation has no satellite)."""
    idx = np.searchsorted(epoch_times, observations["time_gps_s"].to_numpy(np.float64))
    idx = np.clip(idx, 0, len(epoch_times) - 1)
    res = range_residual_m(observations, epoch_xyz[idx])
    df = pd.DataFrame({"k": idx, "gnss": observations["gnss"].to_numpy(), "r": res})
    med = df.groupby(["k", "gnss"])["r"].median().unstack("gnss")
    med = med.reindex(np.arange(len(epoch_times)))
    med.index = epoch_times
    return med


def init_clocks(observations: pd.DataFrame, epoch_times: np.ndarray, epoch_xyz: np.ndarray,
                jump_threshold_m: float = DEFAULT_JUMP_THRESHOLD_M, causal: bool = False,
                ref: str | None = None) -> ClockInit:
    """Per-epoch clocks, drift and resets from initial positions (see module doc).

    ``causal``: every value of epoch k from the epochs up to k only (the online localizer):
    the inter-system biases are trailing medians (``ISB_WINDOW_EPOCHS``), a reset is a step
    beyond the threshold after the drift of the steps before it, the drift a trailing median
    of the last jump-free slopes (0 before the second epoch), and an epoch without any clock
    is propagated from the last one before it. Otherwise (the reference solution) whole-drive
    medians and centred smoothing. ``ref``: the constellation the inter-system biases are
    taken against (default: the one with the most epochs; causal: GPS if present)."""
    med = epoch_clocks(observations, epoch_times, epoch_xyz)
    gnss = [g for g in med.columns if med[g].notna().any()]
    if causal:
        return _causal_clocks(med, gnss, np.asarray(epoch_times, np.float64),
                              jump_threshold_m, ref)
    counts = med[gnss].notna().sum().to_numpy()
    ref = ref if ref in gnss else gnss[int(np.argmax(counts))]
    # Resets hit every constellation alike: the inter-system bias is free of them.
    isb = {g: float(np.nanmedian((med[g] - med[ref]).to_numpy())) if g != ref else 0.0
           for g in gnss}
    isb = {g: (v if np.isfinite(v) else 0.0) for g, v in isb.items()}
    aligned = np.column_stack([med[g].to_numpy() - isb[g] for g in gnss])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # epochs without any satellite
        common = np.nanmedian(aligned, axis=1) if aligned.size else np.zeros(len(epoch_times))
    t = np.asarray(epoch_times, np.float64)
    k_ok = np.flatnonzero(np.isfinite(common))
    jump = np.zeros(len(t), bool)
    jump_m = np.zeros(len(t))
    drift = np.zeros(len(t))
    if len(k_ok) >= 2:
        dt = np.diff(t[k_ok])
        dc = np.diff(common[k_ok])
        slope = dc / dt
        drift_ref = float(np.median(slope))
        step = dc - drift_ref * dt
        is_jump = np.abs(step) > jump_threshold_m
        jump[k_ok[1:][is_jump]] = True
        jump_m[k_ok[1:][is_jump]] = step[is_jump]
        # Drift from the jump-free steps, smoothed over a few epochs.
        s = pd.Series(np.where(is_jump, np.nan, slope))
        s = s.rolling(5, center=True, min_periods=1).median()
        s = s.interpolate(limit_direction="both").fillna(drift_ref)
        drift_at = np.interp(t, t[k_ok[1:]], s.to_numpy())
        drift[:] = drift_at
        # Fill epochs without any clock by propagating the drift between jump-free neighbours.
        seg = np.cumsum(jump)
        filled = common.copy()
        for sid in np.unique(seg):
            m = seg == sid
            good = m & np.isfinite(common)
            if good.any():
                k0 = np.flatnonzero(good)[0]
                miss = m & ~np.isfinite(common)
                filled[miss] = common[k0] + drift_ref * (t[miss] - t[k0])
        common = filled
    common = np.where(np.isfinite(common), common, 0.0)
    isb_k = np.tile([isb[g] for g in gnss], (len(t), 1)) if gnss else np.zeros((len(t), 0))
    return _clock_init(t, gnss, med, common, isb_k, drift, jump, jump_m)


#: causal inter-system biases: the median over this many epochs up to each one
ISB_WINDOW_EPOCHS = 600
#: causal drift: the median slope of this many jump-free steps up to each epoch
DRIFT_WINDOW_STEPS = 5
#: causal reset test: the drift of this many jump-free steps before a step
JUMP_DRIFT_STEPS = 30


def _causal_clocks(med: pd.DataFrame, gnss: list[str], t: np.ndarray, jump_threshold_m: float,
                   ref: str | None) -> ClockInit:
    """``init_clocks`` with every value of epoch k from epochs up to k (``causal=True``)."""
    n = len(t)
    if not gnss:
        z = np.zeros(n)
        return ClockInit(t, [], np.zeros((n, 0)), z, np.zeros(n, bool), z.copy())
    ref = ref if ref in gnss else ("G" if "G" in gnss else gnss[0])
    isb_k = np.column_stack([
        np.zeros(n) if g == ref else
        pd.Series((med[g] - med[ref]).to_numpy()).rolling(ISB_WINDOW_EPOCHS, min_periods=1)
        .median().ffill().fillna(0.0).to_numpy() for g in gnss])
    aligned = np.column_stack([med[g].to_numpy() for g in gnss]) - isb_k
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # epochs without any satellite
        common = np.nanmedian(aligned, axis=1)
    jump = np.zeros(n, bool)
    jump_m = np.zeros(n)
    drift = np.zeros(n)
    slopes: list[float] = []  # jump-free slopes so far
    last = None  # the last epoch with a clock
    for k in range(n):
        if np.isfinite(common[k]):
            if last is not None:
                dt = t[k] - t[last]
                recent = slopes[-JUMP_DRIFT_STEPS:]
                drift_ref = float(np.median(recent)) if recent else 0.0
                step = common[k] - common[last] - drift_ref * dt
                if abs(step) > jump_threshold_m:
                    jump[k], jump_m[k] = True, step
                else:
                    slopes.append((common[k] - common[last]) / dt)
            last = k
        elif last is not None:
            # no clock at this epoch: the last one propagated by the drift so far
            common[k] = common[last] + drift[last] * (t[k] - t[last])
        if slopes:
            drift[k] = float(np.median(slopes[-DRIFT_WINDOW_STEPS:]))
    common = np.where(np.isfinite(common), common, 0.0)
    return _clock_init(t, gnss, med, common, isb_k, drift, jump, jump_m)


def _clock_init(t, gnss, med, common, isb_k, drift, jump, jump_m) -> ClockInit:
    """The ClockInit of the common clock: each constellation's own median where it has one,
    else the common clock plus its inter-system bias."""
    clock = np.column_stack([np.where(np.isfinite(med[g].to_numpy()), med[g].to_numpy(),
                                      common + isb_k[:, i]) for i, g in enumerate(gnss)]) \
        if gnss else np.zeros((len(t), 0))
    return ClockInit(times=t, gnss=list(gnss), clock_m=clock, drift_mps=drift, jump=jump,
                     jump_m=jump_m, isb_m=isb_k)


def clock_m_to_s(clock_m):
    """Metres of range -> seconds of receiver clock."""
    return np.asarray(clock_m, np.float64) / C_MPS
