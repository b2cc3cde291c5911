"""Variational Bayesian EM for 1-D mixtures: planted mixtures, pruning, merging, warm start."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from gnss_outliers.estimation.vbgmm import VBGMM


def planted(rng, n=1000):
    z = rng.random(n) < 0.7
    return np.where(z, rng.normal(0.0, 1.0, n), rng.normal(25.0, 8.0, n)), z


def _sorted(g):
    o = np.argsort(g.means)
    return g.weights[o], g.means[o], np.sqrt(g.variances[o])


def test_recovers_planted_two_component_mixture(rng):
    x, z = planted(rng)
    g = VBGMM(n_components=3).fit(x)
    assert g.converged and g.n_components == 2   # the spare component is pruned or merged
    w, m, s = _sorted(g)
    np.testing.assert_allclose(w, [0.7, 0.3], atol=0.03)
    assert abs(m[0]) < 0.15 and abs(m[1] - 25.0) < 1.5
    assert m[1] == pytest.approx(np.mean(x[~z]), abs=0.5)
    np.testing.assert_allclose(s, [1.0, 8.0], rtol=0.1)
    # the narrow component's spread matches its own samples
    assert s[0] == pytest.approx(np.std(x[z]), rel=0.03)
    assert g.dominant == int(np.argmin(np.abs(g.means)))


def test_agrees_with_sklearn_variational_mixture(rng):
    sk = pytest.importorskip("sklearn.mixture")
    x, _ = planted(rng)
    g = VBGMM(n_components=3).fit(x)
    b = sk.BayesianGaussianMixture(
        n_components=3, weight_concentration_prior_type="dirichlet_distribution",
        weight_concentration_prior=1e-2, max_iter=500, random_state=0).fit(x[:, None])
    keep = b.weights_ > 0.05
    o = np.argsort(b.means_.ravel()[keep])
    bw, bm = b.weights_[keep][o], b.means_.ravel()[keep][o]
    bs = np.sqrt(b.covariances_.ravel()[keep][o])
    w, m, s = _sorted(g)
    assert len(bw) == len(w) == 2
    np.testing.assert_allclose(w, bw, atol=0.01)
    np.testing.assert_allclose(m, bm, atol=0.2)
    # sklearn's prior scale is the sample variance, ours the MAD: its narrow mode is wider
    np.testing.assert_allclose(s, bs, rtol=0.15)


def test_minimum_sample_count(rng):
    vb = VBGMM(min_samples=10)
    assert vb.fit(rng.normal(size=9)) is None
    assert vb.fit(rng.normal(size=10)) is not None
    assert vb.fit(np.r_[rng.normal(size=9), np.nan]) is None


def test_single_gaussian_collapses_to_one_component(rng):
    x = rng.normal(3.0, 2.0, 400)
    g = VBGMM(n_components=4).fit(x)
    assert g.n_components == 1
    assert g.means[0] == pytest.approx(3.0, abs=0.3)
    assert np.sqrt(g.variances[0]) == pytest.approx(2.0, rel=0.1)


def test_fixed_mean_component(rng):
    x, z = planted(rng)
    g = VBGMM(n_components=3, fixed_means=(0.0,)).fit(x)
    assert g.n_components == 2
    assert g.fixed[0] == 0.0 and g.means[0] == 0.0
    # only the precision is learned: 1/E[lambda] is the mean square about the pin
    assert g.variances[0] == pytest.approx(np.mean(x[z] ** 2), rel=0.05)
    # the pin survives an offset of the data and a warm start
    g2 = VBGMM(n_components=3, fixed_means=(0.0,)).fit(x + 0.5, warm_start=g)
    assert g2.means[0] == 0.0 and np.isfinite(g2.fixed[0])


def test_warm_start_converges_faster_to_the_same_fit(rng):
    x, _ = planted(rng, 600)
    vb = VBGMM(n_components=3)
    cold = vb.fit(x)
    shifted = x[50:]  # the next window: most samples shared
    warm = vb.fit(shifted, warm_start=cold)
    again = vb.fit(shifted)
    assert warm.n_iter < again.n_iter
    np.testing.assert_allclose(_sorted(warm)[1], _sorted(again)[1], atol=0.1)


def test_merge_of_near_identical_components(rng):
    # without pruning, only merging can bring five starting components down to two
    x, _ = planted(rng)
    g = VBGMM(n_components=5, prune_weight=0.0).fit(x)
    assert g.n_components == 2
    assert g.converged


def test_logpdf_normalised(rng):
    x, _ = planted(rng)
    g = VBGMM().fit(x)
    grid = np.linspace(-80, 130, 20001)
    assert np.trapezoid(np.exp(g.logpdf(grid)), grid) == pytest.approx(1.0, abs=1e-4)
    assert g.most_likely(np.array([0.1, 30.0])).tolist() == [
        int(np.argmin(g.means)), int(np.argmax(g.means))]


def test_fit_many_equals_one_fit_per_set(rng):
    # windows of different lengths, one too short, mixed cold and warm starts, a pinned mean:
    # the lock-step batch must give each set exactly its own fit
    for fixed in ((), (0.0,)):
        vb = VBGMM(n_components=3, min_samples=10, fixed_means=fixed)
        xs = [planted(rng, n)[0] for n in (40, 25, 9, 60, 30)]
        xs.append(rng.normal(2.0, 1.0, 30))  # a single mode: components pruned or merged
        warm = [None, vb.fit(planted(rng, 40)[0]), None, None, vb.fit(xs[4][5:]), None]
        many = vb.fit_many(xs, warm)
        assert many[2] is None
        for x, w, g in zip(xs, warm, many):
            one = vb.fit(x, warm_start=w)
            if one is None:
                assert g is None
                continue
            assert (g.n_components, g.n_iter, g.converged) == (one.n_components, one.n_iter,
                                                               one.converged)
            for f in ("weights", "means", "variances", "alpha", "beta", "nu", "W", "fixed"):
                np.testing.assert_allclose(getattr(g, f), getattr(one, f), rtol=1e-12, atol=0)
    with pytest.raises(ValueError, match="warm starts"):
        vb.fit_many(xs, warm[:2])


def test_warm_max_iter_caps_only_warm_fits(rng):
    x, _ = planted(rng, 300)
    cold = VBGMM(n_components=3).fit(x)
    capped = VBGMM(n_components=3, warm_max_iter=2)
    assert capped.fit(x).n_iter == cold.n_iter          # a cold start runs to convergence
    g = capped.fit(x[::-1] + 3.0, warm_start=cold)      # a shifted window, far from the warm fit
    assert g.n_iter == 2 and not g.converged


def test_a_sample_left_by_a_pruned_component_goes_to_the_kept_ones(rng):
    # the warm fit's far component holds five samples; in the next window it holds one, less
    # than prune_weight of the mass, and is pruned: that sample's responsibility was all on it
    # (exactly 0 on the bulk), so a plain renormalisation divided 0 by 0 and put NaN into EM
    vb = VBGMM(n_components=2)
    warm = vb.fit(np.r_[rng.normal(0.0, 1.0, 300), rng.normal(1e4, 1.0, 5)])
    assert warm.n_components == 2
    x = np.r_[rng.normal(0.0, 1.0, 300), 1e4]
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # 0/0 warns "invalid value"
        g = vb.fit(x, warm_start=warm)
    assert g.n_components == 1 and g.weights.sum() == pytest.approx(1.0)
    for f in ("weights", "means", "variances", "alpha", "beta", "nu", "W"):
        assert np.isfinite(getattr(g, f)).all(), f
    # every sample belongs to the one component left: its mean is the samples' mean
    assert g.means[0] == pytest.approx(x.mean(), rel=1e-3)
