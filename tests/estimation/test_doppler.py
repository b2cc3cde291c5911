"""Doppler: range-rate rows on the velocity in the window solver, the epoch's common rate
(receiver clock drift, a phone's frequency offset) eliminated per epoch."""

from __future__ import annotations

import numpy as np
import pytest
from _synth import make_scenario

from gnss_outliers.estimation.evaluation import add_errors
from gnss_outliers.estimation.localizer import Localizer, LocalizerSettings
from gnss_outliers.estimation.variants import make_noise
from gnss_outliers.estimation.window import range_rate_blocks, range_rate_terms
from gnss_outliers.features.constants import C_MPS

F_L1 = 1575.42e6


def _with_doppler(seed=3, n_epochs=40, drift_offset_mps=0.0, noise_mps=0.1):
    """A scenario whose satellites move at 3 km/s and whose rows carry the Doppler of the
    true receiver velocity (plus the receiver's clock drift and ``drift_offset_mps``)."""
    sc = make_scenario(seed=seed, n_epochs=n_epochs, speed=12.0, yaw_rate=0.03)
    obs = sc["observations"].copy()
    rng = np.random.default_rng(seed)
    svs = obs["sv_id"].unique()
    vel = {s: rng.normal(0.0, 1.0, 3) * 3000.0 / np.sqrt(3) for s in svs}
    vs = np.array([vel[s] for s in obs["sv_id"]])
    gt = sc["ground_truth"].set_index("time_gps_s")
    rx = gt.loc[obs["time_gps_s"], ["x_m", "y_m", "z_m"]].to_numpy()
    vr = gt.loc[obs["time_gps_s"], ["vx_mps", "vy_mps", "vz_mps"]].to_numpy()
    sat = obs[["x_sv_m", "y_sv_m", "z_sv_m"]].to_numpy()
    u = (sat - rx) / np.linalg.norm(sat - rx, axis=1)[:, None]
    rate = np.sum((vs - vr) * u, axis=1) + 60.0 + drift_offset_mps  # the clock drifts 60 m/s
    rate += np.random.default_rng(seed + 1).normal(0.0, noise_mps, len(rate))
    obs["vx_sv_mps"], obs["vy_sv_mps"], obs["vz_sv_mps"] = vs.T
    obs["freq_hz"] = F_L1
    obs["doppler_hz"] = -rate * F_L1 / C_MPS
    sc["observations"] = obs
    return sc


def test_the_range_rate_jacobian_is_the_numerical_one():
    sc = _with_doppler()
    p = Localizer(make_noise("gaussian")).problem(sc["observations"], None, sc["wls"])
    rng = np.random.default_rng(1)
    ns = 7 + len(p.gnss)
    S = np.zeros((3, ns))
    S[:, 0:3] = p.x0[:3] + rng.normal(0, 5.0, (3, 3))
    S[:, 3:6] = rng.normal(0, 8.0, (3, 3))
    ridx = np.arange(p.ep.start[0], p.ep.start[3])
    rep = np.repeat(np.arange(3), np.diff(p.ep.start[:4]))
    jac, e = range_rate_terms(p, S, ridx, rep)
    h = 1e-4
    for axis in range(3):
        Sp, Sm = S.copy(), S.copy()
        Sp[:, 3 + axis] += h
        Sm[:, 3 + axis] -= h
        # e = measured - modelled: d(modelled)/dv = -de/dv
        num = -(range_rate_terms(p, Sp, ridx, rep)[1] - range_rate_terms(p, Sm, ridx, rep)[1]) / (2 * h)
        np.testing.assert_allclose(jac[:, axis], num, rtol=1e-7, atol=1e-9)
    # the position enters only through the direction (left out of the Jacobian): small
    Sp = S.copy()
    Sp[:, 0] += 1.0
    assert np.abs(range_rate_terms(p, Sp, ridx, rep)[1] - e).max() < 1e-3


def test_the_blocks_are_the_gradient_of_the_cost_with_the_common_rate_eliminated():
    sc = _with_doppler()
    p = Localizer(make_noise("gaussian")).problem(sc["observations"], None, sc["wls"])
    ns = 7 + len(p.gnss)
    S = np.zeros((2, ns))
    S[:, 0:3] = p.x0[:2]
    S[:, 3:6] = np.array([[3.0, -2.0, 0.5], [1.0, 4.0, -1.0]])
    ridx = np.arange(p.ep.start[0], p.ep.start[2])
    rep = np.repeat(np.arange(2), np.diff(p.ep.start[:3]))
    eps, H, r = range_rate_blocks(p, S, ridx, rep, None)
    sig = p.ep.rate_sigma_mps[ridx]

    def cost(S_):
        _, e = range_rate_terms(p, S_, ridx, rep)
        out = 0.0
        for j in range(2):
            m = rep == j
            w = 1.0 / sig[m] ** 2
            b = np.sum(w * e[m]) / np.sum(w)
            out += 0.5 * np.sum(w * (e[m] - b) ** 2)
        return out

    h = 1e-4
    for j in range(2):
        for axis in range(3):
            Sp, Sm = S.copy(), S.copy()
            Sp[j, 3 + axis] += h
            Sm[j, 3 + axis] -= h
            assert -(cost(Sp) - cost(Sm)) / (2 * h) == pytest.approx(r[j, axis], rel=1e-5, abs=1e-6)
    # a common rate added to every row of an epoch changes nothing
    obs = sc["observations"].copy()
    obs["doppler_hz"] -= 2.5 * F_L1 / C_MPS
    q = Localizer(make_noise("gaussian")).problem(obs, None, sc["wls"])
    eps2, H2, r2 = range_rate_blocks(q, S, ridx, rep, None)
    np.testing.assert_allclose(H2, H, rtol=1e-9)
    np.testing.assert_allclose(r2, r, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("variant", ["gaussian", "lcauchy_50", "msm_vbi"])
def test_doppler_helps_online_and_a_frequency_offset_does_not_matter(variant):
    sc = _with_doppler(n_epochs=60)
    err = {}
    for use in (True, False):
        loc = Localizer(make_noise(variant), LocalizerSettings(use_doppler=use))
        tr = loc.run_online(sc["observations"], None, sc["wls"])
        err[use] = add_errors(tr, sc["ground_truth"])["err2d_m"].to_numpy()
    assert err[True].mean() < err[False].mean()
    off = _with_doppler(n_epochs=60, drift_offset_mps=-1.85)  # a Pixel 5's offset
    tr = Localizer(make_noise(variant)).run_online(off["observations"], None, off["wls"])
    np.testing.assert_allclose(add_errors(tr, off["ground_truth"])["err2d_m"], err[True],
                               atol=1e-6)
