"""Conformance of every row of the kernel table (``kernels.KERNEL_TABLE``), in the spirit of
scikit-learn's ``parametrize_with_checks``: a kernel added as one row and one registry line
is checked here without a test of its own."""

from __future__ import annotations

import numpy as np
import pytest

from gnss_outliers.estimation import kernels as K
from gnss_outliers.estimation import registry
from gnss_outliers.estimation.noise_models import Kernel

INFO = {k.name: k for k in registry.KERNEL_INFO}
ROWS = list(registry.KERNEL_NAMES)
E = np.array([-25.0, -6.0, -2.5, -1.0, -0.3, 0.0, 0.2, 0.9, 1.7, 3.0, 7.5, 40.0])


def test_the_registry_and_the_table_name_the_same_kernels():
    assert tuple(K.KERNEL_TABLE) == registry.KERNEL_NAMES
    assert all(K.KERNEL_TABLE[n].one_sided == INFO[n].one_sided for n in ROWS)
    with pytest.raises(ValueError, match="unknown kernel 'bisquare'; valid: fair, cauchy"):
        K.kernel("bisquare")


@pytest.mark.parametrize("name", ROWS)
def test_constants_reach_every_registered_efficiency(name):
    row = K.KERNEL_TABLE[name]
    cs = []
    for eff in INFO[name].efficiencies:
        c = row.constant(eff)
        assert row.efficiency(c) == pytest.approx(eff / 100, abs=1e-8)
        cs.append(c)
    # a higher efficiency is a softer kernel: a larger constant
    order = np.argsort(INFO[name].efficiencies)
    assert np.all(np.diff(np.asarray(cs)[order]) > 0)


@pytest.mark.parametrize("name", ROWS)
def test_psi_and_dpsi_are_the_derivatives_of_the_loss(name):
    row = K.KERNEL_TABLE[name]
    c = row.constant(INFO[name].efficiencies[1])
    c2 = row.second(None)
    kinks = np.array([0.0, c, -c] + ([c2, -c2] if row.one_sided else []))
    e = E[np.min(np.abs(E[:, None] - kinks[None, :]), axis=1) > 1e-2]  # away from kinks
    h = 1e-6
    num = (row.loss(e + h, c, c2) - row.loss(e - h, c, c2)) / (2 * h)
    np.testing.assert_allclose(row.psi(e, c), num, rtol=1e-5, atol=1e-7)
    num2 = (row.psi(e + h, c) - row.psi(e - h, c)) / (2 * h)
    np.testing.assert_allclose(row.dpsi(e, c, c2), num2, rtol=1e-4, atol=1e-6)
    # w = psi / e, a weight in [0, 1], 1 at the origin
    assert row.weight(np.array([0.0]), c, c2)[0] == pytest.approx(1.0)
    w = row.weight(E, c, c2)
    assert np.all((w >= 0) & (w <= 1.0 + 1e-12))


@pytest.mark.parametrize("name", ROWS)
def test_the_gtsam_form_agrees_with_ours(name):
    """The row's GTSAM ``mEstimator`` and the robust noise model built on it weigh and lose
    as the row does, on the signed whitened residual (one-sided: the sign matters)."""
    row = K.KERNEL_TABLE[name]
    for eff in INFO[name].efficiencies:
        c = row.constant(eff)
        m = row.mestimator(c)
        np.testing.assert_allclose([m.weight(x) for x in E], row.weight(E, c, row.second(None)),
                                   rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose([m.loss(x) for x in E], row.loss(E, c, row.second(None)),
                                   rtol=1e-12, atol=1e-15)
    k = Kernel(name, c)
    noise = k.gtsam_noise(2.0)  # (its constant rounded to 1e-9 for the shared objects)
    for r in (-9.0, -1.0, 0.5, 4.0, 30.0):
        # GTSAM's Robust whitening: the whitened residual times the root of its weight
        assert noise.whiten(np.array([r]))[0] == pytest.approx(
            r / 2.0 * np.sqrt(k.weight(np.array([r / 2.0]))[0]), rel=1e-7, abs=1e-12)


@pytest.mark.parametrize("name", ROWS)
def test_a_far_outlier_weighs_less_than_an_inlier(name):
    row = K.KERNEL_TABLE[name]
    c = row.constant(INFO[name].efficiencies[-1])
    w_in, w_long = row.weight(np.array([0.5, 50.0]), c, row.second(None))
    assert w_long < 0.1 * w_in
