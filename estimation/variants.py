"""The registry of pseudorange noise-model variants under study, by name.

``gaussian``; ``{fair,cauchy,gm,welsch,huber,tukey}_{95,90,85,80}`` (static M-estimators,
constants derived in ``kernels.py``); ``gmm`` (adaptive max-mixture); ``mhgmm`` and
``mhgmm_mpma`` (multi-hypothesis GMM without / with MPMA). Which efficiency is best per
kernel is decided by the comparison stage, not here.
"""

from __future__ import annotations

from .kernels import EFFICIENCIES, KERNELS
from .mixtures import GaussianNoise, GMMNoise, MHGMMNoise, RobustKernelNoise
from .noise_models import PseudorangeNoise

MESTIMATOR_NAMES = tuple(f"{k}_{e}" for k in KERNELS for e in EFFICIENCIES)
VARIANT_NAMES = ("gaussian",) + MESTIMATOR_NAMES + ("gmm", "mhgmm", "mhgmm_mpma")


def make_noise(name: str, **params) -> PseudorangeNoise:
    """A fresh noise model for variant ``name``; ``params`` go to its constructor (e.g.
    ``window``, ``min_samples``, ``n_components``, ``cauchy_efficiency`` for the mixtures)."""
    if name == "gaussian":
        return GaussianNoise(**params)
    if name in MESTIMATOR_NAMES:
        kernel, eff = name.rsplit("_", 1)
        return RobustKernelNoise(kernel, int(eff), **params)
    if name == "gmm":
        return GMMNoise(**params)
    if name == "mhgmm":
        return MHGMMNoise(mpma=False, **params)
    if name == "mhgmm_mpma":
        return MHGMMNoise(mpma=True, **params)
    raise ValueError(f"unknown noise model '{name}'; valid: {', '.join(VARIANT_NAMES)}")
