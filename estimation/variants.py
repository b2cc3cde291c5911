"""The registry of pseudorange noise-model variants under study, by name.

``gaussian``; ``{fair,cauchy,gm,welsch,huber,tukey}_{95,90,85,80}`` (static M-estimators,
constants derived in ``kernels.py``); ``lcauchy_{80,70,60,50}`` (one-sided Cauchy, robust
against long pseudoranges, ``one_sided.py``); ``gmm`` (adaptive max-mixture); ``mhgmm`` and
``mhgmm_mpma`` (multi-hypothesis GMM without / with MPMA). Which efficiency is best per
kernel is decided by the comparison stage, not here.
"""

from __future__ import annotations

from . import one_sided
from .kernels import EFFICIENCIES, KERNELS
from .mixtures import GaussianNoise, GMMNoise, MHGMMNoise, OneSidedCauchyNoise, RobustKernelNoise
from .noise_models import PseudorangeNoise

MESTIMATOR_NAMES = tuple(f"{k}_{e}" for k in KERNELS for e in EFFICIENCIES)
ONE_SIDED_NAMES = tuple(f"{one_sided.NAME}_{e}" for e in one_sided.ONE_SIDED_EFFICIENCIES)
VARIANT_NAMES = (("gaussian",) + MESTIMATOR_NAMES + ONE_SIDED_NAMES
                 + ("gmm", "mhgmm", "mhgmm_mpma"))


def make_noise(name: str, **params) -> PseudorangeNoise:
    """A fresh noise model for variant ``name``; ``params`` go to its constructor (e.g.
    ``window``, ``min_samples``, ``n_components``, ``cauchy_efficiency`` for the mixtures)."""
    if name == "gaussian":
        return GaussianNoise(**params)
    if name in MESTIMATOR_NAMES:
        kernel, eff = name.rsplit("_", 1)
        return RobustKernelNoise(kernel, int(eff), **params)
    if name in ONE_SIDED_NAMES:
        return OneSidedCauchyNoise(int(name.rsplit("_", 1)[1]), **params)
    if name == "gmm":
        return GMMNoise(**params)
    if name == "mhgmm":
        return MHGMMNoise(mpma=False, **params)
    if name == "mhgmm_mpma":
        return MHGMMNoise(mpma=True, **params)
    raise ValueError(f"unknown noise model '{name}'; valid: {', '.join(VARIANT_NAMES)}")
