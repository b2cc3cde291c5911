"""One-sided Cauchy: formulas against GTSAM, derived constants, and its use in the localizer."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from _synth import make_scenario

from gnss_outliers.estimation import kernels as K
from gnss_outliers.estimation import one_sided as O
from gnss_outliers.estimation.evaluation import add_errors
from gnss_outliers.estimation.localizer import Localizer, LocalizerSettings
from gnss_outliers.estimation.noise_models import EpochContext
from gnss_outliers.estimation.registry import ONE_SIDED_EFFICIENCIES
from gnss_outliers.estimation.variants import make_noise

E = np.array([-30.0, -4.0, -1.1, -0.2, 0.0, 0.3, 0.9, 2.5, 7.0, 100.0])


def test_weight_and_loss_match_the_gtsam_kernel():
    m = O.mestimator(0.6, 2.4)
    np.testing.assert_allclose(O.weight(E, 0.6, 2.4), [m.weight(e) for e in E], rtol=1e-12)
    np.testing.assert_allclose(O.loss(E, 0.6, 2.4), [m.loss(e) for e in E], rtol=1e-12)
    # by hand: e = 1.2 long with c_long 0.6 -> 1/(1+4); e = -1.2 short with c_short 2.4 -> 0.8
    assert O.weight(1.2, 0.6, 2.4) == pytest.approx(0.2)
    assert O.weight(-1.2, 0.6, 2.4) == pytest.approx(0.8)


def test_psi_and_dpsi_are_derivatives():
    h, e = 1e-6, np.array([-3.0, -0.7, 0.4, 1.3, 5.0])
    num = (O.loss(e + h, 0.6, 2.4) - O.loss(e - h, 0.6, 2.4)) / (2 * h)
    np.testing.assert_allclose(O.psi(e, 0.6, 2.4), num, rtol=1e-6)
    num2 = (O.psi(e + h, 0.6, 2.4) - O.psi(e - h, 0.6, 2.4)) / (2 * h)
    np.testing.assert_allclose(O.dpsi(e, 0.6, 2.4), num2, rtol=1e-4, atol=1e-7)


def test_symmetric_limit_is_the_cauchy():
    c = K.tuning_constant("cauchy", 90)
    assert K.clock_shift("lcauchy", c, c) == 0.0
    assert K.efficiency("lcauchy", c, c) == pytest.approx(0.90, abs=1e-8)


def _grid_efficiency(c_long, c_short):
    """Independent check: plain grid sums instead of quadrature, shift by bisection."""
    z = np.linspace(-12, 12, 400_001)
    w = np.exp(-0.5 * z * z)
    w /= w.sum()
    lo, hi = -5.0, 5.0
    for _ in range(80):
        d = 0.5 * (lo + hi)
        if (O.psi(z - d, c_long, c_short) * w).sum() > 0:
            lo = d
        else:
            hi = d
    return ((O.dpsi(z - d, c_long, c_short) * w).sum() ** 2
            / (O.psi(z - d, c_long, c_short) ** 2 * w).sum()), d


@pytest.mark.parametrize("eff", ONE_SIDED_EFFICIENCIES)
def test_derived_constants_reach_their_efficiency(eff):
    c = K.tuning_constant("lcauchy", eff)
    got, shift = _grid_efficiency(c, K.short_constant())
    assert got == pytest.approx(eff / 100, abs=1e-4)
    # the clock takes up a negative shift: long residuals pull less than short ones
    assert shift == pytest.approx(K.clock_shift("lcauchy", c), abs=1e-4) and shift < 0
    cs = [K.tuning_constant("lcauchy", e) for e in ONE_SIDED_EFFICIENCIES]
    assert cs == sorted(cs, reverse=True) and cs[0] < K.tuning_constant("cauchy", 80)


def test_unreachable_efficiency_is_refused():
    with pytest.raises(ValueError, match="not reachable"):
        K.tuning_constant("lcauchy", 99)


def test_long_pseudorange_pulls_less_than_short():
    """Three clean measurements of a scalar at 0 and one 5 sigma long or short. A factor's
    error is modelled - measured (as PseudorangeFactor's), so 'long' is z = +5."""
    def solve(z_out):
        g = gtsam.NonlinearFactorGraph()
        noise = gtsam.noiseModel.Robust.Create(O.mestimator(0.5, 3.0),
                                               gtsam.noiseModel.Isotropic.Sigma(1, 1.0))
        for z in (0.0, 0.0, 0.0, z_out):
            g.add(gtsam.PriorFactorDouble(0, z, noise))
        v = gtsam.Values()
        v.insert(0, 0.0)
        return gtsam.LevenbergMarquardtOptimizer(g, v).optimize().atDouble(0)

    long_, short = solve(5.0), solve(-5.0)
    assert 0.0 < long_ < 0.05
    assert short < -1.0


def test_variant_uses_the_derived_constant_and_a_100_m_outlier_gets_no_weight():
    nm = make_noise("lcauchy_60")
    assert nm.c == pytest.approx(K.tuning_constant("lcauchy", 60))
    f = nm.factor_noise(EpochContext.of(["G01"], [4.0]), None)[0]
    # (Robust.weight takes the norm of its argument; the kernel itself sees the sign)
    m = O.mestimator(nm.c, nm.c2)
    assert m.weight(100.0 / 4.0) < 1e-3 and m.weight(-100.0 / 4.0) < 0.01
    assert m.weight(-2.0 / 4.0) > 0.95 > 0.7 > m.weight(2.0 / 4.0)
    assert f.noise is nm.factor_noise(EpochContext.of(["G09"], [4.001]), None)[0].noise  # cached


def test_localizer_beats_the_symmetric_cauchy_under_nlos_delays():
    """Half the satellites delayed by 4-12 m (multipath-like, long only, below the innovation
    gate) at every epoch: the symmetric kernel lets the clock and position share the delay."""
    sc = make_scenario(seed=21, n_epochs=60)
    obs = sc["observations"].copy()
    rng = np.random.default_rng(4)
    for t in obs["time_gps_s"].unique():
        rows = np.flatnonzero(obs["time_gps_s"].to_numpy() == t)
        hit = rng.choice(rows, len(rows) // 2, replace=False)
        obs.loc[obs.index[hit], "pseudorange_m"] += rng.uniform(4.0, 12.0, len(hit))
    err = {}
    for name in ("cauchy_90", "lcauchy_60"):
        tr = Localizer(make_noise(name), LocalizerSettings()).run_batch(obs, None, sc["wls"])
        err[name] = float(add_errors(tr, sc["ground_truth"])["err2d_m"].mean())
    assert err["lcauchy_60"] < 0.5 * err["cauchy_90"], err


@pytest.mark.parametrize("name", ["gmm", "mhgmm"])
def test_mixtures_can_guard_with_the_one_sided_kernel(name):
    nm = make_noise(name, one_sided_efficiency=60)
    c = K.tuning_constant("lcauchy", 60)
    f = nm.factor_noise(EpochContext.of(["G01"], [3.0]), None)[0]  # no fit yet: the guard
    assert f.noise is K.robust_noise("lcauchy", c, 3.0)
    assert nm.seed_noise().name == "lcauchy_60"
    # the defaults: gmm guards with the paper's symmetric Cauchy, the MH-GMMs' d = 0 is the
    # one-sided Cauchy at 80 % (chosen over the 22 drives); one_sided_efficiency=None: the paper's
    default = make_noise(name).factor_noise(EpochContext.of(["G01"], [3.0]), None)[0]
    symmetric = K.robust_noise("cauchy", K.tuning_constant("cauchy", 85), 3.0)
    if name == "gmm":
        assert default.noise is symmetric
    else:
        assert default.noise is K.robust_noise("lcauchy", K.tuning_constant("lcauchy", 80), 3.0)
        paper = make_noise(name, one_sided_efficiency=None)
        assert paper.factor_noise(EpochContext.of(["G01"], [3.0]), None)[0].noise is symmetric
