"""Conformance suites over every registered noise variant, online solver and closed-loop
strategy (``estimation/registry.py``), in the spirit of scikit-learn's
``parametrize_with_checks``: an entry added as one module and one registry line is checked
here without a test of its own. Causality (every variant, every solver, drives cut at several
epochs) is ``test_causality.py``; the kernels' own table ``test_kernel_table.py``."""

from __future__ import annotations

import gtsam
import numpy as np
import pandas as pd
import pytest
from _synth import make_scenario

from gnss_outliers.estimation import kernels as K
from gnss_outliers.estimation import registry
from gnss_outliers.estimation.evaluation import add_errors
from gnss_outliers.estimation.graph import B, X
from gnss_outliers.estimation.localizer import Localizer, LocalizerSettings, online_solver
from gnss_outliers.estimation.noise_models import EpochContext, FactorNoise, PseudorangeNoise
from gnss_outliers.estimation.strategies import (MISSING_COLUMN, PRIOR_COLUMN, Strategy,
                                                 StrategySettings, apply_strategy,
                                                 make_strategy_noise, strategy_of)
from gnss_outliers.estimation.variants import make_noise
from gnss_outliers.features.constants import C_MPS

VARIANTS = registry.VARIANT_NAMES
SV = np.array(["G01", "G02", "G03", "G04", "C01", "C02", "C03", "R05"])
SIGMA = np.array([1.5, 2.0, 3.0, 6.0, 2.5, 4.0, 9.0, 5.0])


def _epochs(seed: int = 3, n: int = 45):
    """A seeded sequence of epoch contexts and residuals (m), 20 % long outliers."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        res = rng.normal(0.0, 1.0, len(SV)) * SIGMA
        bad = rng.random(len(SV)) < 0.2
        res[bad] += rng.uniform(10.0, 80.0, int(bad.sum()))
        out.append((EpochContext.of(SV, SIGMA, k=k, time_gps_s=float(k), motion_delta_m=5.0),
                    res))
    return out


def _replay(nm: PseudorangeNoise, epochs) -> list[tuple]:
    """Feed a model a sequence (factor noise, then the epoch's residuals, and the window of
    the last 15 epochs to a model that learns from it); every FactorNoise it gave."""
    seen = []
    for i, (ctx, res) in enumerate(epochs):
        for r in (None, res):
            seen += [(f.sigma_m, f.shift_m, f.kernel, f.hypothesis, f.mixture)
                     for f in nm.factor_noise(ctx, r)]
        nm.observe(ctx, res)
        if nm.uses_window:
            last = epochs[max(0, i - 14):i + 1]
            nm.observe_window(np.concatenate([np.full(c.n, c.time_gps_s) for c, _ in last]),
                              np.concatenate([c.gnss for c, _ in last]),
                              np.concatenate([c.sigma_m for c, _ in last]),
                              np.concatenate([r for _, r in last]))
        if nm.uses_delayed:
            nm.observe_delayed(ctx, res)
    return seen


# --------------------------------------------------------------------------- noise variants

@pytest.mark.parametrize("name", VARIANTS)
def test_variant_is_a_noise_model_under_its_name(name):
    spec = registry.parse_variant(name)
    nm = make_noise(name)
    assert isinstance(nm, PseudorangeNoise) and nm.name == name == spec.name
    for flag in ("iterative", "ungated", "uses_window", "uses_delayed"):
        assert isinstance(getattr(type(nm), flag), bool), flag
    for hook in (nm.warmup_noise(), nm.seed_noise()):
        assert hook is None or isinstance(hook, PseudorangeNoise)
    assert isinstance(nm.mixtures(), dict)
    if spec.family == "kernel":  # parsed once: the kernel and efficiency are fields
        assert nm.kernel.name == spec.kernel
        assert nm.c == pytest.approx(K.tuning_constant(spec.kernel, spec.efficiency))


@pytest.mark.parametrize("name", VARIANTS)
def test_learned_offsets_are_none_or_one_finite_value_per_row(name):
    """``learned_offset_m`` (read by the learned gate): None for a model that learns no
    per-satellite bias, else one finite value per pseudorange, before and after learning."""
    nm = make_noise(name)
    epochs = _epochs()
    for when in ("fresh", "after the epochs"):
        ctx = epochs[-1][0]
        off = nm.learned_offset_m(ctx)
        if off is not None:
            off = np.asarray(off)
            assert off.shape == (ctx.n,) and np.isfinite(off).all(), when
        _replay(nm, epochs)


@pytest.mark.parametrize("name", VARIANTS)
def test_reset_forgets_and_a_replay_is_deterministic(name):
    epochs = _epochs()
    nm = make_noise(name)
    first = _replay(nm, epochs)
    nm.reset()
    assert _replay(nm, epochs) == first
    assert _replay(make_noise(name), epochs) == first
    # an adaptive model learns: after the sequence it weighs an epoch differently than fresh
    if nm.iterative:
        ctx, res = epochs[-1]
        row = lambda f: (f.sigma_m, f.shift_m, f.kernel, f.mixture, f.switch)  # noqa: E731
        learnt = [row(f) for f in nm.factor_noise(ctx, res)]
        fresh = [row(f) for f in make_noise(name).factor_noise(ctx, res)]
        assert learnt != fresh


def _pseudorange_case(fn: FactorNoise, residual_m: float):
    """A PseudorangeFactor with noise ``fn`` at a receiver whose measured-minus-modelled
    residual (before the shift) is ``residual_m``; (factor, values, sigma, shift)."""
    x = np.array([-2.4e6, 5.38e6, 2.42e6])
    sat = x + 2.3e7 * np.array([0.3, 0.5, 0.81]) / np.linalg.norm([0.3, 0.5, 0.81])
    clock_s = 1.0e-4
    f0 = gtsam.PseudorangeFactor(X(0), B("G", 0), 0.0, sat, 0.0, gtsam.noiseModel.Unit.Create(1))
    v = gtsam.Values()
    v.insert(X(0), x)
    v.insert(B("G", 0), clock_s)
    modelled = f0.unwhitenedError(v)[0]  # error = modelled - measured, measured 0 here
    rho = modelled + residual_m
    return gtsam.PseudorangeFactor(X(0), B("G", 0), rho - fn.shift_m, sat, 0.0, fn.noise), v


def _sigma_of(fn: FactorNoise) -> float:
    """The sigma of the row's GTSAM model (shared objects: rounded to 1 mm or 1 cm)."""
    base = fn.noise.noise() if isinstance(fn.noise, gtsam.noiseModel.Robust) else fn.noise
    assert base.sigmas()[0] == pytest.approx(fn.sigma_m, rel=1e-2, abs=6e-3)
    return float(base.sigmas()[0])


def _our_cost(fn: FactorNoise, factor, values) -> float:
    """The cost our kernel gives the row: rho(u), u = (measured - shift - modelled) / sigma."""
    u = -factor.unwhitenedError(values)[0] / _sigma_of(fn)
    if fn.kernel.is_gaussian:
        return 0.5 * u * u
    return float(K.loss(fn.kernel.name, u, fn.kernel.c, fn.kernel.c2))


@pytest.mark.parametrize("name", VARIANTS)
def test_factor_jacobians_and_whitening_agree_with_our_kernel(name):
    """For every FactorNoise a variant gives (fresh and after learning): GTSAM's linearised
    pseudorange factor has the gradient of our kernel's cost (numerical differences over
    position and receiver clock), and GTSAM whitens the row as our kernel weighs it."""
    epochs = _epochs()
    nm = make_noise(name)
    _replay(nm, epochs[:30])
    ctx, res = epochs[-1]
    checked = 0
    for r in (None, res):
        for fn, e in zip(nm.factor_noise(ctx, r), res):
            factor, values = _pseudorange_case(fn, float(e))
            A, b = factor.linearize(values).jacobian()
            grad = -(A.T @ b)  # of 0.5 |A d - b|^2 at d = 0
            num = np.zeros(4)
            for i in range(4):
                for sgn in (1.0, -1.0):
                    v = gtsam.Values(values)
                    if i < 3:
                        step = 1e-3
                        dx = np.zeros(3)
                        dx[i] = sgn * step
                        v.update(X(0), values.atPoint3(X(0)) + dx)
                    else:
                        step = 1e-3 / C_MPS
                        v.update(B("G", 0), values.atDouble(B("G", 0)) + sgn * step)
                    num[i] += sgn * _our_cost(fn, factor, v) / (2 * step)
            np.testing.assert_allclose(grad, num, rtol=1e-4,
                                       atol=1e-6 * max(1.0, np.abs(num).max()))
            sigma = _sigma_of(fn)
            u = (float(e) - fn.shift_m) / sigma
            assert fn.noise.whiten(np.array([u * sigma]))[0] == pytest.approx(
                u * np.sqrt(fn.kernel.weight(np.array([u]))[0]), rel=1e-6, abs=1e-12)
            checked += 1
    assert checked == 2 * len(SV)


@pytest.fixture(scope="module")
def clean_drive():
    return make_scenario(seed=31, n_epochs=40, noise_m=1.0)


@pytest.mark.parametrize("name", VARIANTS)
def test_online_agrees_with_offline_on_a_clean_drive(clean_drive, name):
    """Without outliers every variant is close to least squares: online within 1.5 m of the
    batch solution on average, both near the truth."""
    sc = clean_drive
    loc = Localizer(make_noise(name), LocalizerSettings())
    on = add_errors(loc.run_online(sc["observations"], sc["odometry"], sc["wls"]),
                    sc["ground_truth"])
    off = add_errors(loc.run_batch(sc["observations"], sc["odometry"], sc["wls"]),
                     sc["ground_truth"])
    assert off["err2d_m"].mean() < 1.5 and on["err2d_m"].iloc[5:].mean() < 2.0
    gap = np.linalg.norm(on[["x_m", "y_m", "z_m"]].to_numpy() - off[["x_m", "y_m", "z_m"]]
                         .to_numpy(), axis=1)
    assert gap[5:].mean() < 1.5


# --------------------------------------------------------------------------- online solvers

@pytest.mark.parametrize("solver", registry.SOLVER_NAMES)
def test_online_solver_contract(clean_drive, solver):
    """Every epoch gets a finite state, a status, its CPU time and a delayed estimate; the
    solver is found by its registered name and keeps to the clean drive's truth."""
    sc = clean_drive
    assert callable(online_solver(solver))
    loc = Localizer(make_noise("gaussian"), LocalizerSettings(online_solver=solver))
    tr = loc.run_online(sc["observations"], sc["odometry"], sc["wls"])
    assert len(tr) == sc["observations"]["time_gps_s"].nunique()
    cols = ["x_m", "y_m", "z_m", "x_smoothed_m", "y_smoothed_m", "z_smoothed_m"]
    assert np.isfinite(tr[cols].to_numpy()).all() and set(tr["status"]) == {"ok"}
    assert loc.last_cpu_ms is not None and (loc.last_cpu_ms > 0).all()
    err = add_errors(tr, sc["ground_truth"])["err2d_m"].to_numpy()
    assert err.mean() < 1.5
    sm = add_errors(tr, sc["ground_truth"], ("x_smoothed_m", "y_smoothed_m", "z_smoothed_m"))
    assert sm["err2d_m"].mean() <= err.mean() + 0.1  # delayed: no worse than online
    with pytest.raises(ValueError, match="online_solver must be one of"):
        LocalizerSettings(online_solver=solver + "_x")


# --------------------------------------------------------------------------- strategies

def _obs_and_predictions():
    rng = np.random.default_rng(2)
    t = np.repeat([0.0, 1.0], len(SV))
    obs = pd.DataFrame({"time_gps_s": t, "sv_id": np.tile(SV, 2), "gnss": np.tile(
        [s[0] for s in SV], 2), "cn0_dbhz": rng.uniform(25, 45, len(t))})
    pred = pd.DataFrame({"time_gps_s": t, "sv_id": obs["sv_id"],
                         "p_nlos": rng.uniform(0, 1, len(t)),
                         "pr_error_pred_m": rng.uniform(0, 40, len(t)), "model_id": "m"})
    return obs, pred


HOOKS = {"exclude": ("exclude", False), "inflate": ("sigma_scale", 1.0),
         "correct": ("pr_correction_m", 0.0), "prior": (PRIOR_COLUMN, 0.5)}


@pytest.mark.parametrize("name", registry.STRATEGY_NAMES)
def test_strategy_contract(name):
    impl = strategy_of(name)
    assert isinstance(impl, Strategy) and impl.name == name
    obs, pred = _obs_and_predictions()
    before = obs.copy()
    out = apply_strategy(name, obs, pred, StrategySettings(min_sats=0))
    pd.testing.assert_frame_equal(obs, before)  # the input is left alone
    assert (out["sv_id"].to_numpy() == obs["sv_id"].to_numpy()).all()
    assert not out[MISSING_COLUMN].any()
    col, neutral = HOOKS[name]
    assert col in out and not (out[col] == neutral).all()  # the predictions act
    # rows without a prediction, policy 'base': the hook leaves them as the base variant
    none = apply_strategy(name, obs, pred.iloc[:0], StrategySettings(min_sats=0))
    assert none[MISSING_COLUMN].all() and (none[col] == neutral).all()
    # the noise model of the strategy over any base is a noise model
    for base in ("gaussian", "lcauchy_50", "mhgmm"):
        nm = make_strategy_noise(base, name)
        assert isinstance(nm, PseudorangeNoise)
        fns = nm.factor_noise(EpochContext.of(SV, SIGMA), np.linspace(-5, 60, len(SV)))
        assert len(fns) == len(SV) and all(f.sigma_m > 0 for f in fns)


def test_every_strategy_impl_is_registered_once():
    impls = [registry.STRATEGIES[n].ref for n in registry.STRATEGY_NAMES]
    assert len(set(impls)) == len(impls)
    with pytest.raises(ValueError, match="unknown strategy 'drop'; valid: exclude"):
        strategy_of("drop")
