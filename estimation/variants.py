"""The factory of the pseudorange noise-model variants named in ``registry.NOISE_VARIANTS``.

``gaussian``; ``{fair,cauchy,gm,welsch,huber,tukey}_{95,90,85,80}`` (static M-estimators,
constants derived in ``kernels.py``); ``lcauchy_{80,70,60,50}`` (one-sided Cauchy, robust
against long pseudoranges, ``one_sided.py``); ``gmm`` (adaptive per-satellite max-mixture);
``mhgmm`` and ``mhgmm_mpma`` (multi-hypothesis GMM without / with MPMA), all three with the
receiver's shared mixture as fallback and prior (``mixtures.py``); ``mm_vbi`` and ``msm_vbi``
(the receiver's self-tuning max- and max-sum-mixture, ``shared_mixture.py``). Which
efficiency is best per kernel is decided by the comparison stage, not here.
"""

from __future__ import annotations

import dataclasses

from .mixtures import GaussianNoise, GMMNoise, MHGMMNoise, OneSidedCauchyNoise, RobustKernelNoise
from .noise_models import PseudorangeNoise
from .registry import (MESTIMATOR_VARIANTS, ONE_SIDED_VARIANTS, VARIANT_NAMES,
                       describe_variant)
from .shared_mixture import SelfTuningMixtureNoise, SharedMixtureSettings

#: the static variant the self-tuning mixtures use before their first fit
DEFAULT_MIXTURE_FALLBACK = "lcauchy_50"


def make_noise(name: str, **params) -> PseudorangeNoise:
    """A fresh noise model for variant ``name``; ``params`` go to its constructor (e.g.
    ``window``, ``min_samples``, ``n_components``, ``cauchy_efficiency`` for the per-satellite
    mixtures; ``fallback`` (a variant name) and any ``SharedMixtureSettings`` field, e.g.
    ``whitened``, ``per_constellation``, ``min_sd``, for ``mm_vbi`` / ``msm_vbi``)."""
    describe_variant(name)  # a clear error for an unknown name
    if name == "gaussian":
        return GaussianNoise(**params)
    if name in MESTIMATOR_VARIANTS:
        kernel, eff = name.rsplit("_", 1)
        return RobustKernelNoise(kernel, int(eff), **params)
    if name in ONE_SIDED_VARIANTS:
        return OneSidedCauchyNoise(int(name.rsplit("_", 1)[1]), **params)
    if name == "gmm":
        return GMMNoise(**params)
    if name in ("mhgmm", "mhgmm_mpma"):
        return MHGMMNoise(mpma=name == "mhgmm_mpma", **params)
    fallback = params.pop("fallback", DEFAULT_MIXTURE_FALLBACK)
    known = {f.name for f in dataclasses.fields(SharedMixtureSettings)}
    bad = sorted(set(params) - known)
    if bad:
        raise TypeError(f"{name}: unknown parameter(s) {bad}; known: fallback, {sorted(known)}")
    settings = SharedMixtureSettings(kind=name.split("_")[0], **params)
    return SelfTuningMixtureNoise(make_noise(fallback), settings)


__all__ = ["make_noise", "VARIANT_NAMES", "DEFAULT_MIXTURE_FALLBACK"]
