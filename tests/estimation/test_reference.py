"""Reference solution: clocks from GT priors, planted errors recovered in pr_error_m."""

from __future__ import annotations

import numpy as np
import pytest
from _synth import make_scenario

from gnss_outliers.estimation.reference import (ReferenceSettings, pseudorange_error,
                                                solve_reference)
from gnss_outliers.features.schemas import REFERENCE


def _planted(seed=1):
    sc = make_scenario(seed=seed, n_epochs=90, noise_m=0.5, jump_at=50)
    obs = sc["observations"].copy()
    t30 = np.sort(obs["time_gps_s"].unique())[30]
    row = obs.index[(obs["sv_id"] == "G03") & (obs["time_gps_s"] == t30)][0]
    obs.loc[row, "pseudorange_m"] += 50.0
    truth = obs["true_pr_error_m"].to_numpy().copy()
    truth[obs.index.get_loc(row)] += 50.0
    return sc, obs, obs.index.get_loc(row), truth


@pytest.mark.parametrize("solver", ["batch", "incremental"])
def test_planted_error_recovered(solver):
    sc, obs, i, truth = _planted()
    ref, info = solve_reference(obs, sc["ground_truth"], sc["odometry"], sc["wls"],
                                ReferenceSettings(solver=solver))
    REFERENCE.validate(ref)
    assert info["mode"] == "ground_truth_priors" and info["clock_jumps"] == 1
    err = pseudorange_error(obs, ref)
    assert abs(err[i] - truth[i]) < 0.5
    assert np.all(np.isfinite(err))
    assert np.abs(err - truth).max() < 1.0
    np.testing.assert_allclose(ref["clock_G_m"], sc["clock_m"], atol=0.6)
    np.testing.assert_allclose(ref["clock_C_m"] - ref["clock_G_m"], -5.0, atol=0.6)


def test_without_ground_truth_uses_multi_sensor_fgo():
    sc, obs, i, truth = _planted(seed=2)
    ref, info = solve_reference(obs, None, sc["odometry"], sc["wls"])
    assert info["mode"] == "multi_sensor_fgo" and (ref["mode"] == "multi_sensor_fgo").all()
    err = pseudorange_error(obs, ref)
    assert abs(err[i] - truth[i]) < 2.0


def test_epochs_outside_ground_truth_are_nan():
    sc, obs, i, truth = _planted(seed=4)
    gt = sc["ground_truth"].iloc[10:60]
    ref, info = solve_reference(obs, gt, None, sc["wls"])
    assert len(ref) == 50 and info["epochs_without_gt"] == 40
    err = pseudorange_error(obs, ref)
    inside = obs["time_gps_s"].between(gt["time_gps_s"].min(), gt["time_gps_s"].max()).to_numpy()
    assert np.isfinite(err[inside]).all() and np.isnan(err[~inside]).all()


def test_lower_cauchy_reference_recovers_planted_error():
    sc, obs, i, truth = _planted(seed=3)
    ref, _ = solve_reference(obs, sc["ground_truth"], None, sc["wls"],
                             ReferenceSettings(kernel="lower_cauchy", kernel_k=0.5))
    err = pseudorange_error(obs, ref)
    assert abs(err[i] - truth[i]) < 0.5 and np.abs(err - truth).max() < 1.0
