"""The batch optimizer reaches the minimum of a graph whose clocks are in seconds."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from gnss_outliers.estimation import graph as G
from gnss_outliers.estimation import scaled_gauss_newton as sgn
from gnss_outliers.features.constants import C_MPS

from _synth import make_scenario

GNSS = ["C", "G"]


def clock_graph(n_epochs=80, kernel=None):
    """A drive's graph as the batch solver builds it (positions in m, clocks in s): loose
    first-epoch priors, motion and clock random walks, one PseudorangeFactor per
    observation; initial values 30 m and 100 m off."""
    sc = make_scenario(seed=3, n_epochs=n_epochs, noise_m=2.0)
    obs, gt = sc["observations"], sc["ground_truth"]
    rng = np.random.default_rng(4)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    pn = G.ProcessNoise(clock_bias_q=0.05, clock_drift_q=5e-4)
    base = gtsam.noiseModel.Isotropic.Sigma(1, 3.0)
    noise = base if kernel is None else gtsam.noiseModel.Robust.Create(kernel, base)
    for k, (t, group) in enumerate(obs.groupby("time_gps_s", sort=True)):
        x = gt[["x_m", "y_m", "z_m"]].to_numpy()[k]
        clocks = {"G": sc["clock_m"][k] + 100.0, "C": sc["clock_m"][k] - 5.0 + 100.0}
        G.insert_epoch_values(values, k, x + rng.normal(0, 30.0, 3), np.zeros(3), clocks, 0.0,
                              GNSS)
        if k == 0:
            for f in G.epoch_prior_factors(k, x, np.zeros(3), clocks, 60.0, GNSS, 100.0, 20.0,
                                           1e4, 100.0):
                graph.add(f)
        else:
            graph.add(G.motion_factor(k - 1, k, t - 1.0, t, 1.0))
            for f in G.clock_factors(k - 1, k, 1.0, GNSS, "G", None, {}, pn):
                graph.add(f)
        rho = (group["pseudorange_m"] + group["clock_sv_m"] - group["iono_m"]
               - group["tropo_m"]).to_numpy()
        sat = group[["x_sv_m", "y_sv_m", "z_sv_m"]].to_numpy()
        for r, s, g in zip(rho, sat, group["gnss"]):
            graph.add(gtsam.PseudorangeFactor(G.X(k), G.B(g, k), float(r), s, 0.0, noise))
    return graph, values


def scaled_gradient(graph, values):
    """Largest |gradient| of the error per metre of position and per metre of clock."""
    grad = graph.linearize(values).gradientAtZero()
    pos = max(np.abs(grad.at(G.X(k))).max() for k in range(80))
    clock = max(abs(grad.at(G.B("G", k))[0]) / C_MPS for k in range(80))
    return pos, clock


@pytest.mark.parametrize("kernel,tol", [(None, 1e-6),
                                        (gtsam.noiseModel.mEstimator.Huber.Create(1.345), 1e-2)])
def test_reaches_a_stationary_point_below_gtsams_optimizers(kernel, tol):
    """Measured: GTSAM's Levenberg-Marquardt and Gauss-Newton both stop with a gradient of
    0.85-0.90 per metre of position, 0.91 m from this minimum; here 2e-8 (Gaussian, 2
    steps) and 1e-3 (Huber, IRLS, 4 steps)."""
    graph, values = clock_graph(kernel=kernel)
    res = sgn.optimize(graph, values)
    pos, clock = scaled_gradient(graph, res.values)
    assert pos < tol and clock < tol  # first-order optimal, per metre
    assert res.error == pytest.approx(graph.error(res.values))
    lm = gtsam.LevenbergMarquardtOptimizer(graph, values, gtsam.LevenbergMarquardtParams())
    gn = gtsam.GaussNewtonOptimizer(graph, values, gtsam.GaussNewtonParams())
    for other in (lm.optimize(), gn.optimize()):
        assert res.error <= graph.error(other) * (1 + 1e-9)


def test_gaussian_converges_in_a_few_steps():
    graph, values = clock_graph()
    res = sgn.optimize(graph, values)
    assert res.iterations <= 4


def test_a_singular_system_is_a_linalg_error():
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    values.insert(G.X(0), np.array([6.4e6, 0.0, 0.0]))
    values.insert(G.B("G", 0), 0.0)
    # one pseudorange cannot fix a position and a clock
    graph.add(gtsam.PseudorangeFactor(G.X(0), G.B("G", 0), 2.0e7, np.array([2.6e7, 0, 0]),
                                      0.0, gtsam.noiseModel.Isotropic.Sigma(1, 3.0)))
    with pytest.raises(np.linalg.LinAlgError):
        sgn.optimize(graph, values)


def test_a_value_no_factor_reads_is_kept():
    graph, values = clock_graph(n_epochs=80)
    values.insert(G.X(999), np.array([1.0, 2.0, 3.0]))
    res = sgn.optimize(graph, values)
    assert np.array_equal(res.values.atPoint3(G.X(999)), [1.0, 2.0, 3.0])
