"""Localizer: accuracy on synthetic drives, outages, gross faults, zero weights, adaptivity."""

from __future__ import annotations

import types

import numpy as np
import pandas as pd
import pytest
from _synth import make_scenario

from gnss_outliers.estimation import graph as G
from gnss_outliers.estimation.evaluation import add_errors, summarize
from gnss_outliers.estimation.localizer import Localizer, LocalizerSettings
from gnss_outliers.estimation.noise_models import (EpochContext, FactorNoise, Kernel,
                                                   PseudorangeNoise)
from gnss_outliers.estimation.problem import LocalizationProblem
from gnss_outliers.estimation.variants import make_noise
from gnss_outliers.features.schemas import TRAJECTORY


class Gaussian(PseudorangeNoise):
    name = "gaussian"

    def factor_noise(self, ctx, residual_m):
        return [FactorNoise(float(s)) for s in ctx.sigma_m]


class Tukey(Gaussian):
    """Tukey with a tiny threshold from ``t_zero`` on: every weight of those epochs is 0."""

    name = "tukey_test"

    def __init__(self, k=4.6851):
        self.k = k

    def factor_noise(self, ctx, residual_m):
        return [FactorNoise(float(s), 0.0, Kernel("tukey", self.k)) for s in ctx.sigma_m]


class TwoHypotheses(Gaussian):
    """Adaptive: a pseudorange whose residual exceeds 20 m is explained by a +50 m bias."""

    name = "two_hyp"
    iterative = True

    def __init__(self):
        self.observed = 0

    def factor_noise(self, ctx, residual_m):
        out = []
        for i, s in enumerate(ctx.sigma_m):
            h = int(residual_m is not None and residual_m[i] > 20.0)
            out.append(FactorNoise(float(s), shift_m=50.0 * h, hypothesis=h))
        return out

    def observe(self, ctx, residual_m):
        assert np.isfinite(residual_m).all() and ctx.motion_delta_m >= 0
        self.observed += 1

    def reset(self):  # the localizer resets the model before every run
        self.observed = 0


def _check(tr, mode, n):
    TRAJECTORY.validate(tr)
    assert len(tr) == n and (tr["mode"] == mode).all()
    assert np.isfinite(tr[["x_m", "y_m", "z_m", "solve_ms"]].to_numpy()).all()


@pytest.mark.parametrize("use_odo", [False, True])
def test_gaussian_batch_and_online_accuracy(use_odo):
    sc = make_scenario(seed=5, n_epochs=100, jump_at=40)
    loc = Localizer(Gaussian(), LocalizerSettings(use_odometry=use_odo))
    od = sc["odometry"] if use_odo else None
    tb = loc.run_batch(sc["observations"], od, sc["wls"])
    to = loc.run_online(sc["observations"], od, sc["wls"])
    _check(tb, "batch", 100)
    _check(to, "online", 100)
    s = summarize(pd.concat([tb, to]), sc["ground_truth"],
                  {"first": (tb.time_gps_s.iloc[0], tb.time_gps_s.iloc[49])})
    assert s["overall"]["err2d_mean_m"] < 1.0
    assert s["overall"]["online_err2d_mean_m"] < 1.5
    assert s["overall"]["online_smoothed_err2d_mean_m"] < 1.0
    assert s["first"]["n_epochs"] == 50 and s["overall"]["diverged_epochs"] == 0


def test_outage_of_60_s_is_bridged():
    sc = make_scenario(seed=6, n_epochs=150)
    obs = sc["observations"].copy()
    t = obs["time_gps_s"] - obs["time_gps_s"].min()
    out = (t >= 40) & (t < 100)
    # 60 s with only 2 satellites (GPS) left, then a stretch with none usable at all.
    obs["exclude"] = out & ~obs["sv_id"].isin(["G01", "G02"])
    obs.loc[(t >= 70) & (t < 100), "exclude"] = True
    wls = sc["wls"].copy()
    tw = wls["time_gps_s"] - wls["time_gps_s"].min()
    wls.loc[(tw >= 40) & (tw < 100), "ok"] = False
    for od in (sc["odometry"], None):
        loc = Localizer(Gaussian(), LocalizerSettings())
        for run in (loc.run_batch, loc.run_online):
            tr = run(obs, od, wls)
            _check(tr, tr["mode"].iloc[0], 150)
            assert (tr["status"] == "bridged").sum() == 60
            assert any(e["event"] == "bridged" and e["count"] == 60 for e in loc.events)
            err = add_errors(tr, sc["ground_truth"])["err2d_m"].to_numpy()
            assert np.isfinite(err).all()
            if od is not None:  # odometry carries the position through the outage
                assert err.max() < 15.0


def test_10_km_fault_is_reported_and_survived():
    sc = make_scenario(seed=7, n_epochs=60)
    obs = sc["observations"].copy()
    t_bad = np.sort(obs["time_gps_s"].unique())[20:25]
    bad = obs["time_gps_s"].isin(t_bad) & (obs["sv_id"] == "C02")
    obs.loc[bad, "pseudorange_m"] += 1.0e4
    loc = Localizer(Gaussian(), LocalizerSettings())
    for run in (loc.run_batch, loc.run_online):
        tr = run(obs, sc["odometry"], sc["wls"])
        _check(tr, tr["mode"].iloc[0], 60)
        faults = [e for e in loc.events if e["event"] == "fault"]
        assert len(faults) == 5 and {e["sv_id"] for e in faults} == {"C02"}
        assert all(abs(e["residual_m"] - 1e4) < 100 for e in faults)
        assert add_errors(tr, sc["ground_truth"])["err2d_m"].max() < 3.0


def test_all_weights_zero_in_epochs_is_survived():
    sc = make_scenario(seed=8, n_epochs=60)
    obs = sc["observations"].copy()
    t = obs["time_gps_s"] - obs["time_gps_s"].min()
    obs.loc[(t >= 20) & (t < 25), "pseudorange_m"] += 400.0  # Tukey: every weight 0 there
    loc = Localizer(Tukey(), LocalizerSettings(warm_start_gaussian=False))
    for run in (loc.run_batch, loc.run_online):
        tr = run(obs, None, sc["wls"])
        _check(tr, tr["mode"].iloc[0], 60)
        err = add_errors(tr, sc["ground_truth"])["err2d_m"].to_numpy()
        assert np.isfinite(err).all() and err.max() < 10.0


def test_iterative_noise_alternates_and_observes():
    sc = make_scenario(seed=9, n_epochs=50)
    obs = sc["observations"].copy()
    bad = obs["sv_id"].isin(["G04"]) & (obs["time_gps_s"] > obs["time_gps_s"].min() + 10)
    obs.loc[bad, "pseudorange_m"] += 50.0
    noise = TwoHypotheses()
    loc = Localizer(noise, LocalizerSettings())
    tb = loc.run_batch(obs, sc["odometry"], sc["wls"])
    res = loc.last_residuals
    assert add_errors(tb, sc["ground_truth"])["err2d_m"].mean() < 1.0
    assert np.abs(res.loc[res["sv_id"] == "G04", "residual_m"].iloc[20:]).min() > 45
    to = loc.run_online(obs, sc["odometry"], sc["wls"])
    assert noise.observed == 50
    assert add_errors(to, sc["ground_truth"])["err2d_m"].iloc[15:].mean() < 1.5


def test_adjust_hook_excludes_a_satellite():
    sc = make_scenario(seed=10, n_epochs=30)

    def drop_g05(obs):
        out = obs.copy()
        out["exclude"] = out["sv_id"] == "G05"
        return out

    loc = Localizer(Gaussian(), LocalizerSettings(), adjust=drop_g05)
    tr = loc.run_batch(sc["observations"], None, sc["wls"])
    assert (tr["n_sats"] == 13).all()
    used = loc.last_residuals
    assert not used.loc[used["sv_id"] == "G05", "used"].any()


@pytest.fixture(scope="module")
def tst_real(tst_dir):
    """UrbanNav TST (GPS + BeiDou) cut to the ground truth's span: (obs, gt, wls)."""
    from gnss_outliers.features.preprocess import PreprocessSettings, preprocess_rinex
    from gnss_outliers.features.readers.rinex_nav import read_rinex_nav
    from gnss_outliers.features.readers.rinex_obs import read_rinex_obs
    from gnss_outliers.features.readers.urbannav_gt import read_urbannav_gt
    from gnss_outliers.features.wls import solve_wls

    gnss = ("G", "C")
    raw = read_rinex_obs(tst_dir / "COM3_190428_124409.obs", constellations=gnss)
    nav = read_rinex_nav([tst_dir / "hksc1180.19n", tst_dir / "hksc1180.19b"])
    obs = preprocess_rinex(raw, nav, PreprocessSettings(constellations=gnss))[0].frame()
    gt = read_urbannav_gt(tst_dir / "groundTruth_TST.csv")
    t0, t1 = gt["time_gps_s"].min(), gt["time_gps_s"].max()
    obs = obs[obs["time_gps_s"].between(t0 - 0.5, t1 + 0.5)]
    wls, obs = solve_wls(obs)
    return obs, gt, wls


@pytest.mark.real_data
def test_real_tst_cauchy_batch_and_online(tst_real):
    """Measured: batch 5.7 m, online 6.7 m mean 2-D (485 epochs); bounds with margin."""
    from gnss_outliers.estimation.variants import make_noise

    obs, gt, wls = tst_real
    loc = Localizer(make_noise("cauchy_95"), LocalizerSettings(use_odometry=False))
    tb = loc.run_batch(obs, None, wls)
    # The receiver resets its clock 12 times inside the ground truth's span.
    assert [e["count"] for e in loc.events if e["event"] == "clock_jumps"] == [12]
    to = loc.run_online(obs, None, wls)
    s = summarize(pd.concat([tb, to]), gt)["overall"]
    n = obs["time_gps_s"].nunique()
    assert n >= 480  # of the ground truth's 485 epochs
    for tr in (tb, to):
        _check(tr, tr["mode"].iloc[0], n)
        assert (tr["status"] != "diverged").all()
    assert s["availability"] == 1.0 and s["online_availability"] == 1.0
    assert s["n_scored"] >= n - 1 and s["online_n_scored"] >= n - 1  # an end epoch off GT
    assert s["err2d_mean_m"] < 8.0 and s["err2d_p95_m"] < 22.0
    assert s["online_err2d_mean_m"] < 9.5 and s["online_err2d_p95_m"] < 26.0
    assert s["online_smoothed_err2d_mean_m"] < 8.0


def test_innovation_gate_is_one_sided_and_keeps_min_sats():
    from gnss_outliers.estimation.problem import innovation_gate

    # A clock offset of 100 m common to all; +40 m (NLOS-like) is gated, -40 m is not.
    r = 100.0 + np.array([0.0, 1.0, -1.0, 0.5, 40.0, -40.0, 2.0])
    sig = np.full(7, 2.0)
    g = np.array(["G"] * 7)
    gated = innovation_gate(r, sig, g, 10.0, 3.0, 0.3, 4)
    np.testing.assert_array_equal(gated, [0, 0, 0, 0, 1, 0, 0])
    # Per constellation: a BeiDou clock 300 m off does not gate BeiDou.
    r2 = np.r_[r[:4], r[:4] + 300.0]
    gated2 = innovation_gate(r2, np.full(8, 2.0), np.array(["G"] * 4 + ["C"] * 4), 10.0, 3.0,
                             0.3, 4)
    assert not gated2.any()
    # Everything far above a low cluster of 2: the 4 lowest (30, 31) stay.
    r3 = np.array([0.0, 0.5, 30.0, 31.0, 32.0, 60.0])
    gated3 = innovation_gate(r3, np.full(6, 1.0), np.array(["G"] * 6), 5.0, 0.0, 0.0, 4)
    np.testing.assert_array_equal(gated3, [0, 0, 0, 0, 1, 1])


@pytest.mark.parametrize("mode", ["batch", "online"])
def test_innovation_gate_leaves_out_a_long_pseudorange(mode):
    sc = make_scenario(seed=11, n_epochs=40)
    obs = sc["observations"].copy()
    late = obs["time_gps_s"] >= np.sort(obs["time_gps_s"].unique())[20]
    obs.loc[late & (obs["sv_id"] == "G05"), "pseudorange_m"] += 80.0
    loc = Localizer(Gaussian(), LocalizerSettings(innovation_gate_m=10.0))
    tr = getattr(loc, f"run_{mode}")(obs, None, sc["wls"])
    assert (tr["n_sats"].to_numpy()[25:] == 13).all()
    off = Localizer(Gaussian(), LocalizerSettings(innovation_gate_m=None))
    tr_off = getattr(off, f"run_{mode}")(obs, None, sc["wls"])
    assert (tr_off["n_sats"].to_numpy()[25:] == 14).all()
    gt = sc["ground_truth"]
    e_on = add_errors(tr, gt)["err2d_m"].to_numpy()[25:].mean()
    e_off = add_errors(tr_off, gt)["err2d_m"].to_numpy()[25:].mean()
    assert e_on < 0.5 * e_off


class UngatedGaussian(Gaussian):
    """A model that learns per-satellite biases (``ungated``), Gaussian otherwise."""

    name = "ungated_test"
    ungated = True


@pytest.mark.parametrize("mode", ["batch", "online"])
def test_an_ungated_model_gets_only_its_own_looser_gate(mode):
    sc = make_scenario(seed=11, n_epochs=40)
    obs = sc["observations"].copy()
    late = obs["time_gps_s"] >= np.sort(obs["time_gps_s"].unique())[20]
    obs.loc[late & (obs["sv_id"] == "G05"), "pseudorange_m"] += 80.0  # gross: any gate
    obs.loc[late & (obs["sv_id"] == "G07"), "pseudorange_m"] += 25.0  # a bias worth learning

    def sats(model, **settings):
        loc = Localizer(model, LocalizerSettings(innovation_gate_m=10.0, **settings))
        return getattr(loc, f"run_{mode}")(obs, None, sc["wls"])["n_sats"].to_numpy()[25:]

    assert (sats(Gaussian()) == 12).all()                   # the 10-m gate takes both
    assert (sats(UngatedGaussian()) == 14).all()            # ungated: neither
    assert (sats(UngatedGaussian(), ungated_gate_m=30.0) == 13).all()   # the gross one only
    assert (sats(UngatedGaussian(), gate_adaptive=True) == 12).all()    # the common gate
    assert LocalizerSettings(innovation_gate_m=None, ungated_gate_m=30.0).gate_m(True) is None


class BiasLearner(UngatedGaussian):
    """An ungated model that has learned a +25 m bias for G07 (``learned_offset_m``)."""

    def learned_offset_m(self, ctx):
        return np.where(ctx.sv_ids == "G07", 25.0, 0.0)


@pytest.mark.parametrize("mode", ["batch", "online"])
def test_the_learned_gate_reads_residuals_less_the_learned_bias(mode):
    """``gate_learned``: the common gate on residuals less the learned biases, so the gross
    G05 goes and the learned G07 stays; a model that learned nothing is gated as any."""
    sc = make_scenario(seed=11, n_epochs=40)
    obs = sc["observations"].copy()
    late = obs["time_gps_s"] >= np.sort(obs["time_gps_s"].unique())[20]
    obs.loc[late & (obs["sv_id"] == "G05"), "pseudorange_m"] += 80.0
    obs.loc[late & (obs["sv_id"] == "G07"), "pseudorange_m"] += 25.0

    def sats(model, **settings):
        loc = Localizer(model, LocalizerSettings(innovation_gate_m=10.0, **settings))
        return getattr(loc, f"run_{mode}")(obs, None, sc["wls"])["n_sats"].to_numpy()[25:]

    assert (sats(BiasLearner(), gate_learned=True) == 13).all()
    assert (sats(UngatedGaussian(), gate_learned=True) == 12).all()
    assert (sats(BiasLearner()) == 14).all()                 # off: ungated as before
    # at the ungated models' own gate when one is set: 80 m less nothing is above 60 m
    assert (sats(UngatedGaussian(), gate_learned=True, ungated_gate_m=60.0) == 13).all()
    assert (sats(BiasLearner(), gate_learned=True, ungated_gate_m=90.0) == 14).all()


def test_a_windowed_mixture_learns_its_satellites_offsets():
    """``learned_offset_m`` of the per-satellite mixtures: the dominant component's mean of
    a satellite whose window holds a steady +6 m, about 0 for a clean one, 0 before a fit."""
    rng = np.random.default_rng(3)
    m = make_noise("mhgmm", tied=False)
    sv, g, sig = np.array(["G01", "G02"]), np.array(["G", "G"]), np.array([1.0, 1.0])
    assert (m.learned_offset_m(EpochContext(0, 0.0, sv, g, sig)) == 0.0).all()
    for k in range(40):
        ctx = EpochContext(k, float(k), sv, g, sig)
        m.observe(ctx, np.array([6.0, 0.0]) + 0.3 * rng.standard_normal(2))
    off = m.learned_offset_m(EpochContext(40, 40.0, sv, g, sig))
    assert abs(off[0] - 6.0) < 0.5 and abs(off[1]) < 0.5


def test_periodic_smoother_restart_keeps_the_solution():
    """Restarting the fixed-lag smoother every 20 epochs (from the prediction) bounds its
    cost over long drives; the estimate must stay as good as one smoother throughout."""
    sc = make_scenario(seed=11, n_epochs=120)
    errs = {}
    for every in (20, None):
        loc = Localizer(Gaussian(), LocalizerSettings(restart_every_epochs=every))
        tr = loc.run_online(sc["observations"], sc["odometry"], sc["wls"])
        _check(tr, "online", 120)
        errs[every] = add_errors(tr, sc["ground_truth"])["err2d_m"].mean()
    assert errs[20] < errs[None] + 0.3, errs


@pytest.mark.real_data
def test_lock_on_guard_recovers_a_redescending_kernel_online(tst_real):
    """On TST, Tukey 85 % online locks onto wrong solutions (every satellite rejected, the
    motion prior drifting) unless the guard re-solves such epochs Gaussian first. (The case
    it was built for on the generated drives, a restart after a stop in the wrong
    direction, is now prevented by the heading anchor: see the next test.)"""
    from gnss_outliers.estimation.variants import make_noise

    obs, gt, wls = tst_real
    errs = {}
    for frac in (0.5, None):
        # without Doppler: with it Tukey keeps the satellites on TST (3.91 m unguarded,
        # 3.76 m guarded), and the guard has little to do
        loc = Localizer(make_noise("tukey_85"),
                        LocalizerSettings(use_odometry=False, lock_on_fraction=frac,
                                          use_doppler=False))
        to = loc.run_online(obs, None, wls)
        errs[frac] = summarize(to, gt)["overall"]["online_err2d_mean_m"]
        if frac is not None:
            assert any(e["event"] == "lock_on_resolved" for e in loc.events)
    # measured 6.7, 11.0 m before online runs were causal; 6.4, 8.2 m since (a causal start
    # with its own clocks and drift loses the satellites less often)
    assert errs[0.5] < 7.5 and errs[None] > 1.2 * errs[0.5], errs


def test_restart_after_a_stop_keeps_the_direction_of_travel():
    """Generated suburban drive with stops: online, the first epochs after a stop used to
    start from a zero velocity, the distance factor then picked a direction and the heading
    factor held it, backwards half the time (36 m mean for Geman-McClure). The prediction
    along the last direction of travel, turned by the odometry's yaw since, keeps it."""
    from gnss_outliers.estimation.variants import make_noise
    from gnss_outliers.features.synthetic.drive import generate_drive, settings_for
    from gnss_outliers.features.wls import solve_wls

    drive = generate_drive(settings_for("synthetic_suburban", duration_s=600, rate_hz=1, seed=2))
    assert (drive.odometry["v_fwd_mps"].abs() < 0.2).any()  # the drive has stops
    wls, obs = solve_wls(drive.observations)
    loc = Localizer(make_noise("gm_90"), LocalizerSettings())
    tr = add_errors(loc.run_online(obs, drive.odometry, wls), drive.ground_truth)
    assert tr["err2d_m"].mean() < 2.5 and tr["err2d_m"].max() < 15.0


def test_heading_anchor_prediction():
    frame = G.local_frame(np.array([-2.42e6, 5.38e6, 2.40e6]))
    od = G.OdometryAtEpochs(speed=np.array([5.0, 0.0, 4.0]), dist=np.zeros(3),
                            heading=np.array([0.0, 0.1, np.pi / 2]), var_speed=np.ones(3),
                            var_yaw_rate=np.ones(3), valid=np.ones(3, bool))
    on = G.OdometryNoise()
    v_east = frame[:2].T @ np.array([5.0, 0.0])
    anchor = G.update_heading_anchor(None, od, 0, v_east, frame, on)
    np.testing.assert_allclose(anchor.direction_en, [1.0, 0.0], atol=1e-12)
    # stopped at epoch 1: zero velocity predicted, the anchor kept
    assert np.allclose(G.predicted_velocity(v_east, anchor, od, 1, frame, on), 0.0)
    assert G.update_heading_anchor(anchor, od, 1, np.zeros(3), frame, on) is anchor
    # moving again after a 90 deg left turn: 4 m/s north
    v2 = G.predicted_velocity(np.zeros(3), anchor, od, 2, frame, on)
    np.testing.assert_allclose(frame[:2] @ v2, [0.0, 4.0], atol=1e-9)
    # without odometry the previous velocity stands
    assert G.predicted_velocity(v_east, anchor, None, 2, frame, on) is v_east


def test_a_failed_solve_is_an_event_and_a_bug_is_raised():
    p = types.SimpleNamespace(events=[])
    LocalizationProblem.record_solve_failure(p, 12.5, RuntimeError("Indeterminant linear system"))
    assert p.events == [{"event": "solve_failed", "time_gps_s": 12.5,
                         "error": "Indeterminant linear system"}]
    with pytest.raises(TypeError):
        LocalizationProblem.record_solve_failure(p, 13.0, TypeError("a bug"))
    assert len(p.events) == 1


def test_an_epoch_without_redundancy_is_solved_gaussian():
    """Position and one clock per constellation are the unknowns of an epoch: with fewer
    than ``robust_min_redundancy`` pseudoranges beyond them a robust kernel cannot tell an
    outlier and is not used (the epoch is Gaussian); with more, the variant's kernel is."""
    from gnss_outliers.estimation.variants import make_noise

    sc = make_scenario(seed=12, n_epochs=20)
    obs = sc["observations"].copy()
    t = obs["time_gps_s"] - obs["time_gps_s"].min()
    few = (t >= 10) & ~obs["sv_id"].isin(["G01", "G02", "G03", "G04", "C01", "C02"])
    obs["exclude"] = few  # 6 pseudoranges, 5 unknowns: redundancy 1
    for floor, robust_at_10 in ((2, False), (1, True), (None, True)):
        loc = Localizer(make_noise("lcauchy_50"), LocalizerSettings(robust_min_redundancy=floor))
        p = loc.problem(obs, None, sc["wls"])
        e5 = p.epoch(5, p.wls_state(5), False, p.noise)
        e10 = p.epoch(10, p.wls_state(10), False, p.noise)
        assert p.redundancy(10, e10.mask) == 1 and p.redundancy(5, e5.mask) == 14 - 5
        assert e5.noise.name == "lcauchy_50"
        assert (e10.noise.name == "lcauchy_50") == robust_at_10
