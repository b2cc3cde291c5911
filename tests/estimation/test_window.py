"""Sliding-window online solver: accuracy, agreement with a batch solve of the window,
outages, faults, adaptive models, and the real Berlin drive."""

from __future__ import annotations

import numpy as np
import pytest
from _synth import make_scenario
from test_localizer import Gaussian, Tukey, TwoHypotheses, _check

from gnss_outliers.estimation.evaluation import add_errors, summarize
from gnss_outliers.estimation.localizer import Localizer, LocalizerSettings


def _window(**kw) -> LocalizerSettings:
    return LocalizerSettings(**{"online_solver": "window", **kw})


@pytest.mark.parametrize("use_odo", [False, True])
def test_gaussian_window_accuracy(use_odo):
    sc = make_scenario(seed=5, n_epochs=100, jump_at=40)
    od = sc["odometry"] if use_odo else None
    loc = Localizer(Gaussian(), _window(use_odometry=use_odo, window_s=20.0))
    to = loc.run_online(sc["observations"], od, sc["wls"])
    _check(to, "online", 100)
    s = summarize(to, sc["ground_truth"])["overall"]
    assert s["online_err2d_mean_m"] < 1.5
    assert s["online_smoothed_err2d_mean_m"] < 1.0
    assert s["online_diverged_epochs"] == 0 and loc.last_cpu_ms.shape == (100,)


def test_last_window_estimate_matches_the_batch_solution():
    """Dropped epochs leave a marginal prior, so (Gaussian, converged) the online estimate of
    the last epoch is the batch solution of all observations up to it, not of the window's."""
    sc = make_scenario(seed=12, n_epochs=80)
    obs, od, wls = sc["observations"], sc["odometry"], sc["wls"]
    settings = _window(window_s=15.0, window_iterations=4, innovation_gate_m=None)
    to = Localizer(Gaussian(), settings).run_online(obs, od, wls)
    tb = Localizer(Gaussian(), LocalizerSettings(innovation_gate_m=None)).run_batch(obs, od, wls)
    t_end = obs["time_gps_s"].max()
    tw = Localizer(Gaussian(), LocalizerSettings(innovation_gate_m=None)).run_batch(
        obs[obs["time_gps_s"] >= t_end - 15.0], od, wls)
    xyz = ["x_m", "y_m", "z_m"]
    last = to[xyz].to_numpy()[-1]
    # (the batch's LM stops at its relative tolerance, a few cm short of the optimum)
    assert np.linalg.norm(last - tb[xyz].to_numpy()[-1]) < 0.06
    assert np.linalg.norm(last - tw[xyz].to_numpy()[-1]) > 0.2


def test_window_bridges_an_outage_and_survives_faults():
    sc = make_scenario(seed=6, n_epochs=150)
    obs = sc["observations"].copy()
    t = obs["time_gps_s"] - obs["time_gps_s"].min()
    obs["exclude"] = ((t >= 40) & (t < 100)) & ~obs["sv_id"].isin(["G01", "G02"])
    obs.loc[(t >= 70) & (t < 100), "exclude"] = True
    obs.loc[(t >= 120) & (t < 125) & (obs["sv_id"] == "C02"), "pseudorange_m"] += 1.0e4
    wls = sc["wls"].copy()
    tw = wls["time_gps_s"] - wls["time_gps_s"].min()
    wls.loc[(tw >= 40) & (tw < 100), "ok"] = False
    loc = Localizer(Gaussian(), _window())
    tr = loc.run_online(obs, sc["odometry"], wls)
    _check(tr, "online", 150)
    assert (tr["status"] == "bridged").sum() == 60
    assert len([e for e in loc.events if e["event"] == "fault"]) == 5
    assert add_errors(tr, sc["ground_truth"])["err2d_m"].max() < 15.0


def test_window_survives_epochs_with_every_weight_zero():
    sc = make_scenario(seed=8, n_epochs=60)
    obs = sc["observations"].copy()
    t = obs["time_gps_s"] - obs["time_gps_s"].min()
    obs.loc[(t >= 20) & (t < 25), "pseudorange_m"] += 400.0
    tr = Localizer(Tukey(), _window()).run_online(obs, None, sc["wls"])
    _check(tr, "online", 60)
    assert add_errors(tr, sc["ground_truth"])["err2d_m"].max() < 10.0


def test_window_with_an_adaptive_model_observes_every_epoch():
    sc = make_scenario(seed=9, n_epochs=50)
    obs = sc["observations"].copy()
    bad = obs["sv_id"].isin(["G04"]) & (obs["time_gps_s"] > obs["time_gps_s"].min() + 10)
    obs.loc[bad, "pseudorange_m"] += 50.0
    noise = TwoHypotheses()
    to = Localizer(noise, _window()).run_online(obs, sc["odometry"], sc["wls"])
    assert noise.observed == 50
    assert add_errors(to, sc["ground_truth"])["err2d_m"].iloc[15:].mean() < 1.5


def test_unknown_online_solver_is_refused():
    with pytest.raises(ValueError, match="online_solver"):
        LocalizerSettings(online_solver="kalman")
    with pytest.raises(ValueError, match="window_s"):
        LocalizerSettings(online_solver="window", window_s=0.0)


def test_berlin_window_keeps_an_aggressive_kernel_locked(berlin_dir):
    """First 100 s of smartLoc Berlin, one-sided Cauchy 50 %: the fixed-lag smoother loses
    the satellites to the kernel under NLOS (about 31 m), the re-solved window does not
    (about 10 m)."""
    from gnss_outliers.estimation.variants import make_noise
    from gnss_outliers.features.readers.librsf import read_librsf_gt, read_librsf_input
    from gnss_outliers.features.wls import solve_wls

    t0 = 1900 * 604800 + 126641.7  # libRSF t = 0 (configs/datasets.yaml)
    folder = berlin_dir / "librsf"
    obs, odo = read_librsf_input(folder / "Berlin_Potsdamer_Platz_Input.txt", t0)
    gt = read_librsf_gt(folder / "Berlin_Potsdamer_Platz_GT.txt", t0)
    g0 = gt["time_gps_s"].min()
    obs = obs[obs["time_gps_s"].between(g0, g0 + 100.0)]
    wls, obs = solve_wls(obs)
    err = {}
    for solver in ("fixed_lag", "window"):
        loc = Localizer(make_noise("lcauchy_50"), LocalizerSettings(online_solver=solver))
        tr = loc.run_online(obs, odo, wls)
        err[solver] = summarize(tr, gt)["overall"]["online_err2d_mean_m"]
    assert err["window"] < 12.0
    assert err["window"] < 0.6 * err["fixed_lag"]
