"""The localization problem that every solver shares, and its epoch step.

``LocalizationProblem.build`` turns the observations, odometry and WLS fixes of a run into
what the solvers need: the epochs (``graph.Epochs``), the WLS start of every epoch, the
receiver clocks, constellations and inter-system biases, the odometry at the epochs and the
local frame. Its methods are the pieces every solver is made of:

- ``wls_state(k)`` / ``predict(k, prev, anchor)``: the start of a chain, or the motion
  model's prediction of epoch k from the previous estimate;
- ``epoch(k, initial, chained, noise)``: **the epoch step** -- the pseudoranges of epoch k
  that pass the gross-error bound and (chained) the innovation gate at the initial state,
  the ``EpochContext`` of those pseudoranges and their noise (``FactorNoise``) from the noise
  model: an ``EpochProblem``;
- ``transition_factors`` / ``unary_factors`` / ``prior_factors`` / ``pseudorange_factors``:
  the native GTSAM factors of an epoch (batch and fixed-lag solvers; the window solver
  evaluates the same model in numpy, ``window.py``);
- ``OnlineRecord``: what an online run keeps per epoch, and its TRAJECTORY table.

The solvers (``batch.py``, ``fixed_lag.py``, ``window.py``) own the order of the steps and
their state (smoother, window); ``localizer.Localizer`` picks one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import gtsam
import numpy as np
import pandas as pd

from gnss_outliers.features.errors import MissingDataError

from . import graph as G
from .clock import ClockInit, init_clocks
from .mixtures import GaussianNoise
from .noise_models import EpochContext, FactorNoise, PseudorangeNoise
from .settings import LocalizerSettings


def innovation_gate(residual_m: np.ndarray, sigma_m: np.ndarray, gnss: np.ndarray,
                    gate_m: float, gate_sigma: float, quantile: float, min_keep: int
                    ) -> np.ndarray:
    """True for rows whose residual (m) lies more than ``gate_m + gate_sigma * sigma_m`` above
    the ``quantile`` of their constellation's residuals (one-sided: NLOS only delays). The
    ``min_keep`` rows lowest above their offset are never gated."""
    r = np.asarray(residual_m, np.float64)
    excess = np.zeros(len(r))
    for g in np.unique(gnss):
        m = gnss == g
        excess[m] = r[m] - np.quantile(r[m], quantile)
    gated = excess > gate_m + gate_sigma * np.asarray(sigma_m, np.float64)
    if (~gated).sum() < min_keep:
        keep = np.argsort(excess / np.maximum(sigma_m, 1e-3))[:min_keep]
        gated[keep] = False
    return gated


#: What a solve may raise when it fails numerically (a singular or indefinite system): the
#: window solver's ``LinAlgError``, GTSAM's C++ exceptions (a ``RuntimeError`` in Python).
#: A solver catches only these, and ``is_solver_failure`` tells GTSAM's numerical failures
#: from any other ``RuntimeError``, which is raised again.
SOLVE_ERRORS = (np.linalg.LinAlgError, RuntimeError)
#: the messages of GTSAM's numerical failures (IndeterminantLinearSystemException,
#: CholeskyFailed, NegativeMatrixException)
GTSAM_FAILURE_MESSAGES = ("Indeterminate linear system", "Indeterminant linear system",
                          "Cholesky", "not positive definite", "negative matrix")


def is_solver_failure(exc: BaseException) -> bool:
    """Whether ``exc`` is the solver's own numerical failure -- a linear-algebra error or
    one of GTSAM's (indeterminate system, failed Cholesky) -- and not a bug."""
    if isinstance(exc, np.linalg.LinAlgError):
        return True
    text = str(exc).lower()
    return (type(exc) is RuntimeError
            and any(m.lower() in text for m in GTSAM_FAILURE_MESSAGES))


def interpolate_wls(wls: pd.DataFrame | None, times: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """WLS positions (K,3) at epoch times, gaps filled by interpolation (not causal: the
    batch solver's start), and an ok mask."""
    x0, ok_at, _ = causal_wls(wls, times)
    w = wls.sort_values("time_gps_s")
    ok = w["ok"].to_numpy(bool) & np.isfinite(w[["x_m", "y_m", "z_m"]].to_numpy()).all(axis=1)
    tw = w["time_gps_s"].to_numpy(np.float64)[ok]
    xyz = w[["x_m", "y_m", "z_m"]].to_numpy(np.float64)[ok]
    return np.column_stack([np.interp(times, tw, xyz[:, i]) for i in range(3)]), ok_at


#: the model of an epoch too poorly observed for a robust one (``robust_min_redundancy``)
GAUSSIAN_NOISE = GaussianNoise()


def causal_wls(wls: pd.DataFrame | None, times: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, int]:
    """WLS positions (K,3) at epoch times as known in real time, an ok mask and the first
    epoch with a valid fix: an epoch's own fix where it has one, else the last valid fix
    before it (held). The epochs before the first valid fix are given that fix (the online
    solvers start there and report them as 'no_fix')."""
    if wls is None or len(wls) == 0:
        raise MissingDataError("localizer: an initial WLS table is required")
    w = wls.sort_values("time_gps_s")
    ok = w["ok"].to_numpy(bool) & np.isfinite(w[["x_m", "y_m", "z_m"]].to_numpy()).all(axis=1)
    tw = w["time_gps_s"].to_numpy(np.float64)[ok]
    xyz = w[["x_m", "y_m", "z_m"]].to_numpy(np.float64)[ok]
    ok_at = np.isin(times, tw)
    if not ok_at.any():
        raise MissingDataError("localizer: the WLS table has no valid fix at any epoch")
    # the last fix at or before each epoch
    j = np.searchsorted(tw, times, side="right") - 1
    first = int(np.flatnonzero(ok_at)[0])
    out = xyz[np.maximum(j, 0)]
    out[:first] = xyz[np.searchsorted(tw, times[first])]
    return out, ok_at, first


#: start velocities: the median of the WLS velocities of this many fixes up to an epoch
START_VELOCITY_FIXES = 9
#: start velocities are clipped to this (m/s per axis)
MAX_START_SPEED_MPS = 40.0


def causal_start_velocities(times: np.ndarray, x0: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Velocity (K,3) to start a chain at each epoch: the median of the velocities between
    consecutive valid WLS fixes over the last ``START_VELOCITY_FIXES`` fixes up to it (zero
    until a second fix), clipped to ``MAX_START_SPEED_MPS``."""
    v0 = np.zeros_like(x0)
    kf = np.flatnonzero(ok)
    if len(kf) < 2:
        return v0
    v = np.diff(x0[kf], axis=0) / np.diff(times[kf])[:, None]  # belongs to fixes kf[1:]
    med = pd.DataFrame(v).rolling(START_VELOCITY_FIXES - 1, min_periods=1).median().to_numpy()
    # each epoch takes the median of the fixes up to it
    j = np.searchsorted(kf[1:], np.arange(len(times)), side="right") - 1
    have = j >= 0
    v0[have] = med[j[have]]
    return np.clip(v0, -MAX_START_SPEED_MPS, MAX_START_SPEED_MPS)


def centred_start_velocities(times: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """Start velocities of the batch solver (not causal): the differences of the start
    positions, a centred median over ``START_VELOCITY_FIXES`` epochs, clipped."""
    v0 = np.zeros_like(x0)
    if len(times) > 1:
        v = np.diff(x0, axis=0) / np.diff(times)[:, None]
        v0[1:] = v
        v0[0] = v[0]
        v0 = pd.DataFrame(v0).rolling(START_VELOCITY_FIXES, center=True,
                                      min_periods=1).median().to_numpy()
    return np.clip(v0, -MAX_START_SPEED_MPS, MAX_START_SPEED_MPS)


@dataclass
class EpochState:
    """Position (ECEF m), velocity (m/s), receiver clock per constellation (m) and the common
    clock drift (m/s) of one epoch."""

    x: np.ndarray
    v: np.ndarray
    clocks_m: dict[str, float]
    drift_mps: float


@dataclass
class EpochProblem:
    """Epoch k as a solver enters it: its initial state (prediction or WLS), whether it is
    chained to the previous epoch, the receiver clock reset into it (m, or None), the rows of
    the epoch its pseudorange factors use (``mask``, over all rows of the epoch), the
    residuals of every row at the initial state, and the noise model, context and
    ``FactorNoise`` of the used rows."""

    k: int
    time_gps_s: float
    initial: EpochState
    chained: bool
    jump_m: float | None
    mask: np.ndarray
    residual0: np.ndarray | None
    noise: PseudorangeNoise
    context: EpochContext
    factor_noise: list[FactorNoise] = field(default_factory=list)

    @property
    def n_used(self) -> int:
        return int(self.mask.sum())


@dataclass
class LocalizationProblem:
    """A run's epochs and everything derived from its inputs (see the module docstring)."""

    settings: LocalizerSettings
    noise: PseudorangeNoise
    ep: G.Epochs
    x0: np.ndarray
    wls_ok: np.ndarray
    clocks: ClockInit
    gnss: list[str]
    ref: str
    #: (K, G) inter-system bias of each constellation of ``gnss`` against ``ref`` (m) known at
    #: each epoch
    isb: np.ndarray
    od: G.OdometryAtEpochs | None
    frame: np.ndarray
    v0: np.ndarray
    #: the first epoch with a valid WLS fix: the online solvers start there
    first_fix: int = 0
    #: built for an online run (every value of epoch k from the inputs up to k)
    causal: bool = True
    events: list[dict] = field(default_factory=list)

    @classmethod
    def build(cls, observations: pd.DataFrame, odometry: pd.DataFrame | None,
              wls: pd.DataFrame, noise: PseudorangeNoise, settings: LocalizerSettings,
              adjust: Callable[[pd.DataFrame], pd.DataFrame] | None = None,
              causal: bool = True) -> LocalizationProblem:
        """The problem of a run. ``causal`` (online): every value of epoch k -- start
        position and velocity, clocks, inter-system biases, odometry -- from the inputs up to
        k; otherwise (batch) the WLS start is interpolated across gaps, start velocities are
        centred medians and the clocks whole-drive medians."""
        s = settings
        obs = adjust(observations) if adjust is not None else observations
        ep = G.prepare_epochs(obs, s.elevation_mask_deg, s.use_source_variance)
        if ep.n == 0:
            raise MissingDataError("localizer: no observations")
        if causal:
            x0, wls_ok, first = causal_wls(wls, ep.times)
        else:
            (x0, wls_ok), first = interpolate_wls(wls, ep.times), 0
        sub = obs.iloc[ep.row_index[ep.usable]]
        present = ep.constellations()
        ref = "G" if "G" in present else present[0]
        ci = init_clocks(sub, ep.times, x0, s.jump_threshold_m, causal=causal,
                         ref=ref if causal else None)
        gnss = ci.gnss or present
        ref = ref if ref in gnss else gnss[0]
        if causal:
            i_ref = gnss.index(ref)
            isb = (ci.isb_m - ci.isb_m[:, [i_ref]]) if ci.gnss else np.zeros((ep.n, len(gnss)))
            v0 = causal_start_velocities(ep.times, x0, wls_ok)
        else:
            isb = np.tile([float(np.median(ci.clock_m[:, i] - ci.clock_m[:, gnss.index(ref)]))
                           for i in range(len(gnss))], (ep.n, 1))
            v0 = centred_start_velocities(ep.times, x0)
        od = G.odometry_at_epochs(odometry, ep.times) if s.use_odometry else None
        frame = G.local_frame(x0[first])
        return cls(s, noise, ep, x0, wls_ok, ci, gnss, ref, isb, od, frame, v0, first, causal)

    @property
    def n(self) -> int:
        return self.ep.n

    # ------------------------------------------------------------------ states
    def wls_state(self, k: int) -> EpochState:
        """Epoch k from its WLS fix and the clock initialisation: the start of a chain."""
        ci = self.clocks
        return EpochState(self.x0[k], self.v0[k],
                          {g: ci.clock_m[k, i] for i, g in enumerate(self.gnss)},
                          ci.drift_mps[k])

    def isb_at(self, k: int) -> dict[str, float]:
        """The inter-system bias (m) of each constellation against ``ref`` known at epoch k."""
        return {g: float(self.isb[k, i]) for i, g in enumerate(self.gnss)}

    def jump_into(self, k: int) -> float | None:
        """The receiver clock reset (m) between epochs k-1 and k, None without one."""
        return float(self.clocks.jump_m[k]) if self.clocks.jump[k] else None

    def predict(self, k: int, prev: EpochState, anchor: G.HeadingAnchor | None
                ) -> EpochState:
        """Epoch k predicted from the previous epoch's estimate: motion model, odometry speed
        along the anchored direction of travel, clock drift and a detected receiver reset.
        The epoch after the run's first fix, whose estimate knew no velocity and no clock drift
        (one epoch is all a causal start has), starts from its own initialisation instead: its
        WLS fix, the velocity of the two fixes, its clocks and the drift between them."""
        ep, s = self.ep, self.settings
        if k - 1 == self.first_fix and self.wls_ok[k] and self.causal:
            st = self.wls_state(k)
            v = G.predicted_velocity(st.v, anchor, self.od, k, self.frame, s.odometry_noise)
            return EpochState(st.x, v, st.clocks_m, st.drift_mps)
        dt = ep.times[k] - ep.times[k - 1]
        clk = {g: prev.clocks_m[g] + prev.drift_mps * dt for g in self.gnss}
        jump = self.jump_into(k)
        if jump is not None:
            clk = {g: clk[g] + jump for g in self.gnss}
        v = G.predicted_velocity(prev.v, anchor, self.od, k, self.frame, s.odometry_noise)
        return EpochState(prev.x + 0.5 * (prev.v + v) * dt, v, clk, prev.drift_mps)

    def read(self, values: gtsam.Values, k: int) -> EpochState:
        return EpochState(*G.read_epoch(values, k, self.gnss))

    def update_anchor(self, anchor: G.HeadingAnchor | None, k: int, v: np.ndarray
                      ) -> G.HeadingAnchor | None:
        return G.update_heading_anchor(anchor, self.od, k, v, self.frame,
                                       self.settings.odometry_noise)

    # ------------------------------------------------------------------ the epoch step
    def gross_mask(self, k: int, state: EpochState) -> tuple[np.ndarray, np.ndarray | None]:
        """Usable rows of epoch k whose residual at ``state`` is within the gross bound (the
        rest are reported as faults), and the residuals of every row there."""
        ep = self.ep
        sl = ep.rows(k)
        use = ep.usable[sl].copy()
        if not use.any():
            return use, None
        res = G.epoch_residuals(ep, k, state.x, state.clocks_m)
        # The median per constellation absorbs a clock that is off at the initial guess.
        dev = res.copy()
        for g in set(ep.gnss[sl][use]):
            m = use & (ep.gnss[sl] == g)
            dev[m] = res[m] - np.median(res[m])
        bad = use & (np.abs(dev) > self.settings.gross_error_m)
        for i in np.flatnonzero(bad):
            self.events.append({"event": "fault", "time_gps_s": float(ep.times[k]),
                                "sv_id": str(ep.sv_id[sl][i]), "residual_m": float(dev[i])})
        return use & ~bad, res

    def gate(self, k: int, mask: np.ndarray, residual_m: np.ndarray | None,
             noise: PseudorangeNoise | None = None) -> np.ndarray:
        """Epoch k's rows ``mask`` less those the innovation gate rejects at ``residual_m`` (m,
        all rows of the epoch), for the rows of ``noise`` (default: the run's model)."""
        s = self.settings
        model = self.noise if noise is None else noise
        gate_m = s.gate_m(model.ungated)
        if gate_m is None or residual_m is None or mask.sum() <= s.min_sats:
            return mask
        ep = self.ep
        sl = ep.rows(k)
        idx = np.flatnonzero(mask)
        res = residual_m[idx]
        if s.gates_learned_offsets(model.ungated):
            offset = model.learned_offset_m(self.context(k, mask))
            if offset is not None:
                res = res - offset
        gated = innovation_gate(res, ep.sigma_m[sl][idx], ep.gnss[sl][idx],
                                gate_m, s.innovation_gate_sigma,
                                s.innovation_quantile, s.min_sats)
        out = mask.copy()
        out[idx[gated]] = False
        return out

    def context(self, k: int, mask: np.ndarray, motion_delta_m: float | None = None
                ) -> EpochContext:
        """The EpochContext of epoch k's rows ``mask``."""
        ep = self.ep
        sl = ep.rows(k)
        return EpochContext(k, float(ep.times[k]), ep.sv_id[sl][mask], ep.gnss[sl][mask],
                            ep.sigma_m[sl][mask], motion_delta_m)

    def epoch(self, k: int, initial: EpochState, chained: bool, noise: PseudorangeNoise,
              prev_x: np.ndarray | None = None) -> EpochProblem:
        """The epoch step shared by the online solvers (see the module docstring):
        ``chained`` epochs (predicted from the previous estimate ``prev_x``) are gated and
        their noise chosen at the predicted residuals; a chain's first epoch at none."""
        mask, res0 = self.gross_mask(k, initial)
        if chained:
            mask = self.gate(k, mask, res0, noise)
        floor = self.settings.robust_min_redundancy
        if floor is not None and mask.any() and self.redundancy(k, mask) < floor:
            noise = GAUSSIAN_NOISE  # too few pseudoranges to tell an outlier
        motion = (float(np.linalg.norm(initial.x - prev_x))
                  if chained and prev_x is not None else None)
        ctx = self.context(k, mask, motion)
        fn: list[FactorNoise] = []
        if mask.any():
            r = res0[mask] if (chained and res0 is not None) else None
            fn = noise.factor_noise(ctx, r)
        return EpochProblem(k, float(self.ep.times[k]), initial, chained,
                            self.jump_into(k) if chained else None, mask, res0, noise, ctx, fn)

    def redundancy(self, k: int, mask: np.ndarray) -> int:
        """Pseudoranges of epoch k's rows ``mask`` beyond its unknowns (position and one
        clock per constellation among them)."""
        g = self.ep.gnss[self.ep.rows(k)][mask]
        return int(mask.sum()) - 3 - len(set(g.tolist()))

    def record_solve_failure(self, t: float, exc: BaseException) -> None:
        """Record an online solve that failed numerically at time ``t`` as a
        'solve_failed' event; anything else (``is_solver_failure``) is a bug and raised
        again."""
        if not is_solver_failure(exc):
            raise exc
        self.events.append({"event": "solve_failed", "time_gps_s": float(t),
                            "error": str(exc)[:120]})

    def locked_on(self, e: EpochProblem, est: EpochState) -> bool:
        """The lock-on guard's test (``LocalizerSettings.lock_on_*``): the estimate of epoch
        e strayed ``lock_on_wls_m`` from the epoch's valid WLS fix and more than
        ``lock_on_fraction`` of its pseudoranges sit beyond ``lock_on_sigma`` of the noise its
        model gives them at the estimate -- the a-priori sigma for a static kernel; for a
        mixture the chosen component (shift and sigma), so an NLOS pseudorange that a wide
        component explains does not count, and the test fires on a mixture that locked onto
        the wrong satellites, not on every NLOS-heavy epoch."""
        s = self.settings
        k = e.k
        if (s.lock_on_fraction is None or e.n_used < s.min_sats or not self.wls_ok[k]
                or np.linalg.norm(est.x - self.x0[k]) <= s.lock_on_wls_m):
            return False
        res = self.residuals(k, est)[e.mask]
        fn = e.noise.factor_noise(e.context, res) if e.noise.iterative else e.factor_noise
        shift = np.array([f.shift_m for f in fn])
        sigma = np.array([f.sigma_m for f in fn])
        z = np.abs(res - shift) / sigma
        return float(np.mean(z > s.lock_on_sigma)) > s.lock_on_fraction

    def residuals(self, k: int, state: EpochState) -> np.ndarray:
        """Measured minus modelled (m) for every row of epoch k at ``state``."""
        return G.epoch_residuals(self.ep, k, state.x, state.clocks_m)

    # ------------------------------------------------------------------ GTSAM factors
    def odometry_step(self, k0: int, k1: int, direction: np.ndarray | None
                      ) -> G.OdometryStep | None:
        """The odometry terms between epochs k0 and k1 (``direction``: the velocity the
        heading rows are split along, e.g. the prediction of k1); None without odometry."""
        if self.od is None:
            return None
        ep = self.ep
        return G.odometry_step(k0, k1, ep.times[k0], ep.times[k1], self.od, self.frame,
                               self.settings.odometry_noise, direction)

    def transition_factors(self, k0: int, k1: int, jump_m: float | None,
                           direction: np.ndarray | None) -> list[gtsam.NonlinearFactor]:
        """Motion, clock and odometry factors between epochs k0 and k1."""
        s, ep = self.settings, self.ep
        t0, t1 = ep.times[k0], ep.times[k1]
        fs = [G.motion_factor(k0, k1, t0, t1, s.motion_q_m2ps3)]
        fs += G.clock_factors(k0, k1, t1 - t0, self.gnss, self.ref, jump_m,
                              self.isb_at(k1), s.process_noise())
        return fs + G.odometry_factors(k0, k1, self.odometry_step(k0, k1, direction))

    def unary_factors(self, k: int) -> list[gtsam.NonlinearFactor]:
        s = self.settings
        if s.vertical_velocity_sigma_mps:
            return [G.vertical_velocity_factor(k, self.frame[2], s.vertical_velocity_sigma_mps)]
        return []

    def prior_sigmas(self) -> tuple[float, float, float, float]:
        s = self.settings
        return (s.prior_position_sigma_m, s.prior_velocity_sigma_mps, s.prior_clock_sigma_m,
                s.prior_drift_sigma_mps)

    def prior_factors(self, k: int, state: EpochState,
                      sigmas: tuple[float, float, float, float] | None = None
                      ) -> list[gtsam.NonlinearFactor]:
        """Loose priors anchoring a chain's first epoch at ``state`` (default sigmas: the
        settings' prior_*)."""
        return G.epoch_prior_factors(k, state.x, state.v, state.clocks_m, state.drift_mps,
                                     self.gnss, *(sigmas or self.prior_sigmas()))

    def pseudorange_factors(self, k: int, mask: np.ndarray, noises: list[FactorNoise]
                            ) -> list[gtsam.NonlinearFactor]:
        return G.pseudorange_factors(self.ep, k, mask, noises)

    def insert_values(self, values: gtsam.Values, k: int, state: EpochState) -> None:
        G.insert_epoch_values(values, k, state.x, state.v, state.clocks_m, state.drift_mps,
                              self.gnss)

    # ------------------------------------------------------------------ output
    def residual_table(self, res_all: list[tuple[int, np.ndarray]]) -> pd.DataFrame | None:
        """Residuals (m) of the final estimate, one row per observation, for feedback."""
        if not res_all:
            return None
        ep = self.ep
        ks = [k for k, _ in res_all]
        sl = [np.arange(ep.start[k], ep.start[k + 1]) for k in ks]
        idx = np.concatenate(sl)
        return pd.DataFrame({
            "time_gps_s": np.repeat(ep.times[ks], [len(a) for a in sl]),
            "sv_id": ep.sv_id[idx], "residual_m": np.concatenate([r for _, r in res_all]),
            "used": ep.usable[idx]})

    def trajectory_table(self, xyz, solve_ms, mode: str, n_sats, status) -> pd.DataFrame:
        """The TRAJECTORY table of a run (``err2d_m`` left NaN for the scorer)."""
        xyz = np.asarray(xyz, np.float64)
        if not np.isfinite(xyz).all():  # never hand NaN on
            raise AssertionError("non-finite trajectory")
        ep = self.ep
        return pd.DataFrame({"time_gps_s": ep.times, "x_m": xyz[:, 0], "y_m": xyz[:, 1],
                             "z_m": xyz[:, 2], "err2d_m": np.nan, "solve_ms": solve_ms,
                             "mode": mode, "variant": self.noise.name,
                             "n_sats": n_sats, "status": np.asarray(status).astype(object)})


class OnlineRecord:
    """What an online run keeps per epoch (estimate, estimate on leaving the solver's window,
    wall and CPU ms, satellites used, status, residuals) and the bookkeeping that closes an
    epoch: its time and its residuals handed back to the noise model."""

    def __init__(self, problem: LocalizationProblem):
        n = problem.n
        self.problem = problem
        self.xyz = np.zeros((n, 3))
        self.smooth = np.full((n, 3), np.nan)
        self.solve_ms = np.zeros(n)
        self.cpu_ms = np.zeros(n)
        self.n_sats = np.zeros(n, np.int64)
        self.status = np.array(["ok"] * n, dtype=object)
        # before the first WLS fix nothing is known in real time: no estimate is made
        self.status[:problem.first_fix] = "no_fix"
        self.xyz[:problem.first_fix] = problem.x0[:problem.first_fix]
        self.res_all: list[tuple[int, np.ndarray]] = []
        self.residuals: pd.DataFrame | None = None

    def close_epoch(self, e: EpochProblem, est: EpochState, x_prev: np.ndarray | None,
                    t0: float, c0: float) -> None:
        """Epoch e's time (from ``perf_counter`` t0 and ``thread_time`` c0) and its residuals
        at the estimate, handed to the problem's noise model (an adaptive one learns)."""
        p = self.problem
        k = e.k
        self.solve_ms[k] = (time.perf_counter() - t0) * 1e3
        self.cpu_ms[k] = (time.thread_time() - c0) * 1e3
        res = p.residuals(k, est)
        self.res_all.append((k, res))
        moved = 0.0 if x_prev is None else float(np.linalg.norm(est.x - x_prev))
        if e.mask.any():
            p.noise.observe(p.context(k, e.mask, moved), res[e.mask])
        self.xyz[k] = est.x

    def table(self) -> pd.DataFrame:
        """The TRAJECTORY table (mode 'online') with the ``*_smoothed_m`` columns (the online
        estimate where an epoch never left the window); stores the residuals."""
        p = self.problem
        smooth = np.where(np.isfinite(self.smooth), self.smooth, self.xyz)
        self.residuals = p.residual_table(self.res_all)
        nb = int((self.status == "bridged").sum())
        if nb:
            p.events.append({"event": "bridged", "mode": "online", "count": nb})
        out = p.trajectory_table(self.xyz, self.solve_ms, "online", self.n_sats, self.status)
        out["x_smoothed_m"], out["y_smoothed_m"], out["z_smoothed_m"] = smooth.T
        return out
