"""Closed-loop strategies: hand-worked hook values and their effect on a synthetic drive with
planted NLOS (an oracle predictor that knows the truth)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from gnss_outliers.estimation.evaluation import summarize
from gnss_outliers.estimation.kernels import tuning_constant
from gnss_outliers.estimation.localizer import Localizer, LocalizerSettings
from gnss_outliers.estimation.mpma import mpma_mean
from gnss_outliers.estimation.noise_models import EpochContext
from gnss_outliers.estimation.sigma import pseudorange_sigma
from gnss_outliers.estimation.strategies import (PRIOR_COLUMN, PriorNoise, StrategySettings,
                                                 _epoch_rank, apply_strategy,
                                                 make_strategy_noise)
from gnss_outliers.estimation.variants import make_noise
from gnss_outliers.features.errors import MissingDataError
from gnss_outliers.features.synthetic.drive import generate_drive, settings_for
from gnss_outliers.features.wls import solve_wls


def _obs(times, svs, cn0=40.0):
    n = len(times)
    return pd.DataFrame({"time_gps_s": np.asarray(times, float), "sv_id": svs,
                         "gnss": [s[0] for s in svs], "cn0_dbhz": np.full(n, cn0)})


def _pred(obs, p, e):
    return pd.DataFrame({"time_gps_s": obs["time_gps_s"], "sv_id": obs["sv_id"],
                         "p_nlos": p, "pr_error_pred_m": e, "model_id": "m"})


def test_epoch_rank_orders_within_each_epoch():
    t = np.array([0, 0, 0, 1, 1])
    p = np.array([0.9, 0.1, 0.5, 0.3, 0.2])
    assert _epoch_rank(t, p).tolist() == [3, 1, 2, 2, 1]


def test_exclude_drops_above_threshold_but_keeps_min_sats():
    svs = [f"G{i:02d}" for i in range(1, 8)]
    obs = _obs([0.0] * 7, svs)
    p = np.array([0.9, 0.8, 0.7, 0.1, 0.2, 0.3, 0.95])
    out = apply_strategy("exclude", obs, _pred(obs, p, np.zeros(7)),
                         StrategySettings(threshold=0.5, min_sats=5))
    # 3 below the threshold; the 2 lowest of the rest (0.7, 0.8) are kept to reach 5
    assert out["exclude"].tolist() == [True, False, False, False, False, False, True]
    # the model's own threshold is used when the settings give none
    out = apply_strategy("exclude", obs, _pred(obs, p, np.zeros(7)),
                         StrategySettings(min_sats=1), model_threshold=0.75)
    assert out["exclude"].tolist() == [True, True, False, False, False, False, True]


def test_inflate_adds_expected_nlos_variance():
    obs = _obs([0.0, 0.0], ["G01", "G02"], cn0=35.0)
    sigma = pseudorange_sigma(obs)
    out = apply_strategy("inflate", obs, _pred(obs, [0.5, 0.0], [20.0, 50.0]))
    new_sigma = pseudorange_sigma(out)
    assert new_sigma[0] ** 2 == pytest.approx(sigma[0] ** 2 + 0.5 * 400.0)
    assert new_sigma[1] == pytest.approx(sigma[1])  # p = 0: untouched


def test_correct_subtracts_weighted_error_and_missing_predictions_are_neutral():
    obs = _obs([0.0, 0.0, 1.0], ["G01", "G02", "G01"])
    pred = _pred(obs.iloc[:2], [0.8, 0.2], [30.0, -10.0])
    out = apply_strategy("correct", obs, pred)
    assert out["pr_correction_m"].tolist() == pytest.approx([24.0, -2.0, 0.0])
    out = apply_strategy("correct", obs, pred, StrategySettings(correct_weighted=False))
    assert out["pr_correction_m"].tolist() == pytest.approx([30.0, -10.0, 0.0])


def test_prior_rule_reduces_to_mhgmm_threshold_at_one_half():
    noise = PriorNoise(make_noise("gaussian"), floor=1e-6)
    sigma = np.array([1.0, 1.0])
    # m^2 = 1.2 < 2 ln 2 = 1.386: inlier at p = 0.5; m^2 = 1.5: outlier
    res = np.array([math.sqrt(1.2), math.sqrt(1.5)])
    noise.set_priors([0.0, 0.0, 1.0, 1.0], ["G01", "G02"] * 2, [0.5, 0.5, 0.1, 0.1])
    ctx = EpochContext.of(["G01", "G02"], sigma, time_gps_s=0.0)
    assert [f.hypothesis for f in noise.factor_noise(ctx, res)] == [1, 0]
    # a low NLOS prior widens the inlier gate: m^2 < -2 ln 0.1 = 4.6
    ctx = EpochContext.of(["G01", "G02"], sigma, time_gps_s=1.0)
    res = np.array([2.1, 2.2])  # m^2 = 4.41 and 4.84
    assert [f.hypothesis for f in noise.factor_noise(ctx, res)] == [1, 0]
    # the outlier hypothesis of a gaussian base is Cauchy at 95 % efficiency on the a-priori
    # sigma (GTSAM's Robust.loss takes the squared whitened distance)
    out = noise.factor_noise(EpochContext.of(["G01"], [2.0]), np.array([50.0]))[0]
    c = tuning_constant("cauchy", 95)
    assert out.hypothesis == 0
    assert out.noise.loss(100.0) == pytest.approx(c * c / 2 * math.log(1 + 100 / (c * c)))


def test_prior_over_mpma_tests_the_shifted_mean_and_weighs_the_fixed_point():
    """Over ``mhgmm_mpma`` the prior strategy's inlier is the base's dominant component at
    the MAP shift's fixed point, N(mu_k, 1/Lambda_k + S) (mpma.py), tested at the shifted
    mean, as the bare variant does."""
    base = make_noise("mhgmm_mpma", tied=False, sigma_floor=0.0)
    rng = np.random.default_rng(7)
    for _ in range(30):
        r = rng.normal(25.0, 5.0) if rng.random() < 0.3 else rng.normal(1.0, 1.0)
        base.observe(EpochContext.of(["G01"], [3.0], motion_delta_m=6.0), np.array([r]))
    noise = PriorNoise(base, floor=1e-6)
    noise.set_priors([0.0], ["G01"], [0.5])
    g = base.mixture("G01")
    mu, lam = g.means[g.dominant], g.precisions[g.dominant]
    s = 6.0 ** 2 / 9
    eps = mu + 2.0 / math.sqrt(lam)
    f = noise.factor_noise(EpochContext.of(["G01"], [3.0], time_gps_s=0.0, motion_delta_m=6.0),
                           np.array([eps]))[0]
    paper = lam * (eps - mpma_mean(eps, mu, lam, 6.0)) ** 2
    assert paper < 2 * math.log(2) and f.hypothesis == 1
    assert f.shift_m == pytest.approx(mu) and f.sigma_m == pytest.approx(math.sqrt(1 / lam + s))


def test_prior_reads_its_epoch_from_the_context():
    noise = PriorNoise(make_noise("cauchy_95"), floor=1e-6)
    noise.set_priors(np.array([10.0, 10.0, 11.0]), ["G01", "G02", "G01"],
                     np.array([0.9, 0.1, 0.1]))
    at = lambda t: EpochContext.of(["G01", "G02"], np.ones(2), time_gps_s=t)  # noqa: E731
    assert noise.priors(at(10.0)).tolist() == pytest.approx([0.9, 0.1])
    assert noise.priors(at(11.0)).tolist() == pytest.approx([0.1, 0.5])
    assert noise.priors(at(12.0)).tolist() == [0.5, 0.5]   # no prediction for that epoch
    # the prior moves the choice: a 1-sigma residual is an outlier at p = 0.9 (m^2 = 1 >
    # -2 ln 0.9), an inlier at p = 0.1, and an inlier for both without predictions
    assert [f.hypothesis for f in noise.factor_noise(at(10.0), np.ones(2))] == [0, 1]
    assert [f.hypothesis for f in noise.factor_noise(at(12.0), np.ones(2))] == [1, 1]


@pytest.mark.parametrize("base", ["gaussian", "huber_90", "gmm", "mhgmm_mpma"])
@pytest.mark.parametrize("strategy", [None, "exclude", "inflate", "correct", "prior"])
def test_every_strategy_builds_on_every_base(base, strategy):
    noise = make_strategy_noise(base, strategy)
    fns = noise.factor_noise(EpochContext.of(["G01", "C02"], [2.0, 3.0]), np.array([0.5, 40.0]))
    assert len(fns) == 2 and all(f.noise is not None for f in fns)


# --------------------------------------------------------------------------- on a drive

@pytest.fixture(scope="module")
def drive():
    d = generate_drive(settings_for("synthetic_dense", duration_s=90, seed=5))
    wls, obs = solve_wls(d.observations)
    oracle = pd.DataFrame({"time_gps_s": obs["time_gps_s"], "sv_id": obs["sv_id"],
                           "p_nlos": obs["true_nlos"].astype(float),
                           "pr_error_pred_m": obs["true_pr_error_m"], "model_id": "oracle"})
    return d, wls, obs, oracle


def _err(drive, base, strategy, predictions, online=False):
    d, wls, obs, _ = drive
    noise = make_strategy_noise(base, strategy)
    adjust = None
    if strategy:
        adjust = lambda o: apply_strategy(strategy, o, predictions)  # noqa: E731
        if strategy == "prior":
            po = apply_strategy("prior", obs, predictions)
            noise.set_priors(po["time_gps_s"].to_numpy(), po["sv_id"].to_numpy(),
                             po[PRIOR_COLUMN].to_numpy())
    loc = Localizer(noise, LocalizerSettings(), adjust=adjust)
    tr = loc.run_online(obs, d.odometry, wls) if online else loc.run_batch(obs, d.odometry, wls)
    s = summarize(tr, d.ground_truth)["overall"]
    return s["online_err2d_mean_m" if online else "err2d_mean_m"]


def test_drive_has_planted_nlos(drive):
    _, _, obs, _ = drive
    big = np.abs(obs["true_pr_error_m"]) > 10
    assert obs["true_nlos"].mean() > 0.2 and big.mean() > 0.1


@pytest.mark.parametrize("strategy", ["exclude", "inflate", "correct"])
def test_oracle_strategy_lowers_gaussian_error(drive, strategy):
    base = _err(drive, "gaussian", None, None)
    with_pred = _err(drive, "gaussian", strategy, drive[3])
    assert with_pred < 0.7 * base, (strategy, with_pred, base)


def test_wrong_correction_direction_hurts(drive):
    _, _, _, oracle = drive
    flipped = oracle.assign(pr_error_pred_m=-oracle["pr_error_pred_m"])
    good = _err(drive, "cauchy_95", "correct", oracle)
    bad = _err(drive, "cauchy_95", "correct", flipped)
    assert good < bad


def test_oracle_prior_beats_uninformed_prior_online(drive):
    _, _, _, oracle = drive
    flat = oracle.assign(p_nlos=0.5)
    informed = _err(drive, "cauchy_95", "prior", oracle, online=True)
    uninformed = _err(drive, "cauchy_95", "prior", flat, online=True)
    assert informed < uninformed


# --------------------------------------------------------------------------- missing rows

def _half_predicted():
    svs = [f"G{i:02d}" for i in range(1, 9)]
    obs = _obs([0.0] * 8, svs)
    pred = _pred(obs.iloc[:4], [0.9, 0.9, 0.9, 0.9], [30.0] * 4)
    return obs, pred


@pytest.mark.parametrize("strategy", ["exclude", "inflate", "correct", "prior"])
def test_missing_predictions_follow_the_policy(strategy):
    obs, pred = _half_predicted()
    missing = np.array([False] * 4 + [True] * 4)
    base = apply_strategy(strategy, obs, pred, StrategySettings(min_sats=0))
    assert base["prediction_missing"].tolist() == missing.tolist()
    # 'base' (default): the rows without a prediction are left as the base variant has them
    if strategy == "exclude":
        assert not base["exclude"][missing].any() and base["exclude"][~missing].all()
    elif strategy == "inflate":
        assert (base["sigma_scale"][missing] == 1.0).all()
        assert (base["sigma_scale"][~missing] > 1.0).all()
    elif strategy == "correct":
        assert (base["pr_correction_m"][missing] == 0.0).all()
    else:
        assert base[PRIOR_COLUMN][missing].tolist() == [0.5] * 4
    # 'los': taken as line of sight (the prior says so, clipped at its floor)
    los = apply_strategy(strategy, obs, pred, StrategySettings(min_sats=0, missing="los"))
    if strategy == "prior":
        assert los[PRIOR_COLUMN][missing].tolist() == pytest.approx([0.05] * 4)
    # 'exclude': left out, whatever the strategy
    ex = apply_strategy(strategy, obs, pred, StrategySettings(min_sats=0, missing="exclude"))
    assert ex["exclude"][missing].all()
    # 'error': refused, naming the count and the first row
    with pytest.raises(MissingDataError, match="4 of 8 pseudoranges have no prediction "
                                               r"\(the first: G05"):
        apply_strategy(strategy, obs, pred, StrategySettings(missing="error"))


def test_strategy_settings_refuse_unknown_fields_and_policies():
    assert StrategySettings.from_dict({"threshold": 0.6, "missing": "exclude"}) == \
        StrategySettings(threshold=0.6, missing="exclude")
    with pytest.raises(ValueError, match=r"unknown strategy setting\(s\) \['treshold'\]"):
        StrategySettings.from_dict({"treshold": 0.6})
    with pytest.raises(ValueError, match="missing must be one of base, los, exclude, error"):
        StrategySettings(missing="guess")
    with pytest.raises(ValueError, match="threshold must lie in"):
        StrategySettings(threshold=1.5)
