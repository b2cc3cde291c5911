"""Reference solution that makes the labels: receiver clocks (and states) per epoch.

With ground truth, positions are held by tight priors at the GT track interpolated to the
epoch times, pseudoranges enter through a robust (Cauchy) kernel and the bias + drift clock
model ties epochs together: what remains to estimate is essentially the receiver clock per
constellation, which a robust kernel estimates without letting NLOS pseudoranges pull it.
Without ground truth the multi-sensor factor graph (GNSS + odometry + motion prior, robust
kernel) is the reference (mode 'multi_sensor_fgo').
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import gtsam
import numpy as np
import pandas as pd

from gnss_outliers.features.constants import C_MPS
from gnss_outliers.features.errors import MissingDataError

from . import graph as G
from .clock import init_clocks
from .evaluation import ground_truth_at
from .localizer import Localizer, LocalizerSettings
from . import one_sided, scaled_gauss_newton
from .noise_models import EpochContext, FactorNoise, Kernel, PseudorangeNoise

#: reference kernel -> the localizer's kernel name ('lower_cauchy': the one-sided Cauchy)
_KERNELS = {"cauchy": "cauchy", "huber": "huber", "gaussian": "gaussian",
            "lower_cauchy": one_sided.NAME}


@dataclass
class ReferenceSettings:
    """gt_sigma_m: position prior std at GT points; kernel/kernel_k: robust kernel on the
    whitened residual; solver: 'batch' (``scaled_gauss_newton``) or 'incremental' (ISAM2 epoch
    by epoch, then the full smoothed estimate)."""

    gt_sigma_m: float = 0.05
    kernel: str = "cauchy"
    kernel_k: float = 1.0
    #: 'lower_cauchy' only: the Cauchy constant for pseudoranges shorter than modelled
    kernel_k_short: float = 0.65
    solver: str = "batch"
    elevation_mask_deg: float = 0.0
    clock_bias_q_m2ps: float = 1.0
    clock_drift_q_m2ps3: float = 1.0
    motion_q_m2ps3: float = 1.0
    max_iterations: int = 100
    gt_max_gap_s: float = 1.5
    jump_threshold_m: float = 3000.0


class _KernelNoise(PseudorangeNoise):
    """A static robust kernel over the a-priori sigma (internal default for the reference)."""

    def __init__(self, kernel: str, k: float, k_short: float = 0.65):
        if kernel not in _KERNELS:
            raise ValueError(f"unknown reference kernel '{kernel}'; valid: {', '.join(_KERNELS)}")
        self.name = kernel
        name = _KERNELS[kernel]
        self.kernel = (Kernel() if name == "gaussian" else
                       Kernel(name, k, k_short if name == one_sided.NAME else None))

    def factor_noise(self, ctx: EpochContext, residual_m):
        return [FactorNoise(float(s), 0.0, self.kernel) for s in ctx.sigma_m]


def _gt_velocity(gt: pd.DataFrame, times: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    if {"vx_mps", "vy_mps", "vz_mps"} <= set(gt.columns) and \
            np.isfinite(gt[["vx_mps", "vy_mps", "vz_mps"]].to_numpy()).all():
        g = gt.sort_values("time_gps_s")
        tg = g["time_gps_s"].to_numpy(np.float64)
        return np.column_stack([np.interp(times, tg, g[c].to_numpy(np.float64))
                                for c in ("vx_mps", "vy_mps", "vz_mps")])
    if len(times) < 2:
        return np.zeros_like(xyz)
    return np.gradient(xyz, times, axis=0)


def solve_reference(observations: pd.DataFrame, ground_truth: pd.DataFrame | None,
                    odometry: pd.DataFrame | None, wls: pd.DataFrame | None,
                    settings: ReferenceSettings | None = None) -> tuple[pd.DataFrame, dict]:
    """Reference states per epoch (REFERENCE schema + ``clock_<X>_m`` per constellation) and
    info {'solve_s', 'mode', 'n_epochs', 'ms_per_epoch', 'clock_jumps'}.

    With ground truth only the epochs covered by it are solved."""
    s = settings or ReferenceSettings()
    if ground_truth is None or len(ground_truth) == 0:
        return _reference_fgo(observations, odometry, wls, s)
    t_start = time.perf_counter()
    ep_all = G.prepare_epochs(observations, s.elevation_mask_deg)
    gt_xyz = ground_truth_at(ground_truth, ep_all.times, s.gt_max_gap_s)
    covered = np.isfinite(gt_xyz).all(axis=1)
    if not covered.any():
        raise MissingDataError("reference: ground truth covers no observation epoch")
    keep = np.isin(observations["time_gps_s"].to_numpy(np.float64), ep_all.times[covered])
    obs = observations[keep]
    ep = G.prepare_epochs(obs, s.elevation_mask_deg)
    xyz = ground_truth_at(ground_truth, ep.times, s.gt_max_gap_s)
    vel = _gt_velocity(ground_truth, ep.times, xyz)
    sub = obs.iloc[ep.row_index[ep.usable]]
    ci = init_clocks(sub, ep.times, xyz, s.jump_threshold_m)
    gnss = ci.gnss
    ref = "G" if "G" in gnss else gnss[0]
    isb = {g: float(np.median(ci.clock_m[:, i] - ci.clock_m[:, gnss.index(ref)]))
           for i, g in enumerate(gnss)}
    pn = G.ProcessNoise(motion_q=s.motion_q_m2ps3, clock_bias_q=s.clock_bias_q_m2ps,
                        clock_drift_q=s.clock_drift_q_m2ps3)
    noise = _KernelNoise(s.kernel, s.kernel_k, s.kernel_k_short)
    pos_noise = gtsam.noiseModel.Isotropic.Sigma(3, s.gt_sigma_m)

    def epoch_graph(k):
        g = gtsam.NonlinearFactorGraph()
        v = gtsam.Values()
        clk = {gg: ci.clock_m[k, i] for i, gg in enumerate(gnss)}
        G.insert_epoch_values(v, k, xyz[k], vel[k], clk, ci.drift_mps[k], gnss)
        g.add(gtsam.PriorFactorPoint3(G.X(k), xyz[k], pos_noise))
        if k == 0 or (ep.times[k] - ep.times[k - 1]) > 30.0:
            # A new chain: loose priors on velocity, clocks and drift.
            for f in G.epoch_prior_factors(k, xyz[k], vel[k], clk, ci.drift_mps[k], gnss,
                                           10.0, 5.0, 1e4, 100.0)[1:]:
                g.add(f)
        else:
            t0, t1 = ep.times[k - 1], ep.times[k]
            g.add(G.motion_factor(k - 1, k, t0, t1, pn.motion_q))
            jump = ci.jump_m[k] if ci.jump[k] else None
            for f in G.clock_factors(k - 1, k, t1 - t0, gnss, ref, jump, isb, pn):
                g.add(f)
        sl = ep.rows(k)
        m = ep.usable[sl]
        if m.any():
            ctx = EpochContext(k, float(ep.times[k]), ep.sv_id[sl][m], ep.gnss[sl][m],
                               ep.sigma_m[sl][m])
            fn = noise.factor_noise(ctx, None)
            for f in G.pseudorange_factors(ep, k, m, fn):
                g.add(f)
        return g, v

    t_solve = time.perf_counter()
    if s.solver == "incremental":
        isam = gtsam.ISAM2(G.isam2_params(gnss))
        per_epoch = np.zeros(ep.n)
        for k in range(ep.n):
            t0 = time.perf_counter()
            g, v = epoch_graph(k)
            isam.update(g, v)
            per_epoch[k] = time.perf_counter() - t0
        est = isam.calculateEstimate()
        ms_per_epoch = float(per_epoch.mean() * 1e3)
    else:
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        for k in range(ep.n):
            g, v = epoch_graph(k)
            graph.push_back(g)
            values.insert(v)
        est = scaled_gauss_newton.optimize(graph, values, s.max_iterations).values
        ms_per_epoch = (time.perf_counter() - t_solve) * 1e3 / ep.n
    rows = []
    for k in range(ep.n):
        x, v, clk, d = G.read_epoch(est, k, gnss)
        rows.append((ep.times[k], *x, *v, d, *[clk[g] for g in gnss]))
    out = pd.DataFrame(rows, columns=["time_gps_s", "x_m", "y_m", "z_m", "vx_mps", "vy_mps",
                                      "vz_mps", "clock_drift_mps",
                                      *[f"clock_{g}_m" for g in gnss]])
    out["mode"] = "ground_truth_priors"
    info = {"solve_s": time.perf_counter() - t_start, "mode": "ground_truth_priors",
            "solver": s.solver, "n_epochs": int(ep.n), "n_pseudoranges": int(ep.usable.sum()),
            "ms_per_epoch": ms_per_epoch, "clock_jumps": ci.n_jumps,
            "epochs_without_gt": int((~covered).sum())}
    return out, info


def _reference_fgo(observations, odometry, wls, s: ReferenceSettings):
    t0 = time.perf_counter()
    if wls is None:
        raise MissingDataError("reference without ground truth needs an initial WLS table")
    ls = LocalizerSettings(motion_q_m2ps3=s.motion_q_m2ps3, clock_bias_q_m2ps=s.clock_bias_q_m2ps,
                           clock_drift_q_m2ps3=s.clock_drift_q_m2ps3,
                           elevation_mask_deg=s.elevation_mask_deg,
                           max_iterations=s.max_iterations, jump_threshold_m=s.jump_threshold_m)
    loc = Localizer(_KernelNoise(s.kernel, s.kernel_k, s.kernel_k_short), ls)
    loc.run_batch(observations, odometry, wls)
    out = loc.last_states.copy()
    out["mode"] = "multi_sensor_fgo"
    info = {"solve_s": time.perf_counter() - t0, "mode": "multi_sensor_fgo", "solver": "batch",
            "n_epochs": int(len(out)), "events": loc.events}
    return out, info


def pseudorange_error(observations: pd.DataFrame, reference: pd.DataFrame,
                      tol_s: float = 1e-3) -> np.ndarray:
    """Measured minus modelled pseudorange (m) per observation row (input order): the model is
    geometry + Sagnac + the receiver clock of the row's constellation - satellite clock + iono
    + tropo at the reference state of its epoch. NaN where the epoch has no reference (or the
    constellation no clock column)."""
    ref = reference.sort_values("time_gps_s")
    tr = ref["time_gps_s"].to_numpy(np.float64)
    t = observations["time_gps_s"].to_numpy(np.float64)
    j = np.clip(np.searchsorted(tr, t), 0, len(tr) - 1)
    j0 = np.clip(j - 1, 0, len(tr) - 1)
    j = np.where(np.abs(tr[j0] - t) < np.abs(tr[j] - t), j0, j)
    matched = np.abs(tr[j] - t) <= tol_s
    rx = ref[["x_m", "y_m", "z_m"]].to_numpy(np.float64)[j]
    sat = observations[["x_sv_m", "y_sv_m", "z_sv_m"]].to_numpy(np.float64)
    gnss = observations["gnss"].to_numpy().astype(str)
    clk = np.full(len(t), np.nan)
    for g in np.unique(gnss):
        col = f"clock_{g}_m"
        if col in ref.columns:
            m = gnss == g
            clk[m] = ref[col].to_numpy(np.float64)[j[m]]
    measured = (observations["pseudorange_m"].to_numpy(np.float64)
                + observations["clock_sv_m"].to_numpy(np.float64)
                - observations["iono_m"].to_numpy(np.float64)
                - observations["tropo_m"].to_numpy(np.float64))
    err = measured - G.modelled_range_m(sat, rx) - clk
    return np.where(matched, err, np.nan)


__all__ = ["ReferenceSettings", "solve_reference", "pseudorange_error", "C_MPS"]
