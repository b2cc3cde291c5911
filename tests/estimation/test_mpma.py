"""MPMA: the closed-form MAP mean shift against a numerical minimisation of its loss."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import optimize

from gnss_outliers.estimation.mpma import (motion_variance, mpma_loss, mpma_mean, mpma_shift,
                                           mpma_variance)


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


def test_the_map_shift_at_its_fixed_point_is_the_marginal_gaussian(rng):
    """A scalar x from z_i = x + e_i (modes N(mu_i, 1/lam_i)) and a prior N(x0, 1/p0) (the
    motion model's part). Re-computing every MAP shift at the new estimate and solving again
    until nothing moves ends where the Gaussians N(mu_i, 1/lam_i + S) of the unshifted means
    put the minimum (mpma_variance): the form MHGMMNoise builds, so no solver is left with
    shifts computed at the prediction's residuals."""
    for _ in range(20):
        n = int(rng.integers(3, 12))
        z = rng.normal(0, 5, n)
        mu = rng.normal(0, 2, n)
        lam = 1.0 / rng.uniform(0.5, 4.0, n) ** 2
        x0, p0, dr = rng.normal(0, 5), 1.0 / rng.uniform(0.5, 5.0) ** 2, rng.uniform(0.5, 15)
        x = x0
        for _ in range(2000):  # fixed-point iteration: shifts at x, then the weighted solve
            shift = mpma_shift(z - x, mu, lam, dr)
            x_new = (p0 * x0 + np.sum(lam * (z - mu - shift))) / (p0 + lam.sum())
            if abs(x_new - x) < 1e-13:
                break
            x = x_new
        w = 1.0 / mpma_variance(1.0 / lam, dr)
        marginal = (p0 * x0 + np.sum(w * (z - mu))) / (p0 + w.sum())
        assert x == pytest.approx(marginal, abs=1e-9)
    assert mpma_variance(4.0, 3.0) == pytest.approx(5.0)
    # frozen at the first estimate (x0: the prediction), the shifts pull towards x0
    z, mu, lam = np.array([10.0, 10.0]), np.zeros(2), np.ones(2)
    frozen = mpma_shift(z - 0.0, mu, lam, 6.0)
    x_frozen = np.sum(lam * (z - frozen)) / (1.0 + lam.sum())
    w = 1.0 / mpma_variance(1.0 / lam, 6.0)
    assert x_frozen < np.sum(w * z) / (1.0 + w.sum())
