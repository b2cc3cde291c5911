"""Graph builder: the native factors' residuals and Jacobians, clock resets, a-priori sigma."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from _synth import make_scenario

from gnss_outliers.features.constants import C_MPS
from gnss_outliers.estimation import graph as G
from gnss_outliers.estimation.clock import init_clocks
from gnss_outliers.estimation.sigma import pseudorange_sigma, sigma_from_cn0


def _numerical_jacobian(factor, values, key, kind, eps):
    """Central differences of the unwhitened error w.r.t. one variable."""
    def err(delta):
        v = gtsam.Values(values)
        if kind == "point3":
            v.update(key, values.atPoint3(key) + delta)
        else:
            v.update(key, values.atDouble(key) + float(delta[0]))
        return np.asarray(factor.unwhitenedError(v))
    dim = 3 if kind == "point3" else 1
    cols = []
    for i in range(dim):
        d = np.zeros(dim)
        d[i] = eps
        cols.append((err(d) - err(-d)) / (2 * eps))
    return np.column_stack(cols)


def _analytic_jacobian(factor, values, key):
    """Unwhitened Jacobian block of ``key`` from the factor's linearisation."""
    lin = factor.linearize(values)
    a, _ = lin.jacobian()
    keys = list(factor.keys())
    dims = [3 if gtsam.Symbol(k).chr() in (ord("x"), ord("v")) else 1 for k in keys]
    off = int(np.sum(dims[:keys.index(key)]))
    sigmas = factor.noiseModel().sigmas()
    return a[:, off:off + dims[keys.index(key)]] * sigmas[:, None]


def test_pseudorange_factor_hand_worked():
    noise = gtsam.noiseModel.Isotropic.Sigma(1, 1.0)
    f = gtsam.PseudorangeFactor(G.X(0), G.B("G", 0), 4.0, np.array([0.0, 0.0, 3.0]), 0.0, noise)
    v = gtsam.Values()
    v.insert(G.X(0), np.zeros(3))
    v.insert(G.B("G", 0), 0.0)
    # |s - p| = 3, no Sagnac (satellite on the z axis), clocks 0: 3 - 4 = -1.
    assert f.unwhitenedError(v)[0] == pytest.approx(-1.0, abs=1e-12)
    v.update(G.B("G", 0), 1e-9)  # 1 ns of receiver clock adds c * 1e-9 m
    assert f.unwhitenedError(v)[0] == pytest.approx(-1.0 + C_MPS * 1e-9, abs=1e-9)
    j = _analytic_jacobian(f, v, G.X(0))
    np.testing.assert_allclose(j, [[0.0, 0.0, -1.0]], atol=1e-12)


def test_pseudorange_factor_matches_our_model_and_numerical_jacobian():
    sat = np.array([1.5e7, -1.2e7, 1.8e7])
    rx = np.array([-2.42e6, 5.38e6, 2.40e6])
    f = gtsam.PseudorangeFactor(G.X(1), G.B("C", 1), 2.2e7, sat, 0.0,
                                gtsam.noiseModel.Isotropic.Sigma(1, 2.0))
    v = gtsam.Values()
    v.insert(G.X(1), rx)
    v.insert(G.B("C", 1), 3e-4)
    model = G.modelled_range_m(sat[None], rx)[0] + C_MPS * 3e-4
    assert f.unwhitenedError(v)[0] == pytest.approx(model - 2.2e7, abs=1e-6)
    np.testing.assert_allclose(_analytic_jacobian(f, v, G.X(1)),
                               _numerical_jacobian(f, v, G.X(1), "point3", 1.0), atol=1e-6)
    np.testing.assert_allclose(_analytic_jacobian(f, v, G.B("C", 1)),
                               _numerical_jacobian(f, v, G.B("C", 1), "double", 1e-6), rtol=1e-6)


def test_clock_factor_residual_and_jacobians():
    pn = G.ProcessNoise(clock_bias_q=4.0)
    fs = G.clock_factors(0, 1, 0.5, ["G"], "G", None, {}, pn)
    bias = fs[0]
    v = gtsam.Values()
    v.insert(G.B("G", 0), 1e-3)
    v.insert(G.B("G", 1), 1e-3 + 0.5 * 2e-7 + 3.0 / C_MPS)  # 3 m off the drift prediction
    v.insert(G.D(0), 2e-7)
    v.insert(G.D(1), 2e-7)
    # whitened: 3 m / sqrt(4 m^2/s * 0.5 s) = 2.1213; error = 0.5 * that^2
    assert bias.error(v) == pytest.approx(0.5 * (3.0 / np.sqrt(2.0)) ** 2, rel=1e-6)
    for key, eps in ((G.B("G", 0), 1e-7), (G.B("G", 1), 1e-7), (G.D(0), 1e-7)):
        lin = bias.linearize(v)
        a, _ = lin.jacobian()
        keys = list(bias.keys())
        vp, vm = gtsam.Values(v), gtsam.Values(v)
        vp.update(key, v.atDouble(key) + eps)
        vm.update(key, v.atDouble(key) - eps)
        wp = np.sqrt(2 * bias.error(vp)) * np.sign(_signed(bias, vp))
        wm = np.sqrt(2 * bias.error(vm)) * np.sign(_signed(bias, vm))
        num = (wp - wm) / (2 * eps)
        assert a[0, keys.index(key)] == pytest.approx(num, rel=1e-5)


def _signed(f, v):
    """Sign of a linear 1-row factor's whitened residual."""
    lin = f.linearize(v)
    a, b = lin.jacobian()
    return -b[0]


def test_heading_factor_zero_on_consistent_velocities():
    r = G.local_frame(np.array([-2.42e6, 5.38e6, 2.40e6]))
    od = G.OdometryAtEpochs(speed=np.array([10.0, 12.0]), dist=np.array([0.0, 11.0]),
                            heading=np.array([0.0, 0.1]), var_speed=np.full(2, 0.01),
                            var_yaw_rate=np.full(2, 1e-5), valid=np.ones(2, bool))
    fs = G.odometry_factors(0, 1, G.odometry_step(0, 1, 0.0, 1.0, od, r, G.OdometryNoise(vertical_sigma_mps=None)))
    rng_f, head_f = fs
    psi0 = 0.4
    v0 = r.T @ np.array([10 * np.cos(psi0), 10 * np.sin(psi0), 0.0])
    v1 = r.T @ np.array([12 * np.cos(psi0 + 0.1), 12 * np.sin(psi0 + 0.1), 0.0])
    vals = gtsam.Values()
    vals.insert(G.V(0), v0)
    vals.insert(G.V(1), v1)
    assert head_f.error(vals) == pytest.approx(0.0, abs=1e-12)
    vals.update(G.V(1), r.T @ np.array([12 * np.cos(psi0), 12 * np.sin(psi0), 0.0]))
    assert head_f.error(vals) > 1.0
    x = gtsam.Values()
    x.insert(G.X(0), np.zeros(3))
    x.insert(G.X(1), np.array([6.0, 8.0, 0.0]))  # 10 m travelled, 11 m measured
    assert rng_f.unwhitenedError(x)[0] == pytest.approx(-1.0, abs=1e-9)


def test_clock_reset_detected():
    sc = make_scenario(seed=3, n_epochs=40, jump_at=25)
    obs, wls = sc["observations"], sc["wls"]
    t = wls["time_gps_s"].to_numpy()
    ci = init_clocks(obs, t, wls[["x_m", "y_m", "z_m"]].to_numpy())
    assert np.flatnonzero(ci.jump).tolist() == [25]
    assert ci.jump_m[25] == pytest.approx(-C_MPS * 1e-3, abs=50.0)
    assert np.median(ci.drift_mps) == pytest.approx(60.0, abs=3.0)
    assert ci.gnss == ["C", "G"]


def test_sigma_model():
    assert sigma_from_cn0([45.0])[0] == pytest.approx(np.sqrt(1 + 5.6e4 * 10 ** -4.5))
    import pandas as pd
    df = pd.DataFrame({"cn0_dbhz": [45.0, 30.0], "pr_var_m2": [np.nan, 16.0],
                       "sigma_scale": [2.0, 1.0]})
    np.testing.assert_allclose(pseudorange_sigma(df), [2 * np.sqrt(1 + 5.6e4 * 10 ** -4.5), 4.0])


def test_odometry_holds_the_up_velocity_while_it_runs():
    r = G.local_frame(np.array([-2.42e6, 5.38e6, 2.40e6]))
    od = G.OdometryAtEpochs(speed=np.array([10.0, 10.0]), dist=np.array([0.0, 10.0]),
                            heading=np.zeros(2), var_speed=np.full(2, 0.01),
                            var_yaw_rate=np.full(2, 1e-5), valid=np.ones(2, bool))
    up_f = G.odometry_factors(0, 1, G.odometry_step(0, 1, 0.0, 1.0, od, r,
                                                       G.OdometryNoise(vertical_sigma_mps=0.03)))[0]
    vals = gtsam.Values()
    vals.insert(G.V(1), r.T @ np.array([6.0, 8.0, 0.0]))
    assert up_f.error(vals) == pytest.approx(0.0, abs=1e-12)
    vals.update(G.V(1), r.T @ np.array([6.0, 8.0, 0.03]))  # 1 sigma up: error 1/2
    assert up_f.error(vals) == pytest.approx(0.5, rel=1e-9)
    od.valid[1] = False
    assert G.odometry_factors(0, 1, G.odometry_step(0, 1, 0.0, 1.0, od, r, G.OdometryNoise())) == []


def test_heading_sigma_grows_with_a_yaw_rate_step_between_epochs():
    """A turn that starts between two 1-s epochs: the trapezoid heading change misses up to
    half the yaw-rate step times the interval, and the heading rows' sigma takes it in."""
    r = G.local_frame(np.array([-2.42e6, 5.38e6, 2.40e6]))

    def sigma(yaw_rate, fraction):
        od = G.OdometryAtEpochs(speed=np.array([8.0, 8.0]), dist=np.array([0.0, 8.0]),
                                heading=np.array([0.0, 0.25]), var_speed=np.full(2, 0.01),
                                var_yaw_rate=np.full(2, 1e-5), valid=np.ones(2, bool),
                                yaw_rate=np.asarray(yaw_rate, float))
        on = G.OdometryNoise(split_heading=False, heading_q=1e-5,
                             yaw_rate_step_fraction=fraction)
        return float(G.odometry_step(0, 1, 0.0, 1.0, od, r, on).heading[2][0])

    base = sigma([0.5, 0.5], 0.5)  # a steady turn: no step
    assert base == pytest.approx(sigma([0.0, 0.5], 0.0))
    sig_psi = np.sqrt(1e-5 + 1e-5 + (0.5 * 0.5 * 1.0) ** 2)
    isotropic = np.sqrt((8.0 * 8.0 * sig_psi) ** 2 + 16.0 ** 2 * 0.01) + 1e-3
    assert sigma([0.0, 0.5], 0.5) == pytest.approx(isotropic, rel=1e-9)
    assert sigma([0.0, 0.5], 0.5) > 3 * base
