"""Max- and max-sum-mixture factor rows: errors and Jacobians against numerical
differentiation, near and far from every component; the rows' cost is the mixture's."""

from __future__ import annotations

import numpy as np
import pytest

from gnss_outliers.estimation.max_sum_mixture import DAMPING, RowMixture

MIX = dict(weights=np.array([0.55, 0.3, 0.15]), means=np.array([0.0, 4.0, 25.0]),
           sds=np.array([1.0, 2.5, 12.0]))


def _points():
    """Residuals near every component (off its mean, away from the points where the most
    likely component switches) and far from all of them, on both sides."""
    near = np.concatenate([m + np.array([-0.37, 0.0, 0.41]) * s
                           for m, s in zip(MIX["means"], MIX["sds"])])
    far = np.array([-400.0, -80.0, 150.0, 900.0])
    return np.concatenate([near, far])


def _numeric(mix, u, h=1e-6):
    return (mix.rows(u + h)[0] - mix.rows(u - h)[0]) / (2 * h)


@pytest.mark.parametrize("kind", ["msm", "mm"])
@pytest.mark.parametrize("floor", [0.0, 1e-4])
def test_rows_and_derivatives_match_numerical_differentiation(kind, floor):
    mix = RowMixture(**MIX, kind=kind, floor=floor)
    u = _points()
    e, d = mix.rows(u)
    assert e.shape == d.shape == (len(u), 2) and np.isfinite(e).all() and np.isfinite(d).all()
    num = _numeric(mix, u)
    np.testing.assert_allclose(d, num, rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize("floor", [0.0, 1e-4])
def test_max_sum_rows_add_up_to_the_sum_mixture_cost(floor):
    mix = RowMixture(**MIX, kind="msm", floor=floor)
    u = np.linspace(-100, 300, 801)
    e, _ = mix.rows(u)
    total = 0.5 * (e ** 2).sum(axis=1)
    # -log sum_k a_k exp(-e_k^2 / 2) up to the constant log(N + D)
    a = mix.weights / mix.sds
    p = (a[None, :] * np.exp(-0.5 * ((u[:, None] - mix.means) / mix.sds) ** 2)).sum(axis=1)
    p = p + floor
    n_terms = mix.n_components + (floor > 0)
    big_n = n_terms * max(a.max(), floor)
    np.testing.assert_allclose(total, np.log(big_n + DAMPING) - np.log(p), rtol=1e-9,
                               atol=1e-9)
    np.testing.assert_allclose(total - total[400], mix.nll(u) - mix.nll(u[400]), atol=1e-9)


def test_far_from_every_component_the_factor_stays_well_conditioned():
    """libRSF's point: far off, the max-sum-mixture behaves like its widest component (the
    linear row has that component's slope), where a sum-mixture's gradient would vanish."""
    mix = RowMixture(**MIX, kind="msm")
    e, d = mix.rows(np.array([300.0, -300.0]))
    np.testing.assert_allclose(d[:, 0], 1.0 / MIX["sds"].max())
    assert np.all(np.abs(d[:, 1]) < 1e-3)     # the bounded row hardly moves there
    # with a flat floor the influence vanishes instead (a redescending factor)
    floored = RowMixture(**MIX, kind="msm", floor=1e-4)
    e, d = floored.rows(np.array([300.0]))
    assert e[0, 0] == 0.0 and abs(d[0, 0]) == 0.0 and abs(d[0, 1]) < 1e-12


def test_local_gaussian_is_the_gauss_newton_quadratic_of_the_rows():
    mix = RowMixture(**MIX, kind="msm")
    u0 = _points()
    shift, sd = mix.local_gaussian(u0)
    e, d = mix.rows(u0)
    # same gradient and Gauss-Newton curvature at u0
    np.testing.assert_allclose((u0 - shift) / sd ** 2, (d * e).sum(axis=1), rtol=1e-9,
                               atol=1e-12)
    np.testing.assert_allclose(1.0 / sd ** 2, (d * d).sum(axis=1), rtol=1e-9)
    # the max-mixture's stand-in is its chosen component
    mm = RowMixture(**MIX, kind="mm")
    shift, sd = mm.local_gaussian(np.array([0.1, 4.2, 30.0]))
    np.testing.assert_allclose(shift, MIX["means"])
    np.testing.assert_allclose(sd, MIX["sds"])


def test_offset_removal_centres_the_lowest_heavy_component():
    mix = RowMixture(np.array([0.08, 0.5, 0.42]), np.array([-9.0, 2.0, 6.0]),
                     np.ones(3)).without_offset()
    # the light component at -9 does not count as the line of sight (0.08 < 0.8 / 3)
    np.testing.assert_allclose(mix.means, [-11.0, 0.0, 4.0])


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="positive"):
        RowMixture(np.array([1.0, 0.0]), np.zeros(2), np.ones(2))
    with pytest.raises(ValueError, match="kind"):
        RowMixture(np.ones(1), np.zeros(1), np.ones(1), kind="sm")
