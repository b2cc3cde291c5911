"""Failures that say what they are: only the solver's own numerical failures (a singular or
indefinite system: GTSAM's indeterminate-system and Cholesky exceptions, a linear-algebra
error of the window solver) become 'solve_failed' events; anything else -- a bug -- raises."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from _synth import make_scenario

from gnss_outliers.estimation import fixed_lag, window
from gnss_outliers.estimation.localizer import Localizer, LocalizerSettings
from gnss_outliers.estimation.mixtures import GaussianNoise
from gnss_outliers.estimation.problem import is_solver_failure


def _gtsam_indeterminate() -> RuntimeError:
    """The exception GTSAM raises for an indeterminate system (a range factor alone)."""
    g = gtsam.NonlinearFactorGraph()
    v = gtsam.Values()
    v.insert(1, np.zeros(3))
    v.insert(2, np.zeros(3))
    g.add(gtsam.PriorFactorPoint3(1, np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 1.0)))
    g.add(gtsam.RangeFactor3(1, 2, 5.0, gtsam.noiseModel.Isotropic.Sigma(1, 1.0)))
    try:
        gtsam.ISAM2().update(g, v)
    except RuntimeError as exc:
        return exc
    raise AssertionError("GTSAM solved an indeterminate system")


def test_only_numerical_failures_count_as_solver_failures():
    assert is_solver_failure(_gtsam_indeterminate())
    assert is_solver_failure(np.linalg.LinAlgError("not positive definite"))
    assert not is_solver_failure(RuntimeError("list index out of range"))
    assert not is_solver_failure(ValueError("sigma_m must be positive, got 0.0"))
    assert not is_solver_failure(KeyError("G01"))
    assert not is_solver_failure(NotImplementedError("Indeterminate linear system"))


class _BuggyNoise(GaussianNoise):
    """Gaussian until epoch ``at``, where factor_noise has a bug."""

    def __init__(self, at: int, exc: Exception):
        super().__init__()
        self.at, self.exc = at, exc

    def factor_noise(self, ctx, residual_m):
        if ctx.k == self.at:
            raise self.exc
        return super().factor_noise(ctx, residual_m)


@pytest.fixture(scope="module")
def scenario():
    return make_scenario(seed=21, n_epochs=40)


@pytest.mark.parametrize("mode", ["window", "fixed_lag", "batch"])
@pytest.mark.parametrize("exc", [ValueError("a bug"), KeyError("G07"),
                                 RuntimeError("a bug that is no numerical failure")])
def test_a_bug_in_a_solve_raises(scenario, mode, exc):
    loc = Localizer(_BuggyNoise(12, exc), LocalizerSettings(
        online_solver="window" if mode == "batch" else mode))
    run = loc.run_batch if mode == "batch" else loc.run_online
    with pytest.raises(type(exc)):
        run(scenario["observations"], scenario["odometry"], scenario["wls"])


def test_a_numerical_failure_of_the_window_is_an_event(scenario, monkeypatch):
    calls = {"n": 0}
    real = window.solve_block_tridiagonal

    def failing(*args):
        calls["n"] += 1
        if calls["n"] in (20, 21):
            raise np.linalg.LinAlgError("not positive definite")
        return real(*args)

    monkeypatch.setattr(window, "solve_block_tridiagonal", failing)
    loc = Localizer(GaussianNoise(), LocalizerSettings(online_solver="window"))
    tr = loc.run_online(scenario["observations"], scenario["odometry"], scenario["wls"])
    failed = [e for e in loc.events if e["event"] == "solve_failed"]
    assert len(failed) >= 1 and "not positive definite" in failed[0]["error"]
    assert (tr["status"] == "bridged").sum() == len(failed)
    assert np.isfinite(tr[["x_m", "y_m", "z_m"]].to_numpy()).all()


def test_a_numerical_failure_of_the_fixed_lag_smoother_is_an_event(scenario, monkeypatch):
    real_new = fixed_lag._Smoother.new
    message = str(_gtsam_indeterminate())
    state = {"updates": 0}

    class Failing:
        """A smoother whose 30th update fails as GTSAM's indeterminate system does."""

        def __init__(self, sm):
            self.sm = sm

        def update(self, *args):
            state["updates"] += 1
            if state["updates"] == 30:
                raise RuntimeError(message)
            return self.sm.update(*args)

        def __getattr__(self, name):
            return getattr(self.sm, name)

    monkeypatch.setattr(fixed_lag._Smoother, "new", lambda self: Failing(real_new(self)))
    loc = Localizer(GaussianNoise(), LocalizerSettings(online_solver="fixed_lag"))
    tr = loc.run_online(scenario["observations"], scenario["odometry"], scenario["wls"])
    failed = [e for e in loc.events if e["event"] == "solve_failed"]
    assert len(failed) == 1 and "Indeterminate linear system" in failed[0]["error"]
    assert (tr["status"] == "bridged").sum() == 1
    # the smoother restarted from the prediction and the run went on
    assert np.isfinite(tr[["x_m", "y_m", "z_m"]].to_numpy()).all()
