"""The names of the localizer's extension points: robust kernels, pseudorange noise variants,
online solvers and closed-loop strategies -- one line each, and the default variant.

One place for every name a config, a table or the command line may use. Importing this module
costs nothing (no GTSAM, no numpy): ``pipelines/config.py`` validates configs against it,
``pipelines/cli.py`` offers its names and ``pipelines/localize.py`` orders its tables by it.
Each line names its implementation as ``"module:attribute"`` (a module of this package),
loaded on first use by ``load``: the heavy code is imported only when an entry is built.
A variant name is parsed once, here, into a typed ``VariantSpec`` (its kernel and efficiency
are fields, never split out of the name again).

Extending (worked examples in ``docs/design.md``, "Extending the estimator"):

- a kernel: a ``kernels.KernelRow`` in ``kernels.KERNEL_TABLE`` and a ``KernelInfo`` line in
  ``KERNEL_INFO`` (its variants ``<name>_<efficiency>`` follow);
- a noise variant: a module with a ``noise_models.PseudorangeNoise`` subclass and a
  ``VariantSpec`` line in ``_OTHER_VARIANTS`` (its factory is called with the spec's options
  and the caller's parameters);
- an online solver: a module with ``run(problem, record)`` and an ``Entry`` line in
  ``ONLINE_SOLVERS``;
- a strategy: a ``strategies.Strategy`` subclass and an ``Entry`` line in ``STRATEGIES``.

The conformance suites (``tests/estimation/test_*_conformance.py``, ``test_kernel_table.py``)
run over every entry registered here.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

PACKAGE = "gnss_outliers.estimation"


def load(ref: str):
    """The object ``"module:attribute"`` of this package names (the module imported on first
    use)."""
    module, _, attr = ref.partition(":")
    return getattr(importlib.import_module(f"{PACKAGE}.{module}"), attr)


# ------------------------------------------------------------------------------- kernels

@dataclass(frozen=True)
class KernelInfo:
    """A robust kernel: its name, a line of text, the efficiencies (%) its variants take, and
    whether it is one-sided (hard on long pseudoranges only)."""

    name: str
    text: str
    efficiencies: tuple[int, ...]
    one_sided: bool = False

    def variant_text(self, efficiency: int) -> str:
        if self.one_sided:
            return f"{self.text}, long side at {efficiency} % efficiency (NLOS only delays)"
        return f"{self.text}, constant for {efficiency} % efficiency"


#: the paper's symmetric M-estimators and the asymptotic efficiencies (%) studied
EFFICIENCIES = (95, 90, 85, 80)
#: the one-sided Cauchy (robust against long pseudoranges) and its efficiencies (%)
ONE_SIDED_KERNEL = "lcauchy"
ONE_SIDED_EFFICIENCIES = (80, 70, 60, 50)

KERNEL_INFO: tuple[KernelInfo, ...] = (
    KernelInfo("fair", "Fair M-estimator", EFFICIENCIES),
    KernelInfo("cauchy", "Cauchy M-estimator", EFFICIENCIES),
    KernelInfo("gm", "Geman-McClure M-estimator", EFFICIENCIES),
    KernelInfo("welsch", "Welsch M-estimator", EFFICIENCIES),
    KernelInfo("huber", "Huber M-estimator", EFFICIENCIES),
    KernelInfo("tukey", "Tukey biweight M-estimator", EFFICIENCIES),
    KernelInfo(ONE_SIDED_KERNEL, "one-sided Cauchy", ONE_SIDED_EFFICIENCIES, one_sided=True),
)
KERNEL_NAMES = tuple(k.name for k in KERNEL_INFO)
#: the symmetric kernels (the paper's six)
KERNELS = tuple(k.name for k in KERNEL_INFO if not k.one_sided)
ONE_SIDED_KERNELS = tuple(k.name for k in KERNEL_INFO if k.one_sided)


# ------------------------------------------------------------------------------ variants

@dataclass(frozen=True)
class VariantSpec:
    """A registered noise variant, parsed: its name, a line of text, its factory
    (``"module:attribute"``), its family ('gaussian', 'kernel', 'mixture'), the kernel and
    efficiency (%) of a kernel variant, and the options its factory is called with."""

    name: str
    text: str
    factory: str
    family: str
    kernel: str | None = None
    efficiency: int | None = None
    options: tuple[tuple[str, object], ...] = ()

    @property
    def one_sided(self) -> bool:
        return self.kernel in ONE_SIDED_KERNELS


def _kernel_variant(k: KernelInfo, e: int) -> VariantSpec:
    return VariantSpec(f"{k.name}_{e}", k.variant_text(e), "mixtures:RobustKernelNoise",
                       "kernel", k.name, e, (("kernel", k.name), ("efficiency", e)))


#: the adaptive mixtures: the paper's per-satellite ones, then the libRSF-style shared ones
_OTHER_VARIANTS: tuple[VariantSpec, ...] = (
    VariantSpec("gmm", "per-satellite VB-GMM of 30 residuals as a max-mixture with a Cauchy "
                "guard (shared mixture while a window is short), its component re-chosen at "
                "every step of the window solver", "mixtures:GMMNoise", "mixture"),
    VariantSpec("mhgmm", "the paper's MH-GMM: one-sided Cauchy 80 % (d=0; the paper's is "
                "symmetric) or the dominant per-satellite component (d=1), fitted with the "
                "shared mixture as prior",
                "mixtures:MHGMMNoise", "mixture", options=(("mpma", False),)),
    VariantSpec("mhgmm_mpma", "MH-GMM with the paper's maximum posterior mean augmentation "
                "(MPMA, solved to its fixed point)", "mixtures:MHGMMNoise", "mixture", options=(("mpma", True),)),
    VariantSpec("mm_vbi", "self-tuning max-mixture, VB-EM over the residuals of every "
                "pseudorange of the receiver and constellation (libRSF's mm_vbi_full_inc)",
                "variants:self_tuning_mixture", "mixture", options=(("kind", "mm"),)),
    VariantSpec("msm_vbi", "self-tuning max-sum-mixture, VB-EM as mm_vbi (libRSF's default)",
                "variants:self_tuning_mixture", "mixture", options=(("kind", "msm"),)),
)

#: every noise variant, parsed, in table order
NOISE_VARIANTS: dict[str, VariantSpec] = {v.name: v for v in (
    VariantSpec("gaussian", "Gaussian on the a-priori sigma (C/N0 model)",
                "mixtures:GaussianNoise", "gaussian"),
    *(_kernel_variant(k, e) for k in KERNEL_INFO for e in k.efficiencies),
    *_OTHER_VARIANTS)}

VARIANT_NAMES = tuple(NOISE_VARIANTS)
MESTIMATOR_VARIANTS = tuple(n for n, v in NOISE_VARIANTS.items()
                            if v.family == "kernel" and not v.one_sided)
ONE_SIDED_VARIANTS = tuple(n for n, v in NOISE_VARIANTS.items()
                           if v.family == "kernel" and v.one_sided)
MIXTURE_VARIANTS = tuple(n for n, v in NOISE_VARIANTS.items() if v.family == "mixture")

#: the variant ``gnss_outliers.localize`` and ``gnss-outliers localize`` run without one: the
#: lowest mean online 2-D error over every drive with ground truth (13 real, three seeds of
#: each of the three generated drives), first again under every perturbation of the window
#: length and the heading and clock noise (x0.5, x2), each self-tuning mixture at its own
#: floor (``variants.MIXTURE_MIN_SD``); ``benchmarks/bench_default.py``,
#: ``docs/localizer.md`` "The default variant" and "A floor on the components' sigmas"
DEFAULT_VARIANT = "msm_vbi"


def parse_variant(name: str) -> VariantSpec:
    """The registered variant ``name`` (ValueError naming the valid ones)."""
    try:
        return NOISE_VARIANTS[name]
    except KeyError:
        raise ValueError(f"unknown noise model '{name}'; valid: {', '.join(VARIANT_NAMES)}"
                         ) from None


def describe_variant(name: str) -> str:
    """The one-line description of variant ``name`` (ValueError naming the valid ones)."""
    return parse_variant(name).text


# ------------------------------------------------------------------------ online solvers

@dataclass(frozen=True)
class Entry:
    """An online solver or a strategy: its name, a line of text and its implementation
    (``"module:attribute"``: a solver's ``run(problem, record)``, a ``strategies.Strategy``)."""

    name: str
    text: str
    ref: str


ONLINE_SOLVERS: dict[str, Entry] = {s.name: s for s in (
    Entry("window", "the last window_s seconds re-solved by Gauss-Newton at every epoch, "
               "older epochs marginalised into a prior (sparse numpy solver)",
               "window:run_window"),
    Entry("fixed_lag", "GTSAM IncrementalFixedLagSmoother (ISAM2) over the last "
               "fixed_lag_epochs", "fixed_lag:run_fixed_lag"),
)}

SOLVER_NAMES = tuple(ONLINE_SOLVERS)


# ---------------------------------------------------------------------------- strategies

#: how a learned prediction enters the localizer (``strategies.py``), one line each
STRATEGIES: dict[str, Entry] = {s.name: s for s in (
    Entry("exclude", "drop the pseudoranges whose p_nlos is above the model's "
                 "threshold, keeping min_sats per epoch", "strategies:Exclude"),
    Entry("inflate", "add the expected NLOS variance (p_nlos times the predicted error "
                 "squared) to each pseudorange's a-priori variance", "strategies:Inflate"),
    Entry("correct", "subtract the predicted error, weighted by p_nlos",
                 "strategies:Correct"),
    Entry("prior", "p_nlos as the prior of the two-hypothesis selector (MH-GMM style)",
                 "strategies:Prior"),
)}

STRATEGY_NAMES = tuple(STRATEGIES)
