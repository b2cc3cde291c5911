"""Kernels: formulas against GTSAM, derived tuning constants against the paper's table."""

from __future__ import annotations

import numpy as np
import pytest

from gnss_outliers.estimation import kernels as K

# The paper's table of c (Fair, Cauchy, GM, Welsch, Huber, Tukey at 95/90/85/80 %).
PAPER = {
    "fair": (1.3998, 0.6351, 0.3333, 0.1760),
    "cauchy": (2.3849, 1.7249, 1.3737, 1.1385),
    "gm": (3.8557, 2.8937, 2.5731, 2.2926),
    "welsch": (2.9846, 2.3831, 2.0595, 1.8383),
    "huber": (1.3450, 0.9818, 0.7317, 0.5294),
    "tukey": (4.6851, 3.8827, 3.4437, 3.1369),
}
# Where the paper's value is not the efficiency root under GTSAM's Geman-McClure
# rho = c^2 e^2 / (2 (c^2 + e^2)): our derived roots, pinned (the 90 % entry agrees).
GM_DERIVED = {95: 3.7874, 85: 2.4161, 80: 2.0933}

E = np.array([0.0, 0.3, -0.9, 1.5, -2.7, 4.0, 7.5, 30.0])


@pytest.mark.parametrize("kernel", K.KERNELS)
def test_weight_and_loss_match_gtsam(kernel):
    c = 1.7
    m = K.mestimator(kernel, c)
    np.testing.assert_allclose(K.weight(kernel, E, c), [m.weight(e) for e in E],
                               rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(K.loss(kernel, E, c), [m.loss(e) for e in E],
                               rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("kernel", K.KERNELS)
def test_psi_is_derivative_of_loss(kernel):
    c, h = 2.2, 1e-6
    e = np.array([0.2, 0.8, 1.9, 2.1, 3.3, -1.1])
    num = (K.loss(kernel, e + h, c) - K.loss(kernel, e - h, c)) / (2 * h)
    np.testing.assert_allclose(K.psi(kernel, e, c), num, rtol=1e-5, atol=1e-7)
    num2 = (K.psi(kernel, e + h, c) - K.psi(kernel, e - h, c)) / (2 * h)
    np.testing.assert_allclose(K.dpsi(kernel, e, c), num2, rtol=1e-4, atol=1e-6)


def test_weight_formulas_by_hand():
    # c = 2, e = 1: fair 1/(1+1/2); cauchy 1/(1+1/4); gm 16/25; welsch e^-1/4;
    # huber 1; tukey (1-1/4)^2
    want = {"fair": 2 / 3, "cauchy": 0.8, "gm": 0.64, "welsch": np.exp(-0.25),
            "huber": 1.0, "tukey": 0.5625}
    for k, w in want.items():
        assert K.weight(k, 1.0, 2.0) == pytest.approx(w, rel=1e-12)
    assert K.weight("huber", 4.0, 2.0) == pytest.approx(0.5)
    assert K.weight("tukey", 2.5, 2.0) == 0.0


def test_efficiency_of_least_squares_limit():
    # as c grows every kernel tends to least squares (efficiency 1)
    for k in K.KERNELS:
        assert K.efficiency(k, 40.0) > 0.99


@pytest.mark.parametrize("kernel", K.KERNELS)
def test_derived_constants_reach_their_efficiency(kernel):
    for eff in K.EFFICIENCIES:
        c = K.tuning_constant(kernel, eff)
        assert K.efficiency(kernel, c) == pytest.approx(eff / 100, abs=1e-8)
    # efficiency grows with c: the 95 % constant is the largest
    cs = [K.tuning_constant(kernel, e) for e in K.EFFICIENCIES]
    assert cs == sorted(cs, reverse=True)


@pytest.mark.parametrize("kernel", K.KERNELS)
def test_constants_against_paper(kernel):
    for eff, paper in zip(K.EFFICIENCIES, PAPER[kernel]):
        c = K.tuning_constant(kernel, eff)
        if kernel == "gm" and eff in GM_DERIVED:
            assert c == pytest.approx(GM_DERIVED[eff], abs=1e-3)
            assert abs(c - paper) > 0.05
        else:
            assert c == pytest.approx(paper, abs=1e-3)


def test_efficiency_units_and_bounds():
    assert K.tuning_constant("huber", 0.95) == K.tuning_constant("huber", 95)
    with pytest.raises(ValueError, match="not reachable"):
        K.tuning_constant("huber", 50)  # below Huber's L1 limit 2/pi
    with pytest.raises(ValueError, match="unknown kernel"):
        K.tuning_constant("l1", 95)


def test_robust_noise_is_cached_and_whitens():
    a = K.robust_noise("cauchy", 2.3849, 5.0)
    b = K.robust_noise("cauchy", 2.3849, 5.0004)
    assert a is b
    assert a.noise().sigmas()[0] == pytest.approx(5.0)
    assert a.unweightedWhiten(np.array([10.0]))[0] == pytest.approx(2.0)
    g = K.gaussian_noise(2.0)
    assert g.sigmas()[0] == pytest.approx(2.0)


def test_outlier_weight_under_redescending_kernels():
    # a 100 m error on sigma 5 m is a whitened residual of 20
    e = 100.0 / 5.0
    for k in ("gm", "welsch", "tukey"):
        c = K.tuning_constant(k, 95)
        w = K.mestimator(k, c).weight(e)
        assert w < 0.05, (k, w)
    assert K.mestimator("tukey", K.tuning_constant("tukey", 95)).weight(e) == 0.0
    # Cauchy is only soft: its weight is small at its low-efficiency constant
    assert K.mestimator("cauchy", K.tuning_constant("cauchy", 80)).weight(e) < 0.01
    # the monotone Huber keeps a sizeable influence c/|e|
    h = K.tuning_constant("huber", 95)
    assert K.mestimator("huber", h).weight(e) == pytest.approx(h / e)
