"""Noise-model variants: registry, protocol conformance, hypothesis rules, a toy solve."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from gnss_outliers.estimation import kernels as K
from gnss_outliers.estimation.mixtures import GMMNoise, MHGMMNoise
from gnss_outliers.estimation.noise_models import EpochContext, FactorNoise
from gnss_outliers.estimation.variants import VARIANT_NAMES, make_noise

SV = ["G01", "G02", "C03"]
SIG = np.array([2.0, 5.0, 10.0])


def C(sv, sigma, motion=None, t=0.0):  # noqa: N802 - short for the many calls below
    return EpochContext.of(sv, sigma, time_gps_s=t, motion_delta_m=motion)


def test_registry_order_and_unknown_name():
    assert VARIANT_NAMES[0] == "gaussian"
    assert VARIANT_NAMES[1:5] == ("fair_95", "fair_90", "fair_85", "fair_80")
    assert VARIANT_NAMES[-5:] == ("gmm", "mhgmm", "mhgmm_mpma", "mm_vbi", "msm_vbi")
    assert VARIANT_NAMES[25:29] == ("lcauchy_80", "lcauchy_70", "lcauchy_60", "lcauchy_50")
    assert len(VARIANT_NAMES) == 1 + 24 + 4 + 5
    with pytest.raises(ValueError, match="valid: gaussian, fair_95"):
        make_noise("cauchy_70")


@pytest.mark.parametrize("name", VARIANT_NAMES)
def test_every_variant_follows_the_protocol(name):
    nm = make_noise(name)
    assert nm.name == name
    assert isinstance(nm.iterative, bool)
    for res in (None, np.array([0.5, -3.0, 40.0])):
        out = nm.factor_noise(C(SV, SIG, 1.0), res)
        assert len(out) == 3 and all(isinstance(f, FactorNoise) for f in out)
        for f in out:
            assert f.noise.dim() == 1 and math.isfinite(f.shift_m) and f.sigma_m > 0
    nm.observe(C(SV, SIG, 1.0), np.array([0.1, 0.2, 0.3]))
    nm.reset()


def test_mestimator_variant_uses_derived_constant():
    nm = make_noise("gm_90")
    f = nm.factor_noise(C(["G01"], [4.0]), None)[0]
    c = K.tuning_constant("gm", 90)
    assert nm.c == pytest.approx(2.8937, abs=1e-4)
    # whitened 20 -> weight c^4/(c^2+e^2)^2 of the GM kernel
    assert f.noise.weight(np.array([80.0 / 4.0])) == pytest.approx(
        float(K.weight("gm", 20.0, c)), rel=1e-9)
    assert f.noise is nm.factor_noise(C(["G09"], [4.0001]), None)[0].noise  # cached


def _fill(nm, rng, n=40, sv="G01", outlier_frac=0.3, moved_m=2.0):
    for _ in range(n):
        r = rng.normal(25.0, 5.0) if rng.random() < outlier_frac else rng.normal(1.0, 1.0)
        nm.observe(C([sv], [3.0], moved_m), np.array([r]))


def test_gmm_falls_back_until_window_is_full(rng):
    nm = GMMNoise(tied=False, window=30, min_samples=15)
    _fill(nm, rng, n=14)
    f = nm.factor_noise(C(["G01"], [3.0]), np.array([0.5]))[0]
    assert f.noise.robust() is not None and f.shift_m == 0.0
    _fill(nm, rng, n=1)
    g = nm.mixture("G01")
    assert g is not None
    # max-mixture: the residual picks its own component
    near, far = nm.factor_noise(C(["G01", "G01"], [3.0, 3.0]), np.array([1.0, 26.0]))
    assert near.shift_m == pytest.approx(g.means[g.most_likely(1.0)])
    assert near.hypothesis != far.hypothesis
    assert far.noise.sigmas()[0] > near.noise.sigmas()[0]


def test_gmm_rows_carry_every_component_for_the_window_to_rechoose(rng):
    """Each max-mixture row hands the window solver all its (floored) components; at the
    row's own residual the best of them is the component the row was built with."""
    nm = GMMNoise(tied=False, window=40, min_samples=15)
    _fill(nm, rng, n=40)
    g = nm.mixture("G01")
    res = np.array([1.0, 24.0, 7.0])
    for r, f in zip(res, nm.factor_noise(C(["G01"] * 3, [3.0] * 3), res)):
        comps = np.array(f.switch.components)
        assert len(comps) == g.n_components and np.isfinite(comps).all()
        best = np.argmax(comps[:, 0] - 0.5 * ((r - comps[:, 1]) / comps[:, 2]) ** 2)
        assert (comps[best, 1], comps[best, 2]) == pytest.approx((f.switch.shift_m,
                                                                 f.switch.sigma_m))
    fixed = GMMNoise(tied=False, window=40, min_samples=15, window_rechoice=False)
    _fill(fixed, np.random.default_rng(0), n=40)
    assert fixed.factor_noise(C(["G01"], [3.0]), res[:1])[0].switch.components == ()
    with pytest.raises(TypeError, match="window_rechoice must be true or false"):
        GMMNoise(window_rechoice="False")  # a string from a command line is refused


def test_tied_mixtures_refuse_the_parameters_of_the_fit_they_do_not_use():
    """With tied components (the default) a satellite's own VB fit is not used, so its
    parameters are refused by name instead of being ignored; untied they take effect."""
    for name in ("gmm", "mhgmm", "mhgmm_mpma"):
        with pytest.raises(ValueError, match="fixed_zero: .*tied=False"):
            make_noise(name, fixed_zero=True)
        with pytest.raises(ValueError, match="min_samples, n_components: .*tied=False"):
            make_noise(name, min_samples=10, n_components=2)
        make_noise(name, window=20, sigma_floor=0.5)  # used by the tied components too
    untied = make_noise("mhgmm", tied=False, n_components=2, fixed_zero=True)
    assert untied.vb.n_components == 2 and untied.vb.fixed_means == (0.0,)


def test_mhgmm_hypothesis_rule(rng):
    nm = MHGMMNoise(tied=False, window=60, min_samples=15, sigma_floor=0.0)
    _fill(nm, rng, n=60)
    g = nm.mixture("G01")
    k = g.dominant
    mu, lam = g.means[k], g.precisions[k]
    # d = 1 exactly when lam (eps - mu)^2 < 2 ln 2
    edge = math.sqrt(2 * math.log(2) / lam)
    inside, outside = mu + 0.99 * edge, mu + 1.01 * edge
    a, b = nm.factor_noise(C(["G01", "G01"], [3.0, 3.0]), np.array([inside, outside]))
    assert (a.hypothesis, b.hypothesis) == (1, 0)
    assert a.shift_m == pytest.approx(mu) and a.noise.sigmas()[0] == pytest.approx(lam ** -0.5, abs=1e-3)
    assert b.shift_m == 0.0 and b.noise.robust() is not None
    # before a solve (no residual) every pseudorange starts under the Cauchy hypothesis
    assert nm.factor_noise(C(["G01"], [3.0]), None)[0].hypothesis == 0
    # d1_threshold moves the edge of the same test: at 4 (2 sigma) the outside one is d = 1
    wide = MHGMMNoise(tied=False, window=60, min_samples=15, sigma_floor=0.0, d1_threshold=4.0)
    _fill(wide, np.random.default_rng(0), n=60)
    gw = wide.mixture("G01")
    kw = gw.dominant
    edge_w = math.sqrt(4.0 / gw.precisions[kw])
    c, d = wide.factor_noise(C(["G01", "G01"], [3.0, 3.0]),
                             gw.means[kw] + np.array([0.99, 1.01]) * edge_w)
    assert (c.hypothesis, d.hypothesis) == (1, 0)
    assert c.switch.m2 == pytest.approx(4.0)  # the window re-decides on the same edge
    with pytest.raises(ValueError, match="d1_threshold must be > 0"):
        MHGMMNoise(tied=False, d1_threshold=0.0)


def test_mhgmm_mpma_shift_follows_motion(rng):
    plain, mp = (MHGMMNoise(tied=False, mpma=False, sigma_floor=0.0),
                 MHGMMNoise(tied=False, mpma=True, sigma_floor=0.0))
    for nm in (plain, mp):
        _fill(nm, np.random.default_rng(7), n=30, moved_m=6.0)
    g = mp.mixture("G01")
    k = g.dominant
    mu, lam = g.means[k], g.precisions[k]
    eps = mu + 2.0 / math.sqrt(lam)  # outside the plain rule (m^2 = 4 > 1.386)
    assert plain.factor_noise(C(["G01"], [3.0]), np.array([eps]))[0].hypothesis == 0
    f = mp.factor_noise(C(["G01"], [3.0]), np.array([eps]))[0]
    s = mp.motion_delta_m ** 2 / 9
    assert mp.motion_delta_m == 6.0
    # by hand: lam*S = lam*4; m^2 = 4 / (1 + 4 lam)^2 < 2 ln 2 for lam > 0.1
    assert lam > 0.1
    # d = 1 with the MAP shift at its fixed point: the unshifted mode widened by S
    # (mpma.py), and the window solver's re-decision says the paper's test in its whitening
    assert f.hypothesis == 1 and f.shift_m == pytest.approx(mu)
    assert f.sigma_m == pytest.approx(math.sqrt(1 / lam + s))
    m2 = (eps - mu) ** 2 / (1 / lam + s)
    paper = lam * (eps - mu - lam * s * (eps - mu) / (1 + lam * s)) ** 2
    assert (m2 < f.switch.m2) == (paper < 2 * math.log(2)) and f.switch.shift_m == f.shift_m
    assert f.switch.m2 == pytest.approx(2 * math.log(2) * (1 + lam * s))
    # the predicted motion of the current epoch, when given, replaces the observed one
    f0 = mp.factor_noise(C(["G01"], [3.0], 0.0), np.array([eps]))[0]
    assert mp.motion_delta_m == 0.0 and f0.hypothesis == 0  # no motion: no shift
    f3 = mp.factor_noise(C(["G01"], [3.0], 3.0), np.array([eps]))[0]
    s3 = 1.0  # 3^2 / 9
    assert f3.sigma_m == pytest.approx(math.sqrt(1 / lam + s3))
    # a chain's first epoch (no motion) keeps the last one
    again = mp.factor_noise(C(["G01"], [3.0]), np.array([eps]))[0]
    assert again.sigma_m == pytest.approx(f3.sigma_m)


def _toy_solve(nm, z, sig, rounds=6):
    """Estimate a scalar x from z_i = x + e_i with the variant's factors (prior factors on
    z_i - shift), alternating hypotheses like the localizer."""
    key = gtsam.symbol("x", 0)
    x, res = float(np.median(z)), None
    sv = [f"G{i:02d}" for i in range(len(z))]
    for _ in range(rounds):
        fn = nm.factor_noise(C(sv, sig), res)
        g = gtsam.NonlinearFactorGraph()
        for zi, f in zip(z, fn):
            g.add(gtsam.PriorFactorDouble(key, float(zi - f.shift_m), f.noise))
        v = gtsam.Values()
        v.insert(key, x)
        x = gtsam.LevenbergMarquardtOptimizer(g, v).optimize().atDouble(key)
        res = z - x
        if not nm.iterative:
            break
    return x, res


def test_toy_solve_rejects_outliers(rng):
    truth = 10.0
    err = {}
    for name in ("gaussian", "cauchy_80", "gm_90", "mhgmm", "mhgmm_mpma"):
        nm = make_noise(name, **({} if name in ("gaussian", "cauchy_80", "gm_90")
                                 else {"window": 20}))
        errs = []
        for t in range(30):
            z = truth + rng.normal(0, 1.0, 12)
            z[:3] += rng.uniform(30, 60, 3)      # three NLOS-like positive biases
            x, res = _toy_solve(nm, z, np.full(12, 1.0))
            nm.observe(C([f"G{i:02d}" for i in range(12)], np.full(12, 1.0), 0.5), res)
            if t >= 15:
                errs.append(abs(x - truth))
        err[name] = float(np.mean(errs))
    assert err["gaussian"] > 8.0
    for name in ("cauchy_80", "gm_90", "mhgmm", "mhgmm_mpma"):
        assert err[name] < 1.0, err


def test_component_sigma_is_floored_by_the_a_priori_sigma(rng):
    for cls in (GMMNoise, MHGMMNoise):
        nm = cls(tied=False, window=40, min_samples=15, sigma_floor=1.0)
        _fill(nm, rng, n=40, outlier_frac=0.0)  # LOS window: sigma about 1 m
        g = nm.mixture("G01")
        assert math.sqrt(g.variances[g.dominant]) < 2.0
        f = nm.factor_noise(C(["G01"], [4.0]), np.array([g.means[g.dominant]]))[0]
        assert not hasattr(f.noise, "robust") and f.noise.sigmas()[0] == pytest.approx(4.0)
    with pytest.raises(ValueError, match="sigma_floor"):
        GMMNoise(tied=False, sigma_floor=-1.0)


def test_gmm_gate_sends_unexplained_residuals_to_cauchy(rng):
    nm = GMMNoise(tied=False, window=40, min_samples=15, sigma_floor=0.0, gate_sigma=2.0)
    _fill(nm, rng, n=40, outlier_frac=0.0)
    g = nm.mixture("G01")
    k = g.dominant
    sd = math.sqrt(g.variances[k])
    near, far = nm.factor_noise(C(["G01", "G01"], [3.0, 3.0]),
                                np.array([g.means[k] + 1.5 * sd, g.means[k] + 2.5 * sd]))
    assert not hasattr(near.noise, "robust") and near.shift_m == pytest.approx(g.means[k])
    assert far.noise.robust() is not None and far.shift_m == 0.0
    assert far.hypothesis == g.n_components
    ungated = GMMNoise(tied=False, window=40, min_samples=15, sigma_floor=0.0, gate_sigma=None)
    _fill(ungated, np.random.default_rng(3), n=40, outlier_frac=0.0)
    wide = ungated.factor_noise(C(["G01"], [3.0]), np.array([80.0]))[0]
    assert not hasattr(wide.noise, "robust")


@pytest.mark.parametrize("name", ["gmm", "mhgmm", "mhgmm_mpma"])
def test_reset_forgets_the_windows(name, rng):
    nm = make_noise(name)
    _fill(nm, rng, n=30)
    assert nm.mixture("G01") is not None
    nm.reset()
    assert nm.mixture("G01") is None
    f = nm.factor_noise(C(["G01"], [3.0]), np.array([0.5]))[0]
    assert f.noise.robust() is not None and f.shift_m == 0.0  # the Cauchy fallback again


class _MotionSpy(MHGMMNoise):
    """mhgmm_mpma recording the predicted motion the localizer hands to factor_noise."""

    def __init__(self, **kw):
        super().__init__(mpma=True, **kw)
        self.given = []

    def factor_noise(self, ctx, residual_m):
        if ctx.motion_delta_m is not None:
            self.given.append(ctx.motion_delta_m)
        return super().factor_noise(ctx, residual_m)


def _biased_drive(bias_m=30.0, sv="G03"):
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).parent))
    from _synth import make_scenario

    sc = make_scenario(seed=4, n_epochs=60, speed=10.0)
    obs = sc["observations"].copy()
    obs.loc[obs["sv_id"] == sv, "pseudorange_m"] += bias_m  # a constant NLOS-like bias
    return sc, obs


def test_batch_fills_windows_and_learns_the_bias_as_a_mean_shift():
    from gnss_outliers.estimation.localizer import Localizer, LocalizerSettings

    sc, obs = _biased_drive()
    adaptive = MHGMMNoise(tied=False, window=30, min_samples=10)
    # min_samples beyond the drive and no shared mixture: the Cauchy fallback throughout
    fallback = MHGMMNoise(tied=False, window=100, min_samples=100, shared=None)
    trajs = {}
    for key, nm in (("adaptive", adaptive), ("fallback", fallback)):
        trajs[key] = Localizer(nm, LocalizerSettings(use_odometry=False)).run_batch(
            obs, None, sc["wls"])
    g = adaptive.mixture("G03")
    assert g is not None and fallback.mixture("G03") is None
    assert g.means[g.dominant] == pytest.approx(30.0, abs=3.0)  # the bias, learned in batch
    # the biased satellite now enters with d = 1 and a shift near the bias
    res = np.array([g.means[g.dominant]])
    f = adaptive.factor_noise(C(["G03"], [2.0]), res)[0]
    assert f.hypothesis == 1 and f.shift_m == pytest.approx(30.0, abs=3.0)
    xyz_a = trajs["adaptive"][["x_m", "y_m", "z_m"]].to_numpy()
    xyz_f = trajs["fallback"][["x_m", "y_m", "z_m"]].to_numpy()
    assert np.max(np.linalg.norm(xyz_a - xyz_f, axis=1)) > 1e-3  # adaptive != fallback
    gt = sc["ground_truth"][["x_m", "y_m", "z_m"]].to_numpy()
    err_a = np.linalg.norm(xyz_a - gt, axis=1)[20:].mean()
    err_f = np.linalg.norm(xyz_f - gt, axis=1)[20:].mean()
    # a Cauchy already rejects a constant 30 m bias: the mixture must not lose to it
    assert err_a < 1.0 and err_a <= err_f + 0.2, (err_a, err_f)


def test_online_passes_the_predicted_motion_to_mpma():
    from gnss_outliers.estimation.localizer import Localizer, LocalizerSettings

    sc, obs = _biased_drive()
    spy = _MotionSpy(window=30)
    Localizer(spy, LocalizerSettings(use_odometry=False)).run_online(obs, None, sc["wls"])
    given = np.array(spy.given)
    assert len(given) >= 50
    # 10 m/s at 1 s epochs: the prediction moves about 10 m
    assert np.median(given[5:]) == pytest.approx(10.0, abs=1.5)
    assert spy.mixture("G03") is not None
