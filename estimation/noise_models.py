"""The contract between the localizer and the pseudorange noise model under study.

The localizer (``localizer.py``) owns the graph; a ``PseudorangeNoise`` decides, per
pseudorange factor, which GTSAM noise model it gets and by how much the measurement is
shifted (a mixture component's mean, an MPMA-corrected mean, a learned error correction).
Static kernels (Gaussian, M-estimators) ignore the feedback; adaptive ones (GMM, MH-GMM)
learn from the residuals the localizer hands back after each solve.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np


@dataclass(frozen=True)
class FactorNoise:
    """How one pseudorange enters the graph.

    noise: a ``gtsam.noiseModel`` (isotropic 1-D, possibly ``Robust``) in metres;
    shift_m: subtracted from the measured pseudorange before the factor is built;
    hypothesis: the discrete choice made for it (-1 when the model has none).
    """

    noise: object
    shift_m: float = 0.0
    hypothesis: int = -1


class PseudorangeNoise(Protocol):
    """One noise model variant, e.g. ``gaussian``, ``cauchy_95``, ``mhgmm_mpma``."""

    name: str

    def factor_noise(self, sv_ids: Sequence[str], sigma_m: np.ndarray,
                     residual_m: np.ndarray | None) -> list[FactorNoise]:
        """Noise for one epoch's pseudoranges (sigma_m: a-priori std in metres; residual_m:
        current residuals measured-minus-modelled from the latest estimate, or None before
        the first solve). A model with ``uses_motion`` True also takes the keyword
        ``motion_delta_m`` (m, the predicted motion into this epoch; None: the last one)."""
        ...

    def observe(self, sv_ids: Sequence[str], residual_m: np.ndarray, sigma_m: np.ndarray,
                motion_delta_m: float) -> None:
        """Feed back the residuals of a solved epoch (motion_delta_m: distance the vehicle
        moved since the previous epoch, used by MPMA's Σ̃ = Δr²/9)."""
        ...

    @property
    def iterative(self) -> bool:
        """True when factor_noise depends on residual_m, so the localizer re-solves an epoch
        (alternating discrete and continuous) until the hypotheses stop changing."""
        ...

    def reset(self) -> None:
        """Forget everything learned from ``observe`` (optional: static models need none; the
        localizer calls it, when present on an iterative model, before each batch round that
        refills the windows in time order)."""
        ...


#: Optional attribute of an iterative ``PseudorangeNoise``: ``seed_noise``, a static model
#: whose batch solve gives the residuals of the first adaptive round.
SEED_NOISE_ATTR = "seed_noise"

#: Optional attribute of a ``PseudorangeNoise``: True when ``factor_noise`` accepts
#: ``motion_delta_m`` (the localizer then passes the predicted motion of the epoch).
USES_MOTION_ATTR = "uses_motion"


def uses_motion(noise) -> bool:
    """Whether ``noise`` wants the predicted motion passed to ``factor_noise``."""
    return bool(getattr(noise, USES_MOTION_ATTR, False))


def reset_noise(noise) -> None:
    """Call ``noise.reset()`` when the model has one (static models: nothing to forget)."""
    fn = getattr(noise, "reset", None)
    if callable(fn):
        fn()
