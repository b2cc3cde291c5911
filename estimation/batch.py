"""The batch solver: the whole sequence at once by Gauss-Newton on GTSAM's linearisation with
scaled columns (``scaled_gauss_newton``: the clocks in seconds defeat GTSAM's own steps).

Every epoch starts at its WLS fix; the pseudoranges beyond the gross-error bound there are
left out. The robust solve is warm started by a Gaussian one (a redescending kernel diverges
from a far-off start); an adaptive model's windows are seeded by its static ``seed_noise``
pass and then refilled in time order at every residual-driven round (epoch k's noise sees the
previous round's residuals of epochs before k only), alternating with the continuous solve
until no hypothesis changes. The innovation gate re-gates every epoch at the previous solve's
residuals before each robust solve.
"""

from __future__ import annotations

import time

import gtsam
import numpy as np
import pandas as pd

from . import scaled_gauss_newton
from .mixtures import GaussianNoise
from .problem import SOLVE_ERRORS, EpochState, LocalizationProblem, is_solver_failure


def run_batch(p: LocalizationProblem) -> tuple[pd.DataFrame, pd.DataFrame | None,
                                                pd.DataFrame]:
    """(TRAJECTORY table of mode 'batch', residuals at the solution, states: position,
    velocity, drift and clocks (m) per epoch)."""
    s, ep, noise = p.settings, p.ep, p.noise
    t_start = time.perf_counter()
    values = gtsam.Values()
    static = gtsam.NonlinearFactorGraph()
    masks, n_sats = [], np.zeros(ep.n, np.int64)
    for k in range(ep.n):
        state = p.wls_state(k)
        p.insert_values(values, k, state)
        m, _ = p.gross_mask(k, state)
        masks.append(m)
        n_sats[k] = int(m.sum())
        fs = (p.prior_factors(0, state) if k == 0
              else p.transition_factors(k - 1, k, p.jump_into(k), state.v))
        for f in fs + p.unary_factors(k):
            static.add(f)
    if p.clocks.n_jumps:
        p.events.append({"event": "clock_jumps", "count": p.clocks.n_jumps})
    masks0 = list(masks)  # before any innovation gate

    def solve(model, init, residuals):
        g = gtsam.NonlinearFactorGraph(static)
        hyps = []
        adaptive = residuals is not None and model.iterative
        if adaptive:
            model.reset()
            xyz_prev = np.array([p.read(init, j).x for j in range(ep.n)])
            moved = np.r_[0.0, np.linalg.norm(np.diff(xyz_prev, axis=0), axis=1)]
        for k in range(ep.n):
            m = masks[k]
            if not m.any():
                hyps.append(np.zeros(0, int))
                continue
            res = None if residuals is None else residuals[k][m]
            ctx = p.context(k, m, float(moved[k]) if adaptive else None)
            fn = model.factor_noise(ctx, res)
            if adaptive:
                model.observe(ctx, res)
            hyps.append(np.array([f.hypothesis for f in fn]))
            for f in p.pseudorange_factors(k, m, fn):
                g.add(f)
        return scaled_gauss_newton.optimize(g, init, s.max_iterations).values, hyps

    def all_residuals(vals):
        return [p.residuals(k, p.read(vals, k)) for k in range(ep.n)]

    def regate(residuals):
        for k in range(ep.n):
            masks[k] = p.gate(k, masks0[k], residuals[k])
            n_sats[k] = int(masks[k].sum())

    est = values
    failed = False
    try:
        if s.warm_start_gaussian and noise.name != "gaussian":
            est, _ = solve(GaussianNoise(), est, None)
        seed = noise.seed_noise() if noise.iterative else None
        if seed is not None:
            # an adaptive model's windows start from a robust pass, not from the Gaussian
            # one whose outlier-pulled residuals it would learn as mean shifts
            est, _ = solve(seed, est, None)
        res = all_residuals(est) if (s.warm_start_gaussian or seed is not None) else None
        gate = s.gate_m(noise.ungated) is not None and res is not None
        if gate:
            regate(res)
        est, hyps = solve(noise, est, res)
        for _ in range(s.gate_rounds if gate else 0):
            res = all_residuals(est)
            regate(res)
            est, hyps = solve(noise, est, res)
        if noise.iterative:
            for _ in range(s.max_noise_rounds - 1):
                new, new_hyps = solve(noise, est, all_residuals(est))
                same = all(np.array_equal(a, b) for a, b in zip(hyps, new_hyps))
                est, hyps = new, new_hyps
                if same:
                    break
    except SOLVE_ERRORS as exc:  # a numerical failure must not stop the run; a bug must
        if not is_solver_failure(exc):
            raise
        p.events.append({"event": "solve_failed", "mode": "batch", "error": str(exc)[:200]})
        try:
            est, _ = solve(GaussianNoise(), values, None)
        except SOLVE_ERRORS as exc2:
            if not is_solver_failure(exc2):
                raise
            failed = True
    elapsed_ms = (time.perf_counter() - t_start) * 1e3
    xyz = np.zeros((ep.n, 3))
    status = np.array(["ok"] * ep.n, dtype=object)
    res_all, states = [], []
    for k in range(ep.n):
        if failed:
            xyz[k] = p.x0[k]
            status[k] = "diverged"
            continue
        st: EpochState = p.read(est, k)
        xyz[k] = st.x
        states.append((ep.times[k], *st.x, *st.v, st.drift_mps,
                       *[st.clocks_m[g] for g in p.gnss]))
        res_all.append((k, p.residuals(k, st)))
        if not np.isfinite(st.x).all() or (p.wls_ok[k] and np.linalg.norm(st.x - p.x0[k])
                                           > s.divergence_wls_m):
            p.events.append({"event": "diverged", "time_gps_s": float(ep.times[k]),
                             "mode": "batch"})
            xyz[k] = p.x0[k]
            status[k] = "reinitialised"
        elif n_sats[k] < s.min_sats:
            status[k] = "bridged"
    states_df = pd.DataFrame(states, columns=[
        "time_gps_s", "x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps", "clock_drift_mps",
        *[f"clock_{g}_m" for g in p.gnss]])
    nb = int((status == "bridged").sum())
    if nb:
        p.events.append({"event": "bridged", "mode": "batch", "count": nb})
    table = p.trajectory_table(xyz, np.full(ep.n, elapsed_ms / ep.n), "batch", n_sats, status)
    return table, p.residual_table(res_all), states_df
