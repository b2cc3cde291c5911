"""Robust GNSS localizer: batch Levenberg-Marquardt and online fixed-lag smoothing.

The graph is the one of ``graph.py``; the pseudorange noise comes from a
``PseudorangeNoise`` variant. Per-satellite overrides for closed-loop strategies are read from
optional observation columns: ``exclude`` (bool: leave the row out), ``sigma_scale``
(multiplies the a-priori sigma) and ``pr_correction_m`` (subtracted from the pseudorange).
An ``adjust`` callable, when given, maps the observations DataFrame to one with those columns
(applied once before the run).

Every epoch gets a state. An epoch with fewer than ``min_sats`` usable satellites is bridged by
the motion prior (status 'bridged'); a solve that fails (e.g. a kernel that zeroes every weight
of an epoch: ``IndeterminantSystemException``) is caught and the epoch bridged; an estimate that
jumps beyond ``divergence_step_m`` from the prediction, strays beyond ``divergence_wls_m`` from
a valid WLS fix, or is not finite is reported as diverged and the solver restarts from WLS
(status 'reinitialised'). Pseudoranges whose residual at the initial guess exceeds
``gross_error_m`` are left out and reported as faults.

Online, the fixed-lag smoother is the default; ``online_solver='window'`` re-solves a sliding
window at every epoch instead (``window.py``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import gtsam
import numpy as np
import pandas as pd

from gnss_outliers.features.constants import C_MPS
from gnss_outliers.features.errors import MissingDataError

from . import graph as G
from .clock import init_clocks
from .noise_models import FactorNoise, PseudorangeNoise
from .window import run_window


ONLINE_SOLVERS = ("fixed_lag", "window")


@dataclass
class LocalizerSettings:
    """Tuning of the localizer (units in the names)."""

    motion_q_m2ps3: float = 1.0
    clock_bias_q_m2ps: float = 1.0
    clock_drift_q_m2ps3: float = 1.0
    use_odometry: bool = True
    vertical_velocity_sigma_mps: float | None = 1.0
    fixed_lag_s: float = 10.0
    #: Online window in epochs (None: ``fixed_lag_s`` seconds). Epochs, not seconds, bound
    #: the per-epoch cost whatever the rate (5 Hz Berlin: 10 s would be 50 epochs).
    fixed_lag_epochs: int | None = 8
    # ISAM2 keeps a slot for every factor it ever removed, so its cost creeps up over a long
    # drive (3.5 -> 7.6 ms per epoch over an hour); a fresh smoother every so many epochs,
    # started from the prediction with these prior sigmas, keeps the cost flat.
    restart_every_epochs: int | None = 600
    restart_sigmas: tuple[float, float, float, float] = (1.0, 0.3, 1.0, 0.1)
    max_iterations: int = 50
    #: online estimator: 'fixed_lag' (incremental smoothing, ISAM2) or 'window' (the last
    #: ``window_s`` seconds re-solved by ``window_iterations`` Gauss-Newton steps at every
    #: epoch, see ``window.py``: more accurate under long NLOS stretches, several times the cost)
    online_solver: str = "fixed_lag"
    window_s: float = 30.0
    window_iterations: int = 1
    online_extra_updates: int = 1
    #: ISAM2 relinearisation thresholds (position m, velocity m/s, clock m, drift m/s) and
    #: the number of updates between relinearisation checks.
    relinearize_m: tuple[float, float, float, float] = (0.1, 0.1, 0.1, 0.05)
    relinearize_skip: int = 1
    max_noise_rounds: int = 4
    elevation_mask_deg: float = 0.0
    #: a-priori sigma from the source's ``pr_var_m2`` (True) or the C/N0 model (False: on
    #: Berlin the libRSF variances, 25-196 m^2 nearly flat in C/N0, cost 4-9 m of accuracy)
    use_source_variance: bool = False
    min_sats: int = 4
    gross_error_m: float = 1000.0
    divergence_step_m: float = 300.0
    divergence_wls_m: float = 500.0
    jump_threshold_m: float = 3000.0
    prior_position_sigma_m: float = 30.0
    prior_velocity_sigma_mps: float = 10.0
    prior_clock_sigma_m: float = 100.0
    prior_drift_sigma_mps: float = 10.0
    warm_start_gaussian: bool = True
    #: online: Gaussian pseudoranges for this long after a (re)start of the smoother, the
    #: online counterpart of the batch's Gaussian warm start (a robust kernel started far
    #: off down-weights every satellite alike and follows the motion model for tens of s)
    online_warmup_s: float = 10.0
    # Lock-on guard (online): when more than lock_on_fraction of an epoch's pseudoranges sit
    # beyond lock_on_sigma of the solution, the kernel has rejected the satellites rather than
    # the outliers (a redescending kernel after a poor prediction); the epoch is re-solved
    # Gaussian first, then robust from there (a one-epoch graduated non-convexity). Not for
    # mixtures: they model the outliers, and half an epoch beyond 3 sigma is normal there.
    # Only when the solution is also lock_on_wls_m away from the epoch's own WLS fix: a bias
    # common to every satellite (all weights rightly zero) leaves the position near WLS.
    lock_on_sigma: float = 3.0
    lock_on_fraction: float | None = 0.5
    lock_on_wls_m: float = 15.0
    odometry_noise: G.OdometryNoise = field(default_factory=G.OdometryNoise)
    #: One-sided innovation gate (None: off; on Berlin it took the online Cauchy 22 -> 15 m). Before a solve, the residuals of an epoch at the
    #: predicted state (online: previous estimate propagated by the motion model; batch: the
    #: Gaussian warm start, then each robust round) are taken relative to a low quantile per
    #: constellation, which a receiver clock pulled by NLOS cannot move much; a satellite
    #: more than ``innovation_gate_m`` + ``innovation_gate_sigma`` x sigma *above* it is left
    #: out of that epoch. One-sided because NLOS and multipath only delay the signal. At
    #: least ``min_sats`` satellites stay in.
    innovation_gate_m: float | None = 10.0
    innovation_gate_sigma: float = 3.0
    innovation_quantile: float = 0.3
    #: batch: extra robust solves, each after re-gating at the previous solve's residuals
    gate_rounds: int = 1
    #: gate adaptive (``iterative``) noise models too; off: they learn the biases the gate
    #: would hide from them
    gate_adaptive: bool = False

    def __post_init__(self):
        if self.online_solver not in ONLINE_SOLVERS:
            raise ValueError(f"online_solver must be one of {ONLINE_SOLVERS}, got "
                             f"'{self.online_solver}'")
        if self.window_s <= 0 or self.window_iterations < 1:
            raise ValueError(f"window_s must be > 0 s and window_iterations >= 1, got "
                             f"{self.window_s} and {self.window_iterations}")

    def process_noise(self) -> G.ProcessNoise:
        return G.ProcessNoise(motion_q=self.motion_q_m2ps3, clock_bias_q=self.clock_bias_q_m2ps,
                              clock_drift_q=self.clock_drift_q_m2ps3)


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


def _is_solver_failure(exc: Exception) -> bool:
    return isinstance(exc, (RuntimeError, ValueError)) or "Indeterminant" in type(exc).__name__


class _Gaussian:
    """Plain Gaussian noise used for warm starts and fall-backs."""

    name = "gaussian"
    iterative = False

    def factor_noise(self, sv_ids, sigma_m, residual_m):
        return [FactorNoise(gtsam.noiseModel.Isotropic.Sigma(1, float(s))) for s in sigma_m]

    def observe(self, *a, **k):
        pass


_GAUSSIAN = _Gaussian()


def _interp_wls(wls: pd.DataFrame | None, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """WLS positions (K,3) at epoch times, gaps filled by interpolation, and an ok mask."""
    if wls is None or len(wls) == 0:
        raise MissingDataError("localizer: an initial WLS table is required")
    w = wls.sort_values("time_gps_s")
    ok = w["ok"].to_numpy(bool) & np.isfinite(w[["x_m", "y_m", "z_m"]].to_numpy()).all(axis=1)
    if not ok.any():
        raise MissingDataError("localizer: the WLS table has no valid epoch")
    tw = w["time_gps_s"].to_numpy(np.float64)[ok]
    xyz = w[["x_m", "y_m", "z_m"]].to_numpy(np.float64)[ok]
    out = np.column_stack([np.interp(times, tw, xyz[:, i]) for i in range(3)])
    ok_at = np.isin(times, tw)
    return out, ok_at


class OnlineRecord:
    """What an online run keeps per epoch (estimate, estimate on leaving the window, wall and
    CPU ms, satellites used, status, residuals) and the bookkeeping that closes an epoch."""

    def __init__(self, loc: Localizer, ep: G.Epochs):
        n = ep.n
        self.loc, self.ep = loc, ep
        self.xyz = np.zeros((n, 3))
        self.smooth = np.full((n, 3), np.nan)
        self.solve_ms = np.zeros(n)
        self.cpu_ms = np.zeros(n)
        loc.last_cpu_ms = self.cpu_ms
        self.n_sats = np.zeros(n, np.int64)
        self.status = np.array(["ok"] * n, dtype=object)
        self.res_all: list[tuple[int, np.ndarray]] = []

    def close_epoch(self, k: int, mask: np.ndarray, x: np.ndarray, clocks_m: dict,
                    x_prev: np.ndarray | None, t0: float, c0: float) -> None:
        """Epoch k's time (from ``perf_counter`` t0 and ``thread_time`` c0), its residuals at
        the estimate, handed to the noise model (an adaptive one learns from them)."""
        ep = self.ep
        self.solve_ms[k] = (time.perf_counter() - t0) * 1e3
        self.cpu_ms[k] = (time.thread_time() - c0) * 1e3
        res = G.epoch_residuals(ep, k, x, clocks_m)
        self.res_all.append((k, res))
        moved = 0.0 if x_prev is None else float(np.linalg.norm(x - x_prev))
        if mask.any():
            sl = ep.rows(k)
            self.loc.noise.observe(list(ep.sv_id[sl][mask]), res[mask], ep.sigma_m[sl][mask],
                                   moved)
        self.xyz[k] = x

    def table(self) -> pd.DataFrame:
        """The TRAJECTORY table (mode 'online') with the ``*_smoothed_m`` columns (the online
        estimate where an epoch never left the window); stores the residuals."""
        loc, ep = self.loc, self.ep
        smooth = np.where(np.isfinite(self.smooth), self.smooth, self.xyz)
        loc._store_residuals(ep, self.res_all)
        nb = int((self.status == "bridged").sum())
        if nb:
            loc.events.append({"event": "bridged", "mode": "online", "count": nb})
        out = loc._table(ep, self.xyz, self.solve_ms, "online", self.n_sats, self.status)
        out["x_smoothed_m"], out["y_smoothed_m"], out["z_smoothed_m"] = smooth.T
        return out


class Localizer:
    """GNSS (+ odometry) factor-graph localizer for one noise-model variant."""

    def __init__(self, noise: PseudorangeNoise, settings: LocalizerSettings | None = None,
                 adjust: Callable[[pd.DataFrame], pd.DataFrame] | None = None):
        self.noise = noise
        self.settings = settings or LocalizerSettings()
        self.adjust = adjust
        self.events: list[dict] = []
        self.last_residuals: pd.DataFrame | None = None
        self.last_states: pd.DataFrame | None = None  # batch: position, velocity, clocks (m)
        #: online: CPU time of each epoch (ms, this thread), free of other processes' load
        self.last_cpu_ms: np.ndarray | None = None

    # ------------------------------------------------------------------ set-up
    def _setup(self, observations, odometry, wls):
        s = self.settings
        obs = self.adjust(observations) if self.adjust is not None else observations
        ep = G.prepare_epochs(obs, s.elevation_mask_deg, s.use_source_variance)
        if ep.n == 0:
            raise MissingDataError("localizer: no observations")
        x0, wls_ok = _interp_wls(wls, ep.times)
        sub = obs.iloc[ep.row_index[ep.usable]]
        ci = init_clocks(sub, ep.times, x0, s.jump_threshold_m)
        gnss = ci.gnss or ep.constellations()
        ref = gnss[0] if "G" not in gnss else "G"
        isb = {g: float(np.median(ci.clock_m[:, i] - ci.clock_m[:, gnss.index(ref)]))
               for i, g in enumerate(gnss)}
        od = G.odometry_at_epochs(odometry, ep.times) if s.use_odometry else None
        frame = G.local_frame(x0[0])
        v0 = np.zeros_like(x0)
        if ep.n > 1:
            dt = np.diff(ep.times)
            v = np.diff(x0, axis=0) / dt[:, None]
            v0[1:] = v
            v0[0] = v[0]
            v0 = pd.DataFrame(v0).rolling(9, center=True, min_periods=1).median().to_numpy()
            v0 = np.clip(v0, -40.0, 40.0)
        return ep, x0, wls_ok, ci, gnss, ref, isb, od, frame, v0

    def _gross_mask(self, ep, k, x, clocks_m, t):
        """Usable rows of epoch k whose residual at (x, clocks) is within the gross bound."""
        sl = ep.rows(k)
        use = ep.usable[sl].copy()
        if not use.any():
            return use, None
        res = G.epoch_residuals(ep, k, x, clocks_m)
        # The median per constellation absorbs a clock that is off at the initial guess.
        dev = res.copy()
        for g in set(ep.gnss[sl][use]):
            m = use & (ep.gnss[sl] == g)
            dev[m] = res[m] - np.median(res[m])
        bad = use & (np.abs(dev) > self.settings.gross_error_m)
        for i in np.flatnonzero(bad):
            self.events.append({"event": "fault", "time_gps_s": float(t),
                                "sv_id": str(ep.sv_id[sl][i]), "residual_m": float(dev[i])})
        return use & ~bad, res

    @staticmethod
    def _wls_state(k, x0, v0, ci, gnss):
        """(x, v, clocks_m, drift) of epoch k from the WLS fixes and the clock initialisation:
        the start of a chain, batch or online."""
        return x0[k], v0[k], {g: ci.clock_m[k, i] for i, g in enumerate(gnss)}, ci.drift_mps[k]

    def _predict(self, ep, k, prev, anchor, od, frame, ci, gnss):
        """(x, v, clocks_m, drift, jump_m or None) of epoch k predicted from the previous
        epoch's estimate ``prev`` = (x, v, clocks_m, drift): motion model, odometry speed along
        the anchored direction of travel, clock drift, and a detected receiver clock reset."""
        px, pv, pclk, pd_ = prev
        dt = ep.times[k] - ep.times[k - 1]
        v = G.predicted_velocity(pv, anchor, od, k, frame, self.settings.odometry_noise)
        clk = {g: pclk[g] + pd_ * dt for g in gnss}
        jump = None
        if ci.jump[k]:
            jump = ci.jump_m[k]
            clk = {g: clk[g] + jump for g in gnss}
        return px + 0.5 * (pv + v) * dt, v, clk, pd_, jump

    def _transition(self, ep, k0, k1, gnss, ref, isb, od, frame, jump_m):
        s = self.settings
        t0, t1 = ep.times[k0], ep.times[k1]
        dt = t1 - t0
        fs = [G.motion_factor(k0, k1, t0, t1, s.motion_q_m2ps3)]
        fs += G.clock_factors(k0, k1, dt, gnss, ref, jump_m, isb, s.process_noise())
        if od is not None:
            fs += G.odometry_factors(k0, k1, t0, t1, od, frame, s.odometry_noise)
        return fs

    def _unary(self, k, frame):
        s = self.settings
        if s.vertical_velocity_sigma_mps:
            return [G.vertical_velocity_factor(k, frame[2], s.vertical_velocity_sigma_mps)]
        return []

    def _priors(self, k, x, v, clocks_m, drift, gnss):
        s = self.settings
        return G.epoch_prior_factors(k, x, v, clocks_m, drift, gnss, s.prior_position_sigma_m,
                                     s.prior_velocity_sigma_mps, s.prior_clock_sigma_m,
                                     s.prior_drift_sigma_mps)

    # ------------------------------------------------------------------ batch
    def run_batch(self, observations: pd.DataFrame, odometry: pd.DataFrame | None,
                  wls: pd.DataFrame) -> pd.DataFrame:
        """Smooth a whole sequence at once (LM); returns a TRAJECTORY table, mode 'batch'."""
        self.events = []
        s = self.settings
        t_start = time.perf_counter()
        ep, x0, wls_ok, ci, gnss, ref, isb, od, frame, v0 = self._setup(observations, odometry,
                                                                         wls)
        values = gtsam.Values()
        static = gtsam.NonlinearFactorGraph()
        masks, n_sats = [], np.zeros(ep.n, np.int64)
        for k in range(ep.n):
            state = self._wls_state(k, x0, v0, ci, gnss)
            G.insert_epoch_values(values, k, *state, gnss)
            m, _ = self._gross_mask(ep, k, x0[k], state[2], ep.times[k])
            masks.append(m)
            n_sats[k] = int(m.sum())
            if k == 0:
                for f in self._priors(0, *state, gnss):
                    static.add(f)
            else:
                jump = ci.jump_m[k] if ci.jump[k] else None
                for f in self._transition(ep, k - 1, k, gnss, ref, isb, od, frame, jump):
                    static.add(f)
            for f in self._unary(k, frame):
                static.add(f)
        if ci.n_jumps:
            self.events.append({"event": "clock_jumps", "count": ci.n_jumps})
        masks0 = list(masks)  # before any innovation gate

        def solve(noise, init, residuals):
            g = gtsam.NonlinearFactorGraph(static)
            hyps = []
            # An adaptive model relearns its windows every residual-driven round, causally:
            # epoch k's noise sees the previous round's residuals of epochs before k only.
            adaptive = (residuals is not None and noise.iterative
                        and callable(getattr(noise, "reset", None)))
            motion = getattr(noise, "uses_motion", False)
            if adaptive:
                noise.reset()
                xyz_prev = np.array([G.read_epoch(init, j, gnss)[0] for j in range(ep.n)])
                moved = np.r_[0.0, np.linalg.norm(np.diff(xyz_prev, axis=0), axis=1)]
            for k in range(ep.n):
                sl = ep.rows(k)
                m = masks[k]
                if not m.any():
                    hyps.append(np.zeros(0, int))
                    continue
                res = None if residuals is None else residuals[k][m]
                kw = {"motion_delta_m": float(moved[k])} if adaptive and motion else {}
                fn = noise.factor_noise(list(ep.sv_id[sl][m]), ep.sigma_m[sl][m], res, **kw)
                if adaptive:
                    noise.observe(list(ep.sv_id[sl][m]), res, ep.sigma_m[sl][m], float(moved[k]))
                hyps.append(np.array([f.hypothesis for f in fn]))
                for f in G.pseudorange_factors(ep, k, m, fn):
                    g.add(f)
            p = gtsam.LevenbergMarquardtParams()
            p.setMaxIterations(s.max_iterations)
            return gtsam.LevenbergMarquardtOptimizer(g, init, p).optimize(), hyps

        def all_residuals(vals):
            out = []
            for k in range(ep.n):
                x, _, clk, _ = G.read_epoch(vals, k, gnss)
                out.append(G.epoch_residuals(ep, k, x, clk))
            return out

        est = values
        failed = False
        try:
            if s.warm_start_gaussian and self.noise.name != "gaussian":
                est, _ = solve(_Gaussian(), est, None)
            seed = getattr(self.noise, "seed_noise", None) if self.noise.iterative else None
            if seed is not None:
                # an adaptive model's windows start from a robust pass, not from the Gaussian
                # one whose outlier-pulled residuals it would learn as mean shifts
                est, _ = solve(seed, est, None)
            res = all_residuals(est) if (s.warm_start_gaussian or seed is not None) else None
            gate = (s.innovation_gate_m is not None and res is not None
                    and (s.gate_adaptive or not self.noise.iterative))
            if gate:
                self._gate_batch(ep, masks, masks0, n_sats, res)
            est, hyps = solve(self.noise, est, res)
            for _ in range(s.gate_rounds if gate else 0):
                res = all_residuals(est)
                self._gate_batch(ep, masks, masks0, n_sats, res)
                est, hyps = solve(self.noise, est, res)
            if self.noise.iterative:
                for _ in range(s.max_noise_rounds - 1):
                    new, new_hyps = solve(self.noise, est, all_residuals(est))
                    same = all(np.array_equal(a, b) for a, b in zip(hyps, new_hyps))
                    est, hyps = new, new_hyps
                    if same:
                        break
        except Exception as exc:  # noqa: BLE001 - a failed solve must not stop the run
            if not _is_solver_failure(exc):
                raise
            self.events.append({"event": "solve_failed", "mode": "batch", "error": str(exc)[:200]})
            try:
                est, _ = solve(_Gaussian(), values, None)
            except Exception as exc2:  # noqa: BLE001
                if not _is_solver_failure(exc2):
                    raise
                failed = True
        elapsed_ms = (time.perf_counter() - t_start) * 1e3
        xyz = np.zeros((ep.n, 3))
        status = np.array(["ok"] * ep.n, dtype=object)
        res_all = []
        states = []
        for k in range(ep.n):
            if failed:
                xyz[k] = x0[k]
                status[k] = "diverged"
                continue
            x, v, clk, d = G.read_epoch(est, k, gnss)
            xyz[k] = x
            states.append((ep.times[k], *x, *v, d, *[clk[g] for g in gnss]))
            res_all.append((k, G.epoch_residuals(ep, k, x, clk)))
            if not np.isfinite(x).all() or (wls_ok[k] and
                                           np.linalg.norm(x - x0[k]) > s.divergence_wls_m):
                self.events.append({"event": "diverged", "time_gps_s": float(ep.times[k]),
                                    "mode": "batch"})
                xyz[k] = x0[k]
                status[k] = "reinitialised"
            elif n_sats[k] < s.min_sats:
                status[k] = "bridged"
        self._store_residuals(ep, res_all)
        self.last_states = pd.DataFrame(states, columns=[
            "time_gps_s", "x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps", "clock_drift_mps",
            *[f"clock_{g}_m" for g in gnss]])
        nb = int((status == "bridged").sum())
        if nb:
            self.events.append({"event": "bridged", "mode": "batch", "count": nb})
        return self._table(ep, xyz, np.full(ep.n, elapsed_ms / ep.n), "batch", n_sats, status)

    # ------------------------------------------------------------------ online
    def _lag(self) -> float:
        """Smoother lag in the units of the stamps handed to it (epochs or seconds)."""
        s = self.settings
        return float(s.fixed_lag_epochs) if s.fixed_lag_epochs else float(s.fixed_lag_s)

    def _stamp(self, ep, k) -> float:
        return float(k) if self.settings.fixed_lag_epochs else float(ep.times[k])

    def _new_smoother(self):
        s = self.settings
        pos, vel, clk, drift = s.relinearize_m
        p = G.isam2_params(self._gnss, pos, vel, clk, drift)
        p.relinearizeSkip = int(s.relinearize_skip)
        return gtsam.IncrementalFixedLagSmoother(self._lag(), p)

    def run_online(self, observations: pd.DataFrame, odometry: pd.DataFrame | None,
                   wls: pd.DataFrame) -> pd.DataFrame:
        """Epoch-by-epoch fixed-lag smoothing. Rows (mode 'online') hold the estimate available
        at each epoch; columns ``x_smoothed_m, y_smoothed_m, z_smoothed_m`` the estimate of
        that epoch when it left the smoother's window. ``settings.online_solver = 'window'``
        re-solves a sliding window instead (``window.run_window``)."""
        if self.settings.online_solver == "window":
            return run_window(self, observations, odometry, wls)
        self.events = []
        s = self.settings
        ep, x0, wls_ok, ci, gnss, ref, isb, od, frame, v0 = self._setup(observations, odometry,
                                                                         wls)
        self._gnss = gnss
        rec = OnlineRecord(self, ep)
        smooth, n_sats, status = rec.smooth, rec.n_sats, rec.status
        sm = None
        first_k = 0   # first epoch of the current smoother
        prev = None   # (x, v, clocks_m, drift) of the previous epoch
        anchor = None  # last direction of travel (odometry only)
        pending: dict[int, float] = {}  # epoch -> time, still inside the window

        lag = self._lag()

        def harvest(force=False):
            t_now = self._stamp(ep, k)
            for j in list(pending):
                if force or pending[j] < t_now - lag + 1.0:
                    try:
                        smooth[j] = sm.calculateEstimatePoint3(G.X(j))
                    except Exception:  # noqa: BLE001 - already marginalised
                        pass
                    del pending[j]

        for k in range(ep.n):
            t = ep.times[k]
            t0 = time.perf_counter()
            c0 = time.thread_time()
            restart = (sm is not None and s.restart_every_epochs is not None
                       and k - first_k >= s.restart_every_epochs)
            if restart:
                harvest(force=True)
                sm = None
            reinit = sm is None
            if prev is not None and (not reinit or restart):
                xp, vp, clk, drift, jump = self._predict(ep, k, prev, anchor, od, frame, ci,
                                                         gnss)
            else:
                xp, vp, clk, drift = self._wls_state(k, x0, v0, ci, gnss)
            if reinit and not restart:
                t_chain = t
            noise = self.noise if t - t_chain >= s.online_warmup_s else _GAUSSIAN
            mask, res0 = self._gross_mask(ep, k, xp, clk, t)
            sl = ep.rows(k)
            if not reinit or restart:
                mask = self._apply_gate(ep, k, mask, res0)
            n_sats[k] = int(mask.sum())
            fac = gtsam.NonlinearFactorGraph()
            vals = gtsam.Values()
            G.insert_epoch_values(vals, k, xp, vp, clk, drift, gnss)
            if restart:
                for f in G.epoch_prior_factors(k, xp, vp, clk, drift, gnss, *s.restart_sigmas):
                    fac.add(f)
                first_k = k
            elif reinit:
                for f in self._priors(k, xp, vp, clk, drift, gnss):
                    fac.add(f)
                first_k = k
            else:
                for f in self._transition(ep, k - 1, k, gnss, ref, isb, od, frame, jump):
                    fac.add(f)
            for f in self._unary(k, frame):
                fac.add(f)
            hyps = None
            if mask.any():
                r = None if (reinit or res0 is None) else res0[mask]
                kw = ({"motion_delta_m": float(np.linalg.norm(xp - prev[0]))}
                      if getattr(noise, "uses_motion", False) and not reinit else {})
                fn = noise.factor_noise(list(ep.sv_id[sl][mask]), ep.sigma_m[sl][mask], r,
                                        **kw)
                hyps = [f.hypothesis for f in fn]
                for f in G.pseudorange_factors(ep, k, mask, fn):
                    fac.add(f)
            stamps = {key: self._stamp(ep, k) for key in vals.keys()}
            bridged = n_sats[k] < s.min_sats
            try:
                if sm is None:
                    sm = self._new_smoother()
                sm.update(fac, vals, stamps)
                for _ in range(s.online_extra_updates):
                    sm.update()
                est = sm.calculateEstimate()
                x, v, c, d = G.read_epoch(est, k, gnss)
                if noise.iterative and mask.any():
                    x, v, c, d = self._online_rounds(sm, ep, k, mask, gnss, hyps, x, c)
                if (noise is not _GAUSSIAN and getattr(noise, "name", "") != "gaussian"
                        and not noise.iterative and wls_ok[k]
                        and np.linalg.norm(x - x0[k]) > s.lock_on_wls_m
                        and self._locked_on(ep, k, mask, x, c)):
                    self.events.append({"event": "lock_on_resolved", "time_gps_s": float(t)})
                    x, v, c, d = self._resolve_epoch(sm, ep, k, mask, gnss, noise, x, c)
            except Exception as exc:  # noqa: BLE001 - a failed solve must not stop the run
                if not _is_solver_failure(exc):
                    raise
                self.events.append({"event": "solve_failed", "time_gps_s": float(t),
                                    "error": str(exc)[:120]})
                # The smoother may be inconsistent now: restart it from the prediction.
                sm = self._new_smoother()
                pending.clear()
                base_p = gtsam.NonlinearFactorGraph()
                for f in self._priors(k, xp, vp, clk, drift, gnss):
                    base_p.add(f)
                for f in self._unary(k, frame):
                    base_p.add(f)
                sm.update(base_p, vals, stamps)
                x, v, c, d = xp, vp, clk, drift
                bridged = True
            diverged = (not (np.isfinite(x).all() and np.isfinite(v).all())
                        or (not reinit and np.linalg.norm(x - xp) > s.divergence_step_m)
                        or (wls_ok[k] and np.linalg.norm(x - x0[k]) > s.divergence_wls_m))
            if diverged:
                self.events.append({"event": "diverged", "time_gps_s": float(t), "mode": "online"})
                sm, (x, v, c, d) = self._reinit(ep, k, x0, v0, ci, gnss, frame, mask)
                t_chain = t  # restarted from WLS: warm up again
                pending.clear()
                status[k] = "reinitialised"
            elif bridged:
                status[k] = "bridged"
            pending[k] = self._stamp(ep, k)
            harvest()
            rec.close_epoch(k, mask, x, c, None if prev is None else prev[0], t0, c0)
            prev = (x, v, c, d)
            anchor = G.update_heading_anchor(anchor, od, k, v, frame, s.odometry_noise)
        harvest(force=True)
        return rec.table()

    def _gate_batch(self, ep, masks, masks0, n_sats, residuals):
        """Re-gate every epoch of a batch from ``masks0`` at ``residuals`` (in place)."""
        for k in range(ep.n):
            masks[k] = self._apply_gate(ep, k, masks0[k], residuals[k])
            n_sats[k] = int(masks[k].sum())

    def _apply_gate(self, ep, k, mask, res):
        """Epoch k's usable rows ``mask`` less those the innovation gate rejects at residuals
        ``res`` (m, all rows of the epoch)."""
        s = self.settings
        if (s.innovation_gate_m is None or res is None or mask.sum() <= s.min_sats
                or (self.noise.iterative and not s.gate_adaptive)):
            return mask
        sl = ep.rows(k)
        idx = np.flatnonzero(mask)
        gated = innovation_gate(res[idx], ep.sigma_m[sl][idx], ep.gnss[sl][idx],
                                s.innovation_gate_m, s.innovation_gate_sigma,
                                s.innovation_quantile, s.min_sats)
        out = mask.copy()
        out[idx[gated]] = False
        return out

    def _online_rounds(self, sm, ep, k, mask, gnss, hyps, x, c):
        """Alternate hypotheses and the continuous solve for epoch k (adaptive noise)."""
        sl = ep.rows(k)
        sv, sig = list(ep.sv_id[sl][mask]), ep.sigma_m[sl][mask]
        for _ in range(self.settings.max_noise_rounds - 1):
            res = G.epoch_residuals(ep, k, x, c)[mask]
            fn = self.noise.factor_noise(sv, sig, res)
            new = [f.hypothesis for f in fn]
            if new == hyps:
                break
            hyps = new
            idx = self._pr_factor_indices(sm, k)
            fac = gtsam.NonlinearFactorGraph()
            for f in G.pseudorange_factors(ep, k, mask, fn):
                fac.add(f)
            sm.update(fac, gtsam.Values(), {}, idx)
            est = sm.calculateEstimate()
            x, _, c, _ = G.read_epoch(est, k, gnss)
        est = sm.calculateEstimate()
        return G.read_epoch(est, k, gnss)

    def _locked_on(self, ep, k, mask, x, c) -> bool:
        """Whether most of epoch k's pseudoranges are far off the solution (see settings)."""
        s = self.settings
        if s.lock_on_fraction is None or mask.sum() < s.min_sats:
            return False
        sl = ep.rows(k)
        z = np.abs(G.epoch_residuals(ep, k, x, c)[mask]) / ep.sigma_m[sl][mask]
        return float(np.mean(z > s.lock_on_sigma)) > s.lock_on_fraction

    def _resolve_epoch(self, sm, ep, k, mask, gnss, noise, x, c):
        """Re-solve epoch k with Gaussian pseudoranges, then with ``noise`` from there."""
        sl = ep.rows(k)
        sv, sig = list(ep.sv_id[sl][mask]), ep.sigma_m[sl][mask]
        for nm in (_GAUSSIAN, noise):
            res = None if nm is _GAUSSIAN else G.epoch_residuals(ep, k, x, c)[mask]
            fac = gtsam.NonlinearFactorGraph()
            for f in G.pseudorange_factors(ep, k, mask, nm.factor_noise(sv, sig, res)):
                fac.add(f)
            sm.update(fac, gtsam.Values(), {}, self._pr_factor_indices(sm, k))
            for _ in range(self.settings.online_extra_updates):
                sm.update()
            x, v, c, d = G.read_epoch(sm.calculateEstimate(), k, gnss)
        return x, v, c, d

    @staticmethod
    def _pr_factor_indices(sm, k):
        """Slots of epoch k's pseudorange factors in the smoother's graph.

        Epochs enter in time order and removed slots stay empty, so the graph only grows:
        scan back from the end and stop at the first pseudorange factor of another epoch
        (a forward scan cost ~10 ms per call late in a drive)."""
        graph = sm.getFactors()
        xk = G.X(k)
        out = []
        for i in range(graph.size() - 1, -1, -1):
            f = graph.at(i)
            if f is None or not isinstance(f, gtsam.PseudorangeFactor):
                continue
            if f.keys()[0] != xk:
                break
            out.append(i)
        return out[::-1]

    def _reinit(self, ep, k, x0, v0, ci, gnss, frame, mask):
        """A fresh smoother at epoch k from WLS (Gaussian pseudoranges for this epoch)."""
        sm = self._new_smoother()
        state = self._wls_state(k, x0, v0, ci, gnss)
        fac = gtsam.NonlinearFactorGraph()
        vals = gtsam.Values()
        G.insert_epoch_values(vals, k, *state, gnss)
        for f in self._priors(k, *state, gnss):
            fac.add(f)
        for f in self._unary(k, frame):
            fac.add(f)
        stamps = {key: self._stamp(ep, k) for key in vals.keys()}
        sm.update(fac, vals, stamps)
        est = sm.calculateEstimate()
        return sm, G.read_epoch(est, k, gnss)

    # ------------------------------------------------------------------ output
    def _store_residuals(self, ep, res_all):
        """Residuals (m) of the final estimate, one row per observation, for feedback."""
        if not res_all:
            self.last_residuals = None
            return
        ks = [k for k, _ in res_all]
        sl = [np.arange(ep.start[k], ep.start[k + 1]) for k in ks]
        idx = np.concatenate(sl)
        self.last_residuals = pd.DataFrame({
            "time_gps_s": np.repeat(ep.times[ks], [len(a) for a in sl]),
            "sv_id": ep.sv_id[idx], "residual_m": np.concatenate([r for _, r in res_all]),
            "used": ep.usable[idx]})

    def _table(self, ep, xyz, solve_ms, mode, n_sats, status):
        xyz = np.asarray(xyz, np.float64)
        if not np.isfinite(xyz).all():  # never hand NaN on
            raise AssertionError("non-finite trajectory")
        return pd.DataFrame({"time_gps_s": ep.times, "x_m": xyz[:, 0], "y_m": xyz[:, 1],
                             "z_m": xyz[:, 2], "err2d_m": np.nan, "solve_ms": solve_ms,
                             "mode": mode, "variant": getattr(self.noise, "name", "unknown"),
                             "n_sats": n_sats, "status": status.astype(object)})


__all__ = ["Localizer", "LocalizerSettings", "C_MPS"]
