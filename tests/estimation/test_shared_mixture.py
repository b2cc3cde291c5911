"""The receiver's shared mixture: the VB-EM recovers a planted mixture, the self-tuning
variants follow the protocol, the per-satellite models use its components, and online
runs are causal (data after t changes nothing up to t)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from _synth import make_scenario

from gnss_outliers.estimation.evaluation import add_errors
from gnss_outliers.estimation.localizer import Localizer, LocalizerSettings
from gnss_outliers.estimation.noise_models import EpochContext
from gnss_outliers.estimation.shared_mixture import POOLED, SharedMixture, SharedMixtureSettings
from gnss_outliers.estimation.variants import MIXTURE_MIN_SD, make_noise

PLANTED = {"weights": np.array([0.6, 0.3, 0.1]), "means": np.array([0.0, 3.0, 15.0]),
           "sds": np.array([1.0, 2.0, 6.0])}


def _planted(n, rng):
    k = rng.choice(3, size=n, p=PLANTED["weights"])
    return rng.normal(PLANTED["means"][k], PLANTED["sds"][k])


def test_vb_em_recovers_a_planted_skewed_three_component_mixture():
    """10,000 residuals: a line-of-sight core, a multipath shoulder and a long NLOS tail
    (all on the long side, as NLOS delays are)."""
    rng = np.random.default_rng(0)
    u = _planted(10_000, rng)
    sm = SharedMixture(SharedMixtureSettings(max_samples=10_000, min_sd=0.01))
    sm.set_window(np.full(u.size, "G"), u, np.ones(u.size))
    sm.refresh()
    fit = sm.fit_of(POOLED)
    order = np.argsort(fit.weights)[::-1]
    assert fit.weights[order[3:]].sum() < 0.02  # nothing spurious of any weight
    top = order[:3][np.argsort(fit.means[order[:3]])]
    np.testing.assert_allclose(fit.weights[top], PLANTED["weights"], atol=0.03)
    assert np.all(np.abs(fit.means[top] - PLANTED["means"]) < 0.3 * PLANTED["sds"])
    np.testing.assert_allclose(np.sqrt(fit.variances[top]), PLANTED["sds"], rtol=0.15)
    # the factor rows keep the fit (no offset removal by default)
    rows = sm.mixture(POOLED)
    np.testing.assert_allclose(rows.means, fit.means)


def test_component_sigmas_are_floored_at_the_settings_floor():
    """Residuals tighter than the a-priori sigma (a NovAtel's line of sight, about 0.2
    sigma): the fit follows them, the factor rows do not go below ``min_sd`` (0.4 by
    default), and a lower floor lets them."""
    rng = np.random.default_rng(3)
    u = rng.normal(0.0, 0.2, 3000)
    assert SharedMixtureSettings().min_sd == 0.4
    for floor in (None, 0.1):
        s = SharedMixtureSettings() if floor is None else SharedMixtureSettings(min_sd=floor)
        sm = SharedMixture(s)
        sm.set_window(np.full(u.size, "G"), u, np.ones(u.size))
        sm.refresh()
        fit, rows = sm.fit_of(POOLED), sm.mixture(POOLED)
        heavy = int(np.argmax(fit.weights))
        assert abs(np.sqrt(fit.variances[heavy]) - 0.2) < 0.02
        assert rows.sds.min() >= s.min_sd - 1e-12
        assert abs(rows.sds[heavy] - max(0.2, s.min_sd)) < 0.02


def test_each_self_tuning_variant_has_its_floor_and_a_caller_can_set_another():
    assert make_noise("msm_vbi").settings.min_sd == MIXTURE_MIN_SD["msm"] == 0.4
    assert make_noise("mm_vbi").settings.min_sd == MIXTURE_MIN_SD["mm"] == 0.6
    assert make_noise("mm_vbi", min_sd=0.3).settings.min_sd == 0.3


def test_incremental_refits_grow_and_cap_the_components():
    rng = np.random.default_rng(1)
    s = SharedMixtureSettings(max_components=4, new_component_every=2, min_samples=50)
    sm = SharedMixture(s)
    for epoch in range(40):
        u = _planted(500, rng)
        sm.set_window(np.full(u.size, "G"), u, np.ones(u.size))
        sm.refresh()
        assert sm.fit_of(POOLED).n_components <= s.max_components
    assert sm.n_fits == 40


def test_self_tuning_variants_use_the_fallback_until_the_first_fit():
    nm = make_noise("msm_vbi", min_samples=30)
    ctx = EpochContext.of(["G01", "G02", "R03"], [2.0, 3.0, 4.0], time_gps_s=0.0)
    before = nm.factor_noise(ctx, np.array([0.5, 1.0, 60.0]))
    assert nm.mixtures() == {}
    assert all(f.kernel.name == "lcauchy" and f.mixture == POOLED for f in before)
    rng = np.random.default_rng(2)
    for t in range(5):
        r = _planted(12, rng) * 3.0
        nm.observe(EpochContext.of([f"G{i:02d}" for i in range(12)], np.full(12, 3.0),
                                   time_gps_s=float(t)), r)
    mix = nm.mixtures()[POOLED]
    after = nm.factor_noise(ctx, np.array([0.5, 1.0, 60.0]))
    assert all(f.kernel.is_gaussian and f.mixture == POOLED for f in after)
    # the local Gaussian of a residual near the core is about the core's width (x sigma)
    core = int(np.argmax(mix.weights))
    assert after[0].sigma_m == pytest.approx(2.0 * mix.sds[core], rel=0.5)
    # far off, in the NLOS component: weighed less, and hardly pulling (its stand-in
    # Gaussian is centred near the residual itself)
    assert after[2].sigma_m > 3 * after[0].sigma_m
    assert abs(60.0 - after[2].shift_m) < after[2].sigma_m
    nm.reset()
    assert nm.mixtures() == {}


def test_per_constellation_mixtures_once_each_has_enough_samples():
    rng = np.random.default_rng(3)
    sm = SharedMixture(SharedMixtureSettings(per_constellation=True, min_samples=200))
    u = np.r_[_planted(400, rng), _planted(100, rng) + 5.0]
    g = np.r_[np.full(400, "G"), np.full(100, "R")]
    sm.set_window(g, u, np.ones(u.size))
    sm.refresh()
    assert sm.key_of("G") == "G" and sm.key_of("R") == POOLED  # R: only 100 samples


def test_tied_per_satellite_weights_follow_the_satellite_window():
    """MH-GMM's satellites share the receiver's components; a satellite whose window sits
    in the NLOS component gets that component as its dominant one."""
    nm = make_noise("mhgmm")
    rng = np.random.default_rng(4)
    sv = [f"G{i:02d}" for i in range(10)]
    for t in range(40):
        r = rng.normal(0.0, 1.0, 10) * 2.0
        r[0] = rng.normal(15.0, 2.0) * 2.0       # G00: always delayed by about 30 m
        nm.observe(EpochContext.of(sv, np.full(10, 2.0), time_gps_s=float(t)), r)
    ok, w, means, var = nm.components(EpochContext.of(["G00", "G05"], [2.0, 2.0]))
    assert ok.all()
    dom = np.argmax(w, axis=1)
    assert means[0, dom[0]] > 15.0 and abs(means[1, dom[1]]) < 3.0


@pytest.mark.parametrize("variant", ["msm_vbi", "mm_vbi", "mhgmm_mpma"])
@pytest.mark.parametrize("solver", ["window", "fixed_lag"])
def test_online_mixture_fit_is_causal(variant, solver):
    """The estimate of every epoch up to t is the same whether or not the drive goes on
    after t: the mixtures learn from the past only."""
    sc = make_scenario(seed=13, n_epochs=90, noise_m=1.5)
    obs = sc["observations"].copy()
    rng = np.random.default_rng(5)
    bad = rng.random(len(obs)) < 0.25
    obs.loc[bad, "pseudorange_m"] += rng.uniform(8.0, 60.0, int(bad.sum()))
    t_cut = np.sort(obs["time_gps_s"].unique())[59]
    settings = LocalizerSettings(online_solver=solver)
    full = Localizer(make_noise(variant), settings).run_online(obs, sc["odometry"], sc["wls"])
    part = Localizer(make_noise(variant), settings).run_online(
        obs[obs["time_gps_s"] <= t_cut], sc["odometry"], sc["wls"])
    xyz = ["x_m", "y_m", "z_m"]
    np.testing.assert_allclose(part[xyz].to_numpy(), full[xyz].to_numpy()[:60], atol=1e-6)
    err = add_errors(full, sc["ground_truth"])["err2d_m"].to_numpy()
    assert np.isfinite(err).all() and err[30:].mean() < 3.0


def test_self_tuning_mixture_rejects_planted_outliers_in_the_window():
    sc = make_scenario(seed=3, n_epochs=150, noise_m=2.0)
    obs = sc["observations"].copy()
    rng = np.random.default_rng(1)
    bad = rng.random(len(obs)) < 0.3
    obs.loc[bad, "pseudorange_m"] += rng.uniform(10.0, 60.0, int(bad.sum()))
    err = {}
    for v in ("gaussian", "msm_vbi"):
        tr = Localizer(make_noise(v), LocalizerSettings()).run_online(obs, sc["odometry"],
                                                                     sc["wls"])
        err[v] = float(pd.Series(add_errors(tr, sc["ground_truth"])["err2d_m"])[50:].mean())
    assert err["msm_vbi"] < 0.8 * err["gaussian"], err
