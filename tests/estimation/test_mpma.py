"""MPMA: the closed-form MAP mean shift against a numerical minimisation of its loss."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import optimize

from gnss_outliers.estimation.mpma import mpma_loss, mpma_mean, mpma_shift, motion_variance


def test_closed_form_matches_numerical_minimum(rng):
    for _ in range(50):
        eps = rng.normal(0, 20)
        mu = rng.normal(0, 5)
        lam = 1.0 / rng.uniform(0.5, 30.0) ** 2
        dr = rng.uniform(0.05, 15.0)
        res = optimize.minimize_scalar(lambda d: mpma_loss(d, eps, mu, lam, dr),
                                       bracket=(-50, 50), tol=1e-12)
        assert mpma_shift(eps, mu, lam, dr) == pytest.approx(res.x, abs=1e-6 * (1 + abs(res.x)))


def test_closed_form_against_negative_log_posterior(rng):
    # -log [N(eps; mu + dmu, 1/lam) N(dmu; 0, S)] up to constants, minimised with BFGS
    eps, mu, lam, dr = 12.0, 1.5, 1.0 / 4.0, 6.0
    s = dr ** 2 / 9
    nlp = lambda d: 0.5 * lam * (eps - mu - d[0]) ** 2 + 0.5 * d[0] ** 2 / s  # noqa: E731
    res = optimize.minimize(nlp, x0=[0.0], method="BFGS", tol=1e-12)
    want = lam * s * (eps - mu) / (1 + lam * s)  # by hand: 0.25*4*10.5/2 = 5.25
    assert want == pytest.approx(5.25)
    assert mpma_shift(eps, mu, lam, dr) == pytest.approx(res.x[0], abs=1e-6)
    assert mpma_mean(eps, mu, lam, dr) == pytest.approx(mu + 5.25)


def test_limits_and_vectorisation():
    assert motion_variance(3.0) == pytest.approx(1.0)
    # standing still: no shift; driving far: the mean follows the residual
    assert mpma_shift(10.0, 0.0, 1.0, 0.0) == 0.0
    assert mpma_shift(10.0, 0.0, 1.0, 3000.0) == pytest.approx(10.0, rel=1e-5)
    eps = np.array([1.0, -4.0, 9.0])
    out = mpma_shift(eps, np.array([0.0, 1.0, 2.0]), np.array([1.0, 0.5, 2.0]), 3.0)
    want = [0.5, -5.0 * 0.5 / 1.5, 7.0 * 2.0 / 3.0]
    np.testing.assert_allclose(out, want)
