"""The factory of the pseudorange noise variants registered in ``registry.NOISE_VARIANTS``.

``make_noise(name)`` parses the name once (``registry.parse_variant``: a typed
``VariantSpec``) and calls the factory its registry line names with the line's options and
the caller's parameters: ``gaussian``; ``{fair,cauchy,gm,welsch,huber,tukey}_{95,90,85,80}``
(static M-estimators, constants from the kernel table, ``kernels.py``);
``lcauchy_{80,70,60,50}`` (the one-sided Cauchy, a row of the same table); ``gmm``
(adaptive per-satellite max-mixture); ``mhgmm`` and ``mhgmm_mpma`` (multi-hypothesis GMM
without / with MPMA), all three with the receiver's shared mixture as fallback and prior
(``mixtures.py``); ``mm_vbi`` and ``msm_vbi`` (the receiver's self-tuning max- and
max-sum-mixture, ``self_tuning_mixture`` below). Which efficiency is best per kernel is
decided by the comparison stage, not here.
"""

from __future__ import annotations

import dataclasses

from .noise_models import PseudorangeNoise
from .registry import VARIANT_NAMES, load, parse_variant
from .shared_mixture import SelfTuningMixtureNoise, SharedMixtureSettings

#: the static variant the self-tuning mixtures use before their first fit
DEFAULT_MIXTURE_FALLBACK = "lcauchy_50"
#: the floor of the components' sigmas per kind: each the lowest mean of its variant over the
#: 22 drives of the default's choice in a sweep, inside a plateau where it is worse than
#: Gaussian on no drive (msm 0.35-0.7: the settings' own default; mm 0.5-0.7;
#: ``docs/localizer.md`` "A floor on the components' sigmas")
MIXTURE_MIN_SD = {"msm": SharedMixtureSettings.min_sd, "mm": 0.6}


def make_noise(name: str, **params) -> PseudorangeNoise:
    """A fresh noise model for variant ``name``; ``params`` go to its factory (e.g.
    ``window``, ``sigma_floor``, ``cauchy_efficiency`` for the per-satellite mixtures, and
    with ``tied=False`` their own fit's ``min_samples``, ``n_components``; ``fallback`` (a
    variant name) and any ``SharedMixtureSettings`` field, e.g. ``whitened``,
    ``per_constellation``, ``min_sd``, for ``mm_vbi`` / ``msm_vbi``)."""
    spec = parse_variant(name)  # a clear error for an unknown name
    return load(spec.factory)(**dict(spec.options), **params)


def self_tuning_mixture(kind: str, fallback: str = DEFAULT_MIXTURE_FALLBACK,
                        **params) -> SelfTuningMixtureNoise:
    """``mm_vbi`` (kind 'mm') / ``msm_vbi`` ('msm'): the receiver's self-tuning mixture with
    the static variant ``fallback`` before its first fit; ``params``: ``SharedMixtureSettings``
    fields (an unknown one is refused)."""
    known = {f.name for f in dataclasses.fields(SharedMixtureSettings)} - {"kind"}
    bad = sorted(set(params) - known)
    if bad:
        raise TypeError(f"{kind}_vbi: unknown parameter(s) {bad}; known: fallback, "
                        f"{sorted(known)}")
    params = {"min_sd": MIXTURE_MIN_SD[kind], **params}
    return SelfTuningMixtureNoise(make_noise(fallback), SharedMixtureSettings(kind=kind, **params))


__all__ = ["make_noise", "self_tuning_mixture", "VARIANT_NAMES", "DEFAULT_MIXTURE_FALLBACK",
           "MIXTURE_MIN_SD"]
