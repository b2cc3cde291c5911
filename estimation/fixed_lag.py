"""Online solver: GTSAM's incremental fixed-lag smoother (ISAM2) over the last epochs.

Each epoch is predicted from the previous estimate (motion model, odometry), its pseudorange
factors chosen at the prediction (``LocalizationProblem.epoch``) and added with its transition
factors; the smoother keeps ``fixed_lag_epochs`` epochs (or ``fixed_lag_s`` seconds) and
marginalises older ones. Pseudoranges are Gaussian for ``online_warmup_s`` after a (re)start
(a robust kernel started far off down-weights every satellite alike). An adaptive model
alternates its hypotheses with the solve of the newest epoch. The lock-on guard re-solves an
epoch Gaussian first, then with its noise model from there, when most of its pseudoranges sit
far off the solution and the solution left the epoch's WLS fix (``LocalizerSettings``).
A solve that fails restarts the smoother from the prediction; a diverged estimate from WLS.
"""

from __future__ import annotations

import time

import gtsam
import numpy as np

from . import graph as G
from .mixtures import GaussianNoise
from .problem import SOLVE_ERRORS, EpochProblem, EpochState, LocalizationProblem, OnlineRecord

_GAUSSIAN = GaussianNoise()


class _Smoother:
    """The ISAM2 fixed-lag smoother of a run and its bookkeeping."""

    def __init__(self, p: LocalizationProblem):
        s = p.settings
        self.p = p
        self.by_epochs = bool(s.fixed_lag_epochs)
        self.lag = float(s.fixed_lag_epochs) if self.by_epochs else float(s.fixed_lag_s)

    def stamp(self, k: int) -> float:
        return float(k) if self.by_epochs else float(self.p.ep.times[k])

    def new(self) -> gtsam.IncrementalFixedLagSmoother:
        s = self.p.settings
        pos, vel, clk, drift = s.relinearize_m
        params = G.isam2_params(self.p.gnss, pos, vel, clk, drift)
        params.relinearizeSkip = int(s.relinearize_skip)
        return gtsam.IncrementalFixedLagSmoother(self.lag, params)


def run_fixed_lag(p: LocalizationProblem, rec: OnlineRecord) -> None:
    """Epoch-by-epoch fixed-lag smoothing into ``rec`` (``rec.smooth``: each epoch's estimate
    when it left the smoother's window)."""
    s, ep = p.settings, p.ep
    box = _Smoother(p)
    sm = None
    first_k = p.first_fix   # first epoch of the current smoother
    prev: EpochState | None = None
    anchor = None
    pending: dict[int, float] = {}  # epoch -> stamp, still inside the window
    t_chain = float(ep.times[p.first_fix])
    warm_model = p.noise.warmup_noise() or _GAUSSIAN

    def harvest(k_now, force=False):
        """The estimates of the pending epochs about to leave the smoother (all: force)."""
        t_now = box.stamp(k_now)
        due = [j for j in pending if force or pending[j] < t_now - box.lag + 1.0]
        if not due:
            return
        values = sm.calculateEstimate()
        for j in due:
            if values.exists(G.X(j)):  # else already marginalised: no delayed estimate
                rec.smooth[j] = values.atPoint3(G.X(j))
            del pending[j]

    for k in range(p.first_fix, ep.n):
        t = ep.times[k]
        t0 = time.perf_counter()
        c0 = time.thread_time()
        restart = (sm is not None and s.restart_every_epochs is not None
                   and k - first_k >= s.restart_every_epochs)
        if restart:
            harvest(k, force=True)
            sm = None
        reinit = sm is None
        chained = prev is not None and (not reinit or restart)
        initial = p.predict(k, prev, anchor) if chained else p.wls_state(k)
        if reinit and not restart:
            t_chain = t
        noise = p.noise if t - t_chain >= s.online_warmup_s else warm_model
        e = p.epoch(k, initial, chained, noise, None if prev is None else prev.x)
        rec.n_sats[k] = e.n_used
        fac = gtsam.NonlinearFactorGraph()
        vals = gtsam.Values()
        p.insert_values(vals, k, initial)
        if restart:
            head = p.prior_factors(k, initial, s.restart_sigmas)
            first_k = k
        elif reinit:
            head = p.prior_factors(k, initial)
            first_k = k
        else:
            head = p.transition_factors(k - 1, k, e.jump_m, initial.v)
        for f in head + p.unary_factors(k) + p.pseudorange_factors(k, e.mask, e.factor_noise):
            fac.add(f)
        stamps = {key: box.stamp(k) for key in vals.keys()}
        bridged = rec.n_sats[k] < s.min_sats
        try:
            if sm is None:
                sm = box.new()
            sm.update(fac, vals, stamps)
            for _ in range(s.online_extra_updates):
                sm.update()
            est = p.read(sm.calculateEstimate(), k)
            if noise.iterative and e.mask.any():
                est = _noise_rounds(p, sm, e, est)
            if noise.name != "gaussian" and p.locked_on(e, est):
                p.events.append({"event": "lock_on_resolved", "time_gps_s": float(t)})
                est = _resolve_epoch(p, sm, e, est)
        except SOLVE_ERRORS as exc:  # a numerical failure must not stop the run; a bug must
            p.record_solve_failure(t, exc)
            # The smoother may be inconsistent now: restart it from the prediction.
            sm = box.new()
            pending.clear()
            base = gtsam.NonlinearFactorGraph()
            for f in p.prior_factors(k, initial) + p.unary_factors(k):
                base.add(f)
            sm.update(base, vals, stamps)
            est = initial
            bridged = True
        diverged = (not (np.isfinite(est.x).all() and np.isfinite(est.v).all())
                    or (not reinit and np.linalg.norm(est.x - initial.x) > s.divergence_step_m)
                    or (p.wls_ok[k] and np.linalg.norm(est.x - p.x0[k]) > s.divergence_wls_m))
        if diverged:
            p.events.append({"event": "diverged", "time_gps_s": float(t), "mode": "online"})
            sm, est = _reinit(p, box, k)
            t_chain = t  # restarted from WLS: warm up again
            pending.clear()
            rec.status[k] = "reinitialised"
        elif bridged:
            rec.status[k] = "bridged"
        pending[k] = box.stamp(k)
        harvest(k)
        rec.close_epoch(e, est, None if prev is None else prev.x, t0, c0)
        prev = est
        anchor = p.update_anchor(anchor, k, est.v)
    harvest(ep.n - 1, force=True)


def _noise_rounds(p: LocalizationProblem, sm, e: EpochProblem, est: EpochState) -> EpochState:
    """Alternate hypotheses and the continuous solve for epoch e (adaptive noise)."""
    k, noise = e.k, e.noise
    hyps = [f.hypothesis for f in e.factor_noise]
    for _ in range(p.settings.max_noise_rounds - 1):
        fn = noise.factor_noise(e.context, p.residuals(k, est)[e.mask])
        new = [f.hypothesis for f in fn]
        if new == hyps:
            break
        hyps = new
        fac = gtsam.NonlinearFactorGraph()
        for f in p.pseudorange_factors(k, e.mask, fn):
            fac.add(f)
        sm.update(fac, gtsam.Values(), {}, _pseudorange_slots(sm, k))
        est = p.read(sm.calculateEstimate(), k)
    return p.read(sm.calculateEstimate(), k)


def _resolve_epoch(p: LocalizationProblem, sm, e: EpochProblem, est: EpochState) -> EpochState:
    """Re-solve epoch e with Gaussian pseudoranges, then with its noise model from there."""
    k = e.k
    for model in (_GAUSSIAN, e.noise):
        res = None if model is _GAUSSIAN else p.residuals(k, est)[e.mask]
        fac = gtsam.NonlinearFactorGraph()
        for f in p.pseudorange_factors(k, e.mask, model.factor_noise(e.context, res)):
            fac.add(f)
        sm.update(fac, gtsam.Values(), {}, _pseudorange_slots(sm, k))
        for _ in range(p.settings.online_extra_updates):
            sm.update()
        est = p.read(sm.calculateEstimate(), k)
    return est


def _pseudorange_slots(sm, k: int) -> list[int]:
    """Slots of epoch k's pseudorange factors in the smoother's graph.

    Epochs enter in time order and removed slots stay empty, so the graph only grows: scan
    back from the end and stop at the first pseudorange factor of another epoch (a forward
    scan cost ~10 ms per call late in a drive)."""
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


def _reinit(p: LocalizationProblem, box: _Smoother, k: int):
    """A fresh smoother at epoch k from WLS (Gaussian pseudoranges for this epoch)."""
    sm = box.new()
    state = p.wls_state(k)
    fac = gtsam.NonlinearFactorGraph()
    vals = gtsam.Values()
    p.insert_values(vals, k, state)
    for f in p.prior_factors(k, state) + p.unary_factors(k):
        fac.add(f)
    sm.update(fac, vals, {key: box.stamp(k) for key in vals.keys()})
    return sm, p.read(sm.calculateEstimate(), k)
