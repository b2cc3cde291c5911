"""Online estimation by sliding-window re-solve (libRSF's "window" solution).

At every epoch the whole window (the last ``window_s`` seconds) is re-linearised and solved by
``window_iterations`` Gauss-Newton steps from the previous solution. An epoch that leaves the
window is eliminated into a linearised prior on the next one (its robust weights frozen then,
``window_s`` after it entered), so nothing it knew is lost (a 30-s outage with two satellites is
bridged as by the fixed-lag smoother). Unlike the fixed-lag smoother, whose window is a few
epochs, every robust weight of the last ``window_s`` seconds is re-decided at every epoch: an
NLOS stretch that pulled the estimate away is out-voted by the satellites that follow it, not
frozen into the prior. On smartLoc Berlin that took the one-sided Cauchy 50 % from 24 m (fixed
lag) to 8.5 m online and 5.7 m at the window's end, at about three times the fixed-lag cost
per epoch (``benchmarks/bench_window.py``).

Each epoch's factors are built once, when it enters (its noise models chosen at the predicted
state, as in the fixed-lag smoother), and kept in graphs of their own (its link to the previous
epoch; its unary and pseudorange factors); the window's graph is their concatenation.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import gtsam
import numpy as np
import pandas as pd

from . import graph as G

if TYPE_CHECKING:
    from .localizer import Localizer


def run_window(loc: Localizer, observations: pd.DataFrame, odometry: pd.DataFrame | None,
               wls: pd.DataFrame) -> pd.DataFrame:
    """Epoch-by-epoch sliding-window estimate of ``loc``'s problem (mode 'online'): the
    TRAJECTORY table of ``Localizer.run_online``, with the estimate of each epoch when it
    left the window in ``x_smoothed_m, y_smoothed_m, z_smoothed_m``."""
    from .localizer import _GAUSSIAN, OnlineRecord, _is_solver_failure

    loc.events = []
    s = loc.settings
    ep, x0, wls_ok, ci, gnss, ref, isb, od, frame, v0 = loc._setup(observations, odometry, wls)
    rec = OnlineRecord(loc, ep)
    smooth, n_sats, status = rec.smooth, rec.n_sats, rec.status
    values = gtsam.Values()
    # per epoch: the factors linking it to the previous epoch, and its own (unary, pseudoranges)
    links: dict[int, gtsam.NonlinearFactorGraph] = {}
    own: dict[int, gtsam.NonlinearFactorGraph] = {}
    first = 0  # oldest epoch in the window
    prev = None  # (x, v, clocks_m, drift) of the previous epoch; None: (re)start here
    anchor = None

    prior = gtsam.NonlinearFactorGraph()  # on the first epoch: what the dropped ones knew

    def drop_before(j, marginalise=True):
        """Drop every epoch of the window older than j (keeping its last estimate), their
        information passed on to epoch j as a linearised prior (``marginalise``)."""
        nonlocal prior
        for i in range(first, j):
            smooth[i] = values.atPoint3(G.X(i))
            if marginalise:
                try:
                    prior = _marginalise(prior, own[i], links[i + 1], values,
                                         G.epoch_keys(i, gnss))
                except Exception as exc:  # noqa: BLE001 - as a failed solve
                    if not _is_solver_failure(exc):
                        raise
                    loc.events.append({"event": "marginalisation_failed",
                                       "time_gps_s": float(ep.times[i + 1])})
                    prior = _graph(loc._priors(i + 1, *G.read_epoch(values, i + 1, gnss),
                                               gnss))
            for key in G.epoch_keys(i, gnss):
                values.erase(key)
            own.pop(i)
            links.pop(i, None)
        links.pop(j, None)

    for k in range(ep.n):
        t = ep.times[k]
        t0 = time.perf_counter()
        c0 = time.thread_time()
        start = prev is None
        if start:
            t_chain = t
            xp, vp, clk, drift = loc._wls_state(k, x0, v0, ci, gnss)
            first = k
            prior = _graph(loc._priors(k, xp, vp, clk, drift, gnss))
        else:
            xp, vp, clk, drift, jump = loc._predict(ep, k, prev, anchor, od, frame, ci, gnss)
            links[k] = _graph(loc._transition(ep, k - 1, k, gnss, ref, isb, od, frame, jump))
        G.insert_epoch_values(values, k, xp, vp, clk, drift, gnss)
        mask, res0 = loc._gross_mask(ep, k, xp, clk, t)
        if not start:
            mask = loc._apply_gate(ep, k, mask, res0)
        n_sats[k] = int(mask.sum())
        sl = ep.rows(k)
        unary = loc._unary(k, frame)
        sv, sig = list(ep.sv_id[sl][mask]), ep.sigma_m[sl][mask]
        # Adaptive models: Gaussian for online_warmup_s after a (re)start, as in the fixed-lag
        # smoother, so that their residual windows start clean (MH-GMM w/ MPMA on the RTKLIB
        # files: 32 -> 11 m). Static kernels need no warm-up here, the re-solved window
        # recovers them (and the Gaussian factors would stay in it: lcauchy_50 7.2 -> 7.6 m).
        warm = loc.noise.iterative and t - t_chain < s.online_warmup_s
        noise = _GAUSSIAN if warm else loc.noise
        fn = []
        if mask.any():
            r = None if (start or res0 is None) else res0[mask]
            kw = ({"motion_delta_m": float(np.linalg.norm(xp - prev[0]))}
                  if getattr(noise, "uses_motion", False) and not start else {})
            fn = noise.factor_noise(sv, sig, r, **kw)
        own[k] = _graph(unary + (G.pseudorange_factors(ep, k, mask, fn) if fn else []))
        j = first
        while ep.times[j] < t - s.window_s:
            j += 1
        drop_before(j)
        first = j
        bridged = n_sats[k] < s.min_sats
        failed = False
        try:
            values = _solve(loc, values, prior, own, links, first, k, gnss)
            x, v, c, d = G.read_epoch(values, k, gnss)
            # adaptive models: re-choose the newest epoch's hypotheses at the solution, as the
            # fixed-lag smoother's online rounds do
            for _ in range(s.max_noise_rounds - 1 if noise.iterative and fn else 0):
                new = noise.factor_noise(sv, sig, G.epoch_residuals(ep, k, x, c)[mask])
                if [f.hypothesis for f in new] == [f.hypothesis for f in fn]:
                    break
                fn = new
                own[k] = _graph(unary + G.pseudorange_factors(ep, k, mask, fn))
                values = _solve(loc, values, prior, own, links, first, k, gnss)
                x, v, c, d = G.read_epoch(values, k, gnss)
        except Exception as exc:  # noqa: BLE001 - a failed solve must not stop the run
            if not _is_solver_failure(exc):
                raise
            loc.events.append({"event": "solve_failed", "time_gps_s": float(t),
                               "error": str(exc)[:120]})
            # the window's system is singular: restart it at this epoch from the prediction
            x, v, c, d = xp, vp, clk, drift
            failed = bridged = True
        diverged = (not (np.isfinite(x).all() and np.isfinite(v).all())
                    or (not start and np.linalg.norm(x - xp) > s.divergence_step_m)
                    or (wls_ok[k] and np.linalg.norm(x - x0[k]) > s.divergence_wls_m))
        if diverged:
            loc.events.append({"event": "diverged", "time_gps_s": float(t), "mode": "online"})
            x, v, c, d = loc._wls_state(k, x0, v0, ci, gnss)
            t_chain = t  # restarted from WLS: warm up again
            status[k] = "reinitialised"
        elif bridged:
            status[k] = "bridged"
        if diverged or failed:
            drop_before(k, marginalise=False)
            first = k
            prior = _graph(loc._priors(k, x, v, c, d, gnss))
            values = gtsam.Values()
            G.insert_epoch_values(values, k, x, v, c, d, gnss)
            own[k] = _graph(loc._unary(k, frame))
        rec.close_epoch(k, mask, x, c, None if prev is None else prev[0], t0, c0)
        prev = (x, v, c, d)
        anchor = G.update_heading_anchor(anchor, od, k, v, frame, s.odometry_noise)
    for j in range(first, ep.n):
        smooth[j] = values.atPoint3(G.X(j))
    return rec.table()


def _solve(loc: Localizer, values: gtsam.Values, prior: gtsam.NonlinearFactorGraph, own: dict,
           links: dict, first: int, k: int, gnss: list[str]) -> gtsam.Values:
    """``window_iterations`` Gauss-Newton steps on epochs first..k."""
    g = gtsam.NonlinearFactorGraph(prior)
    # elimination in time order keeps the window's system banded: a third faster than COLAMD
    order = gtsam.Ordering()
    for i in range(first, k + 1):
        g.push_back(own[i])
        if i > first:
            g.push_back(links[i])
        for key in G.epoch_keys(i, gnss):
            order.push_back(key)
    for _ in range(loc.settings.window_iterations):
        values = values.retract(g.linearize(values).optimize(order))
    return values


def _marginalise(prior: gtsam.NonlinearFactorGraph, own: gtsam.NonlinearFactorGraph,
                 link: gtsam.NonlinearFactorGraph, values: gtsam.Values, keys: list[int]
                 ) -> gtsam.NonlinearFactorGraph:
    """The prior on the next epoch left by eliminating the oldest epoch's ``keys`` from its
    prior, its own factors and its link to the next epoch, linearised at ``values`` (robust
    weights frozen there, 30 s after the epoch entered)."""
    g = gtsam.NonlinearFactorGraph(prior)
    g.push_back(own)
    g.push_back(link)
    order = gtsam.Ordering()
    for key in keys:
        order.push_back(key)
    _, rest = g.linearize(values).eliminatePartialSequential(order)
    return _graph(gtsam.LinearContainerFactor(rest.at(i), values) for i in range(rest.size()))


def _graph(factors) -> gtsam.NonlinearFactorGraph:
    g = gtsam.NonlinearFactorGraph()
    for f in factors:
        g.add(f)
    return g
