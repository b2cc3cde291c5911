"""Robust GNSS localizer: one noise-model variant, solved in batch or online.

The graph is the one of ``graph.py``; the pseudorange noise comes from a ``PseudorangeNoise``
variant (``variants.make_noise``). ``LocalizationProblem`` (``problem.py``) holds what every
solver shares -- the epochs, the WLS start, the clocks, the odometry and the epoch step --
and the solvers own the order of the steps: ``batch.py`` (Gauss-Newton with scaled columns
over the whole sequence, ``scaled_gauss_newton.py``) and the online solvers of
``registry.ONLINE_SOLVERS`` (``window.py``: the sliding window re-solved at every epoch;
``fixed_lag.py``: GTSAM's fixed-lag smoother), chosen by ``LocalizerSettings.online_solver``.

Per-satellite overrides for closed-loop strategies are read from optional observation columns:
``exclude`` (bool: leave the row out), ``sigma_scale`` (multiplies the a-priori sigma) and
``pr_correction_m`` (subtracted from the pseudorange). An ``adjust`` callable, when given, maps
the observations DataFrame to one with those columns (applied once before the run).

Every epoch gets a state. An epoch with fewer than ``min_sats`` usable satellites is bridged by
the motion prior (status 'bridged'); a solve that fails (e.g. a kernel that zeroes every weight
of an epoch) is caught and the epoch bridged; an estimate that jumps beyond
``divergence_step_m`` from the prediction, strays beyond ``divergence_wls_m`` from a valid WLS
fix, or is not finite is reported as diverged and the solver restarts from WLS (status
'reinitialised'). Pseudoranges whose residual at the initial guess exceeds ``gross_error_m``
are left out and reported as faults.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import pandas as pd

from .batch import run_batch
from .noise_models import PseudorangeNoise
from .problem import LocalizationProblem, OnlineRecord
from .registry import ONLINE_SOLVERS, load
from .settings import LocalizerSettings


def online_solver(name: str) -> Callable[[LocalizationProblem, OnlineRecord], None]:
    """The ``run(problem, record)`` of the online solver ``name`` (``registry.ONLINE_SOLVERS``,
    a name ``LocalizerSettings`` has validated)."""
    return load(ONLINE_SOLVERS[name].ref)


class Localizer:
    """GNSS (+ odometry) factor-graph localizer for one noise-model variant.

    After a run: ``events`` (faults, divergences, bridged epochs, ...), ``last_residuals``
    (residuals at the solution, one row per observation), ``last_states`` (batch: position,
    velocity and clocks per epoch), ``last_cpu_ms`` (online: CPU ms of each epoch in this
    thread, free of other processes' load)."""

    def __init__(self, noise: PseudorangeNoise, settings: LocalizerSettings | None = None,
                 adjust: Callable[[pd.DataFrame], pd.DataFrame] | None = None):
        self.noise = noise
        self.settings = settings or LocalizerSettings()
        self.adjust = adjust
        self.events: list[dict] = []
        self.last_residuals: pd.DataFrame | None = None
        self.last_states: pd.DataFrame | None = None
        self.last_cpu_ms: np.ndarray | None = None

    def problem(self, observations: pd.DataFrame, odometry: pd.DataFrame | None,
                wls: pd.DataFrame, causal: bool = True) -> LocalizationProblem:
        """The problem of a run (the noise model reset: every run learns from scratch);
        ``causal`` for an online run (``LocalizationProblem.build``)."""
        self.noise.reset()
        p = LocalizationProblem.build(observations, odometry, wls, self.noise, self.settings,
                                      self.adjust, causal)
        self.events = p.events
        return p

    def run_batch(self, observations: pd.DataFrame, odometry: pd.DataFrame | None,
                  wls: pd.DataFrame) -> pd.DataFrame:
        """Smooth a whole sequence at once (LM); returns a TRAJECTORY table, mode 'batch'."""
        p = self.problem(observations, odometry, wls, causal=False)
        table, self.last_residuals, self.last_states = run_batch(p)
        return table

    def run_online(self, observations: pd.DataFrame, odometry: pd.DataFrame | None,
                   wls: pd.DataFrame) -> pd.DataFrame:
        """Epoch by epoch with ``settings.online_solver``. Rows (mode 'online') hold the
        estimate available at each epoch; columns ``x_smoothed_m, y_smoothed_m,
        z_smoothed_m`` the estimate of that epoch when it left the solver's window."""
        p = self.problem(observations, odometry, wls)
        rec = OnlineRecord(p)
        self.last_cpu_ms = rec.cpu_ms
        online_solver(self.settings.online_solver)(p, rec)
        out = rec.table()
        self.last_residuals = rec.residuals
        return out


__all__ = ["Localizer", "LocalizerSettings", "online_solver"]
