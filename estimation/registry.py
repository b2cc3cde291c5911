"""The names of the localizer's extension points: pseudorange noise variants and online solvers.

One place for every name a config, a table or the command line may use. Importing this module
costs nothing (no GTSAM, no numpy): ``pipelines/config.py`` validates configs against it and
``pipelines/localize.py`` orders its tables by it. The factories stay with the heavy code:
``variants.make_noise`` builds a variant, ``localizer.ONLINE_SOLVER_RUNNERS`` runs a solver; a
test checks that both cover exactly the names below.

Adding a noise model: a class keeping ``noise_models.PseudorangeNoise``, a branch in
``variants.make_noise`` and a line in ``NOISE_VARIANTS``. Adding an online solver: a function
``run(problem, record)`` (see ``fixed_lag.py``, ``window.py``), an entry in
``localizer.ONLINE_SOLVER_RUNNERS`` and a line in ``ONLINE_SOLVERS``.
"""

from __future__ import annotations

#: the paper's six symmetric M-estimators and the asymptotic efficiencies (%) studied
KERNELS = ("fair", "cauchy", "gm", "welsch", "huber", "tukey")
EFFICIENCIES = (95, 90, 85, 80)
#: the one-sided Cauchy (robust against long pseudoranges) and its efficiencies (%)
ONE_SIDED_KERNEL = "lcauchy"
ONE_SIDED_EFFICIENCIES = (80, 70, 60, 50)

_KERNEL_TEXT = {
    "fair": "Fair M-estimator",
    "cauchy": "Cauchy M-estimator",
    "gm": "Geman-McClure M-estimator",
    "welsch": "Welsch M-estimator",
    "huber": "Huber M-estimator",
    "tukey": "Tukey biweight M-estimator",
}

MESTIMATOR_VARIANTS = tuple(f"{k}_{e}" for k in KERNELS for e in EFFICIENCIES)
ONE_SIDED_VARIANTS = tuple(f"{ONE_SIDED_KERNEL}_{e}" for e in ONE_SIDED_EFFICIENCIES)
#: the adaptive mixtures: the paper's per-satellite ones, then the libRSF-style shared ones
MIXTURE_VARIANTS = ("gmm", "mhgmm", "mhgmm_mpma", "mm_vbi", "msm_vbi")

#: every noise variant with a one-line description
NOISE_VARIANTS: dict[str, str] = {
    "gaussian": "Gaussian on the a-priori sigma (C/N0 model)",
    **{f"{k}_{e}": f"{_KERNEL_TEXT[k]}, constant for {e} % efficiency"
       for k in KERNELS for e in EFFICIENCIES},
    **{f"{ONE_SIDED_KERNEL}_{e}": f"one-sided Cauchy, long side at {e} % efficiency "
                                  "(NLOS only delays)" for e in ONE_SIDED_EFFICIENCIES},
    "gmm": "per-satellite VB-GMM of 30 residuals as a max-mixture with a Cauchy guard "
           "(shared mixture while a window is short)",
    "mhgmm": "the paper's MH-GMM: Cauchy (d=0) or the dominant per-satellite component (d=1), "
             "fitted with the shared mixture as prior",
    "mhgmm_mpma": "MH-GMM with the paper's maximum posterior mean augmentation (MPMA)",
    "mm_vbi": "self-tuning max-mixture, VB-EM over the residuals of every pseudorange of the "
              "receiver and constellation (libRSF's mm_vbi_full_inc)",
    "msm_vbi": "self-tuning max-sum-mixture, VB-EM as mm_vbi (libRSF's default)",
}

VARIANT_NAMES = tuple(NOISE_VARIANTS)
#: the variant ``localize`` runs unless told otherwise (the command line and the API read it)
DEFAULT_VARIANT = "gaussian"

#: every online solver with a one-line description
ONLINE_SOLVERS: dict[str, str] = {
    "window": "the last window_s seconds re-solved by Gauss-Newton at every epoch, older "
              "epochs marginalised into a prior (sparse numpy solver)",
    "fixed_lag": "GTSAM IncrementalFixedLagSmoother (ISAM2) over the last fixed_lag_epochs",
}

SOLVER_NAMES = tuple(ONLINE_SOLVERS)


def describe_variant(name: str) -> str:
    """The one-line description of variant ``name`` (ValueError naming the valid ones)."""
    try:
        return NOISE_VARIANTS[name]
    except KeyError:
        raise ValueError(f"unknown noise model '{name}'; valid: {', '.join(VARIANT_NAMES)}"
                         ) from None


#: how a learned prediction enters the localizer (``strategies.py``), one line each
STRATEGIES: dict[str, str] = {
    "exclude": "drop the pseudoranges whose p_nlos is above the model's threshold, keeping "
               "min_sats per epoch",
    "inflate": "add the expected NLOS variance (p_nlos times the predicted error squared) to "
               "each pseudorange's a-priori variance",
    "correct": "subtract the predicted error, weighted by p_nlos",
    "prior": "p_nlos as the prior of the two-hypothesis selector (MH-GMM style)",
}

STRATEGY_NAMES = tuple(STRATEGIES)
