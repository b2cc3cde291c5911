"""The contract between the localizer and the pseudorange noise model under study.

The localizer owns the graph; a ``PseudorangeNoise`` decides, per pseudorange of an epoch,
how it is weighed (``FactorNoise``: a-priori sigma, robust kernel, the shift subtracted from
the measurement, e.g. a mixture component's mean) and learns from the residuals it is handed
back after each solve. Every call receives the ``EpochContext`` of the epoch: its index and
time, the satellites and constellations of the pseudoranges, their a-priori sigmas and the
motion predicted into it -- what a model needs to pick per-epoch priors (closed-loop
strategies), per-satellite windows (MH-GMM), per-constellation mixtures (the self-tuning
mixtures) or the motion-dependent mean shift (MPMA).

A ``FactorNoise`` is solver-neutral. The GTSAM solvers (batch, fixed lag) build a native
``PseudorangeFactor`` with ``FactorNoise.noise`` (a Gaussian or ``Robust`` model on
``sigma_m``) on the shifted measurement; the sparse window solver (``window.py``) evaluates
the same kernel itself (``Kernel.weight``). A row whose ``mixture`` names a shared mixture of
the noise model is whitened in the window solver by that mixture's exact max- or
max-sum-mixture rows (``max_sum_mixture.py``); ``sigma_m``/``shift_m`` then hold its local
Gaussian approximation for the GTSAM solvers.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from . import kernels as K
from . import one_sided


@dataclass(frozen=True)
class EpochContext:
    """The epoch a noise model is asked about.

    k: epoch index in the run; time_gps_s: epoch time (s); sv_ids, gnss: satellite id and
    constellation letter of each pseudorange (arrays of str); sigma_m: a-priori standard
    deviations (m); motion_delta_m: distance (m) the vehicle is predicted to have moved into
    this epoch (``factor_noise``) or did move at the solution (``observe``); None at the start
    of a chain."""

    k: int
    time_gps_s: float
    sv_ids: np.ndarray
    gnss: np.ndarray
    sigma_m: np.ndarray
    motion_delta_m: float | None = None

    def __post_init__(self):
        n = len(self.sv_ids)
        if len(self.gnss) != n or len(self.sigma_m) != n:
            raise ValueError(f"epoch {self.k}: {n} satellites but {len(self.gnss)} "
                             f"constellations and {len(self.sigma_m)} sigmas")

    @property
    def n(self) -> int:
        return len(self.sv_ids)

    @classmethod
    def of(cls, sv_ids, sigma_m, k: int = 0, time_gps_s: float = 0.0,
           motion_delta_m: float | None = None, gnss=None) -> EpochContext:
        """A context from plain lists (constellation = first letter of the id by default)."""
        sv = np.asarray(sv_ids, dtype=str)
        g = np.array([s[:1] for s in sv], dtype=str) if gnss is None else np.asarray(gnss, str)
        return cls(int(k), float(time_gps_s), sv, g, np.asarray(sigma_m, np.float64),
                   motion_delta_m)


@dataclass(frozen=True)
class Kernel:
    """A robust kernel on the whitened residual u = (measured - modelled - shift) / sigma.

    name: 'gaussian', one of ``kernels.KERNELS`` or ``one_sided.NAME`` ('lcauchy'); c: its
    constant (c_long for the one-sided Cauchy); c_short: the one-sided Cauchy's short side."""

    name: str = "gaussian"
    c: float = 0.0
    c_short: float = 0.0

    def __post_init__(self):
        if self.name not in ("gaussian", one_sided.NAME, *K.KERNELS):
            raise ValueError(f"unknown kernel '{self.name}'")

    @property
    def is_gaussian(self) -> bool:
        return self.name == "gaussian"

    def weight(self, u: np.ndarray) -> np.ndarray:
        """IRLS weight w(u) (vectorised), as GTSAM's ``Robust`` model applies it."""
        if self.name == "gaussian":
            return np.ones_like(np.asarray(u, np.float64))
        if self.name == one_sided.NAME:
            return one_sided.weight(u, self.c, self.c_short)
        return K.weight(self.name, u, self.c)

    def gtsam_noise(self, sigma_m: float):
        """The GTSAM 1-D noise model of this kernel on ``sigma_m`` (shared objects)."""
        if self.name == "gaussian":
            return K.gaussian_noise(sigma_m)
        if self.name == one_sided.NAME:
            return one_sided.robust_noise(self.c, self.c_short, sigma_m)
        return K.robust_noise(self.name, self.c, sigma_m)


GAUSSIAN = Kernel()


@dataclass(frozen=True)
class Switch:
    """A two-hypothesis row (MH-GMM's d, GMM's gate) that the window solver re-decides at
    every step: the inlier Gaussian N(shift_m, sigma_m^2) where its squared whitened
    residual is below ``m2``, else the guard kernel on ``guard_sigma_m``."""

    shift_m: float
    sigma_m: float
    m2: float
    guard_sigma_m: float
    guard: Kernel


@dataclass(frozen=True)
class FactorNoise:
    """How one pseudorange enters the graph.

    sigma_m: standard deviation (m) of the whitening; kernel: the robust kernel on it;
    shift_m: subtracted from the measured pseudorange before the factor is built;
    hypothesis: the discrete choice made for it (-1 when the model has none); mixture: the key
    of the noise model's shared mixture (``PseudorangeNoise.mixtures()``) that whitens the row
    in the window solver, None for a plain kernel row; switch: both hypotheses of a
    two-hypothesis row, for the window solver to re-decide (the other fields hold the one
    chosen now, for the GTSAM solvers)."""

    sigma_m: float
    shift_m: float = 0.0
    kernel: Kernel = field(default=GAUSSIAN)
    hypothesis: int = -1
    mixture: str | None = None
    switch: Switch | None = None

    @property
    def noise(self):
        """The GTSAM noise model (Gaussian or ``Robust``) on ``sigma_m``."""
        return self.kernel.gtsam_noise(self.sigma_m)


class PseudorangeNoise(Protocol):
    """One noise model variant, e.g. ``gaussian``, ``cauchy_95``, ``mhgmm_mpma``, ``msm_vbi``."""

    name: str

    def factor_noise(self, ctx: EpochContext, residual_m: np.ndarray | None
                     ) -> list[FactorNoise]:
        """Noise for the pseudoranges of ``ctx`` (residual_m: measured minus modelled at the
        latest estimate or prediction, None before any)."""
        ...

    def observe(self, ctx: EpochContext, residual_m: np.ndarray) -> None:
        """The residuals of a solved epoch (``ctx.motion_delta_m``: distance moved since the
        previous estimate)."""
        ...

    @property
    def iterative(self) -> bool:
        """True when factor_noise depends on residual_m, so the localizer re-solves an epoch
        (alternating discrete and continuous) until the hypotheses stop changing."""
        ...

    def reset(self) -> None:
        """Forget everything learned (the localizer calls it before each run and before each
        batch round that refills the windows in time order)."""
        ...


#: Optional attribute of an iterative ``PseudorangeNoise``: ``seed_noise``, a static model
#: whose batch solve gives the residuals of the first adaptive round.
SEED_NOISE_ATTR = "seed_noise"


#: Optional attribute: ``ungated`` True for a model that must see every pseudorange of an
#: epoch (per-satellite windows would learn as noise the biases the innovation gate hides
#: from them); the gate leaves its epochs alone unless ``LocalizerSettings.gate_adaptive``.
UNGATED_ATTR = "ungated"


def warmup_noise(noise, default):
    """The model an online solver uses for ``online_warmup_s`` after a (re)start: the
    model's own ``warmup_noise`` when it has one (a self-tuning mixture: its static
    fallback, whose robust solution its first fit then learns from), else ``default``."""
    return getattr(noise, "warmup_noise", None) or default


def mixtures_of(noise) -> dict:
    """The shared mixtures a noise model whitens its ``mixture`` rows with (key -> mixture
    with ``rows(u)``, see ``max_sum_mixture.RowMixture``); empty for other models."""
    fn = getattr(noise, "mixtures", None)
    return fn() if callable(fn) else {}


def observe_window(noise, times: np.ndarray, gnss: np.ndarray, sigma_m: np.ndarray,
                   residual_m: np.ndarray) -> None:
    """Hand a model that fits a shared mixture (``observe_window``) the residuals of every
    used pseudorange of the solver's current window; nothing for other models."""
    fn = getattr(noise, "observe_window", None)
    if callable(fn):
        fn(times, gnss, sigma_m, residual_m)


def observe_delayed(noise, ctx: EpochContext, residual_m: np.ndarray) -> None:
    """Hand a model that learns from delayed estimates (``observe_delayed``) the residuals
    of an epoch leaving the solver's window (its estimate re-solved with the epochs that
    followed it); nothing for other models."""
    fn = getattr(noise, "observe_delayed", None)
    if callable(fn):
        fn(ctx, residual_m)


def reset_noise(noise) -> None:
    """Call ``noise.reset()`` when the model has one (static models: nothing to forget)."""
    fn = getattr(noise, "reset", None)
    if callable(fn):
        fn()
