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

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from . import kernels as K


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

    name: 'gaussian' or a kernel of ``kernels.KERNEL_TABLE`` (``registry.KERNEL_NAMES``); c:
    its constant (c_long for the one-sided Cauchy); c2: its second constant (the one-sided
    Cauchy's short side; None: the table's default)."""

    name: str = "gaussian"
    c: float = 0.0
    c2: float | None = None

    def __post_init__(self):
        if self.name != "gaussian":
            K.kernel(self.name)  # a clear error for an unknown kernel

    @property
    def is_gaussian(self) -> bool:
        return self.name == "gaussian"

    @property
    def second(self) -> float:
        """c2 as the kernel uses it (the table's default where None)."""
        return 0.0 if self.name == "gaussian" else K.kernel(self.name).second(self.c2)

    def weight(self, u: np.ndarray) -> np.ndarray:
        """IRLS weight w(u) (vectorised), as GTSAM's ``Robust`` model applies it."""
        if self.name == "gaussian":
            return np.ones_like(np.asarray(u, np.float64))
        return K.weight(self.name, u, self.c, self.c2)

    def gtsam_noise(self, sigma_m: float):
        """The GTSAM 1-D noise model of this kernel on ``sigma_m`` (shared objects)."""
        if self.name == "gaussian":
            return K.gaussian_noise(sigma_m)
        return K.robust_noise(self.name, self.c, sigma_m, self.c2)


GAUSSIAN = Kernel()


@dataclass(frozen=True)
class Switch:
    """A two-hypothesis row (MH-GMM's d, GMM's gate) that the window solver re-decides at
    every step: the inlier Gaussian N(shift_m, sigma_m^2) where its squared whitened
    residual is below ``m2``, else the guard kernel on ``guard_sigma_m``. ``components``: a
    max-mixture's Gaussians (log(w_k / σ_k), μ_k, σ_k), the inlier re-chosen among them at
    every step as the one maximising w_k N(ε; μ_k, σ_k²) (empty: the one inlier above)."""

    shift_m: float
    sigma_m: float
    m2: float
    guard_sigma_m: float
    guard: Kernel
    components: tuple[tuple[float, float, float], ...] = ()


def max_mixture_index(residual_m, log_scaling, means, sds) -> np.ndarray:
    """Per row, the component k of a max-mixture maximising
    a_k exp(-((ε - μ_k) / σ_k)² / 2) at the residual ε (``log_scaling``: log a_k, e.g.
    log(w_k / σ_k); NaN or -inf entries, padding, never chosen). Arrays (rows, K)."""
    r = np.asarray(residual_m, dtype=float)[:, None]
    with np.errstate(invalid="ignore"):
        ll = log_scaling - 0.5 * ((r - means) / sds) ** 2
    return np.argmax(np.where(np.isnan(ll), -np.inf, ll), axis=1)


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


class PseudorangeNoise(ABC):
    """One noise model variant, e.g. ``gaussian``, ``cauchy_95``, ``mhgmm_mpma``, ``msm_vbi``.

    ``factor_noise`` is the one method a variant must have; every optional hook has its
    default here, so a solver calls it on any variant (no attribute probing). The flags:
    ``iterative`` (factor_noise depends on residual_m, so the solvers re-solve an epoch,
    alternating discrete and continuous, until the hypotheses stop changing), ``ungated``
    (the model must see every pseudorange of an epoch: per-satellite windows would learn as
    noise the biases the innovation gate hides from them; the gate leaves its epochs alone
    unless ``LocalizerSettings.gate_adaptive``, or gates them at their own
    ``ungated_gate_m``: ``LocalizerSettings.gate_m``), ``uses_window`` / ``uses_delayed`` (the
    window solver hands it the residuals of its window / of the epochs leaving it)."""

    name: str
    iterative: bool = False
    ungated: bool = False
    uses_window: bool = False
    uses_delayed: bool = False

    @abstractmethod
    def factor_noise(self, ctx: EpochContext, residual_m: np.ndarray | None
                     ) -> list[FactorNoise]:
        """Noise for the pseudoranges of ``ctx`` (residual_m: measured minus modelled at the
        latest estimate or prediction, None before any)."""

    def observe(self, ctx: EpochContext, residual_m: np.ndarray) -> None:
        """The residuals of a solved epoch (``ctx.motion_delta_m``: distance moved since the
        previous estimate); static models ignore them."""
        return None

    def learned_offset_m(self, ctx: EpochContext) -> np.ndarray | None:
        """Per pseudorange of ``ctx``, the bias (m) the model has learned for its satellite;
        None: none (a static model). With ``LocalizerSettings.gate_learned`` the innovation
        gate of an ``ungated`` model reads the residuals less these."""
        return None

    def reset(self) -> None:
        """Forget everything learned (the localizer calls it before each run and before each
        batch round that refills the windows in time order)."""
        return None

    def warmup_noise(self) -> PseudorangeNoise | None:
        """The model an online solver uses for ``online_warmup_s`` after a (re)start (None:
        the solver's default, Gaussian); a self-tuning mixture: its static fallback, whose
        robust solution its first fit then learns from."""
        return None

    def seed_noise(self) -> PseudorangeNoise | None:
        """An iterative model's static seed: the batch solve whose residuals give its first
        adaptive round (None: none)."""
        return None

    def mixtures(self) -> dict:
        """The shared mixtures the model whitens its ``mixture`` rows with (key -> mixture
        with ``rows(u)``, see ``max_sum_mixture.RowMixture``); empty for other models."""
        return {}

    def observe_window(self, times: np.ndarray, gnss: np.ndarray, sigma_m: np.ndarray,
                       residual_m: np.ndarray) -> None:
        """The residuals of every used pseudorange of the window solver's current window
        (called when ``uses_window``)."""
        return None

    def observe_delayed(self, ctx: EpochContext, residual_m: np.ndarray) -> None:
        """The residuals of an epoch leaving the window solver's window, its estimate
        re-solved with the epochs that followed it (called when ``uses_delayed``)."""
        return None
