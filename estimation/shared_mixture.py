"""Self-tuning error mixtures of a whole receiver (after Pfeifer's libRSF), and the variants
that use them as their pseudorange noise: ``mm_vbi`` (max-mixture) and ``msm_vbi``
(max-sum-mixture).

What the per-satellite windows of the paper's GMM lack is samples: 30 residuals do not pin
down a three-component mixture. libRSF fits one mixture to the residuals of **every**
pseudorange of the receiver in its 60-s window (thousands of samples), by variational Bayes
with a Dirichlet prior that empties the components the data do not support, warm started at
each epoch from the last fit plus one new broad component, and uses it for every
pseudorange factor of the window. ``SharedMixture`` does the same with our VB-EM
(``vbgmm.VBGMM``):

- samples: the residuals handed to ``observe_window`` by the sliding-window solver (every
  used pseudorange of its window at the new solution: libRSF's choice), or, for the other
  solvers, those handed to ``observe`` over the last ``history_s`` seconds;
- units: residuals over their a-priori sigma (``whitened``, default: the C/N0 model still
  tells a weak signal from a strong one) or metres (libRSF);
- one mixture for all constellations, or one per constellation (``per_constellation``) once
  it has ``min_samples`` of its own;
- after each fit the means are shifted so that the line-of-sight component -- the lowest-mean
  component of substantial weight -- sits at 0: a common offset is the receiver clock's
  (libRSF's ``removeOffset``);
- component standard deviations are floored at ``min_sd`` (whitened units or metres).

``SelfTuningMixtureNoise`` turns the fit into factor rows (``max_sum_mixture.RowMixture``):
exact max- or max-sum-mixture rows in the window solver, their local Gaussian in the GTSAM
solvers (re-chosen at each of the localizer's noise rounds). Until the first fit it uses a
static ``fallback`` variant.

Where it departs from libRSF: whitened residuals by default, the pooled VB-EM of
``vbgmm.py`` (pruning by mass and merging by a BIC test instead of libRSF's minimum of two
samples per component), at most ``max_components`` components, a 30-s window solved by two
Gauss-Newton steps per epoch (libRSF: 60 s iterated to convergence), and the localizer's
lock-on guard (``LocalizationProblem.locked_on``: a pseudorange counts as off when it lies
beyond ``lock_on_sigma`` of the component its mixture chose).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from .max_sum_mixture import RowMixture
from .noise_models import GAUSSIAN, EpochContext, FactorNoise, PseudorangeNoise
from .vbgmm import GMM1D, VBGMM

POOLED = "*"


@dataclass(frozen=True)
class SharedMixtureSettings:
    """How the receiver's mixture is fitted (see the module docstring)."""

    kind: str = "msm"
    #: the samples of a fit: 'window' (every used pseudorange of the window solver's window
    #: at its latest solution: libRSF's choice), 'delayed' (those of the epochs that left the
    #: window in the last ``history_s``, at their final estimates), 'online' (each epoch's
    #: residuals at its first estimate, the last ``history_s``); solvers without a window
    #: hand 'online' samples whatever the setting
    samples: str = "window"
    whitened: bool = True
    per_constellation: bool = False
    n_components: int = 3
    max_components: int = 10
    #: weight of the broad component added to the warm start of every
    #: ``new_component_every``-th refit (a new mode of the data grows from it)
    new_component_weight: float = 0.05
    new_component_every: int = 5
    min_samples: int = 100
    history_s: float = 60.0
    #: at most this many samples enter a fit (an even subsample of the newest beyond)
    max_samples: int = 4000
    #: refit after this many sample updates (epochs); the first fit as soon as possible
    refit_every: int = 1
    #: VB-EM steps of a warm refit; a refit that adds a component runs ten (its last one
    #: tests merges, so near-identical components do not pile up)
    warm_max_iter: int = 3
    alpha0: float = 1e-2
    #: floor of the components' standard deviations (whitened units, or metres): 0.4, the
    #: lowest mean of ``msm_vbi`` over the 22 drives of the default's choice among 0.3-1.0
    #: (0.35-0.7 leave it worse than Gaussian on no drive, 0.3 on Mongkok NovAtel); the
    #: variants set theirs (``variants.MIXTURE_MIN_SD``: ``mm_vbi`` 0.6);
    #: ``docs/localizer.md`` "A floor on the components' sigmas"
    min_sd: float = 0.4
    #: merge two components when one Gaussian explains them to within this BIC-like penalty
    #: per log-sample (``vbgmm.VBGMM.merge_penalty``; 0: only when one explains them better)
    merge_penalty: float = 1.5
    #: the Wishart prior's scale: 'mad' (the bulk's robust spread) or 'sample' (the sample
    #: variance of every residual: libRSF's choice)
    prior_scale: str = "mad"
    #: density (per unit of the residual) of a flat outlier component added to the rows
    floor: float = 0.0
    #: the line-of-sight component: the lowest-mean one weighing at least this / K, its mean
    #: moved to 0 (None: the fit's means are kept)
    los_weight_factor: float | None = None


class SharedMixture:
    """The VB-EM mixture of a receiver's residuals, per constellation or pooled."""

    def __init__(self, settings: SharedMixtureSettings | None = None):
        self.settings = settings or SharedMixtureSettings()
        s = self.settings
        self.vb = VBGMM(n_components=s.n_components, alpha0=s.alpha0,
                        min_samples=s.min_samples, warm_max_iter=s.warm_max_iter,
                        merge_penalty=s.merge_penalty)
        self.reset()

    def reset(self) -> None:
        self._history: OrderedDict[float, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._window: tuple[np.ndarray, np.ndarray] | None = None
        self._fits: dict[str, GMM1D] = {}
        self._fitted_on: dict[str, np.ndarray] = {}
        self._rows: dict[str, RowMixture] = {}
        self._dirty = 0  # sample updates since the last fit
        self.n_fits = 0
        self.n_failed_fits = 0

    # ------------------------------------------------------------------ samples
    def _units(self, residual_m, sigma_m) -> np.ndarray:
        r = np.asarray(residual_m, np.float64)
        return r / np.asarray(sigma_m, np.float64) if self.settings.whitened else r

    def add_epoch(self, time_gps_s: float, gnss, residual_m, sigma_m) -> None:
        """The residuals of one epoch (replacing those of an epoch of the same time); epochs
        older than ``history_s`` before it are forgotten."""
        u = self._units(residual_m, sigma_m)
        ok = np.isfinite(u)
        self._history[float(time_gps_s)] = (np.asarray(gnss, str)[ok], u[ok])
        self._history.move_to_end(float(time_gps_s))
        t_old = float(time_gps_s) - self.settings.history_s
        while self._history and next(iter(self._history)) < t_old:
            self._history.popitem(last=False)
        self._dirty += 1

    def set_window(self, gnss, residual_m, sigma_m) -> None:
        """The residuals of every used pseudorange of the solver's window: the sample set of
        the next fit (instead of the history)."""
        u = self._units(residual_m, sigma_m)
        ok = np.isfinite(u)
        self._window = (np.asarray(gnss, str)[ok], u[ok])
        self._dirty += 1

    def _samples(self) -> tuple[np.ndarray, np.ndarray]:
        if self._window is not None:
            return self._window
        if not self._history:
            return np.zeros(0, str), np.zeros(0)
        g = np.concatenate([a for a, _ in self._history.values()])
        u = np.concatenate([b for _, b in self._history.values()])
        return g, u

    # ------------------------------------------------------------------ fitting
    def refresh(self) -> None:
        """Refit (warm) the mixtures once ``refit_every`` sample updates arrived since the
        last fit (at the first update before any fit)."""
        if not self._dirty or (self._rows and self._dirty < self.settings.refit_every):
            return
        self._dirty = 0
        g, u = self._samples()
        n = self.settings.max_samples
        if len(u) > n:  # an even subsample, the newest sample kept
            take = np.linspace(len(u) - 1, 0, n).round().astype(np.int64)[::-1]
            g, u = g[take], u[take]
        sets = {POOLED: u}
        if self.settings.per_constellation:
            for c in np.unique(g):
                sets[str(c)] = u[g == c]
        for key, x in sets.items():
            if x.size < self.settings.min_samples:
                continue
            prior = None if self.settings.prior_scale == "mad" else [float(np.var(x))]
            warm, grown = self._warm_start(key, x)
            self.vb.warm_max_iter = 10 if grown else self.settings.warm_max_iter
            fit = self.vb.fit_many([x], [warm], prior_variances=prior)[0]
            ok = (None if fit is None else
                  (fit.weights > 0) & np.isfinite(fit.means) & np.isfinite(fit.variances)
                  & (fit.variances > 0))
            if ok is None or not ok.any():
                self.n_failed_fits += 1
                continue  # keep the last good fit
            self._fits[key] = fit
            self._fitted_on[key] = x
            self.n_fits += 1
            sd = np.maximum(np.sqrt(fit.variances[ok]), self.settings.min_sd)
            rows = RowMixture(fit.weights[ok], fit.means[ok], sd, self.settings.kind,
                              per_sigma=self.settings.whitened, floor=self.settings.floor)
            f = self.settings.los_weight_factor
            self._rows[key] = rows if f is None else rows.without_offset(f)

    def _warm_start(self, key: str, x: np.ndarray) -> tuple[GMM1D | None, bool]:
        """(warm start, whether it grew): the last fit, at every ``new_component_every``-th
        refit plus one broad component (mean and variance of the samples; the lightest
        dropped first when the cap is reached); None for the first fit."""
        warm = self._fits.get(key)
        if warm is None:
            return None, False
        s = self.settings
        if self.n_fits % max(1, s.new_component_every):
            return warm, False
        while warm.n_components >= s.max_components:
            warm = warm.without_smallest()
        return warm.with_component(s.new_component_weight, float(np.mean(x)),
                                   max(float(np.var(x)), 1e-2)), True

    # ------------------------------------------------------------------ queries
    def key_of(self, gnss: str) -> str:
        """The mixture that serves constellation ``gnss``: its own, else the pooled one."""
        return str(gnss) if str(gnss) in self._rows else POOLED

    def mixture(self, key: str) -> RowMixture | None:
        return self._rows.get(key)

    def mixtures(self) -> dict[str, RowMixture]:
        return dict(self._rows)

    def fit_of(self, key: str = POOLED) -> GMM1D | None:
        """The VB posterior behind mixture ``key`` (before any offset removal)."""
        return self._fits.get(key)

    def samples_of(self, key: str = POOLED) -> np.ndarray | None:
        """The samples (whitened residuals or metres) of mixture ``key``'s last fit."""
        return self._fitted_on.get(key)


class SelfTuningMixtureNoise(PseudorangeNoise):
    """``mm_vbi`` / ``msm_vbi``: every pseudorange weighed by the receiver's shared mixture
    (see the module docstring); ``fallback``: the static variant used before the first fit
    (a noise model built by ``variants.make_noise``)."""

    iterative = True
    uses_window = True
    uses_delayed = True  # the class may; an instance does only with samples='delayed'

    def __init__(self, fallback, settings: SharedMixtureSettings | None = None):
        self.shared = SharedMixture(settings)
        self.settings = self.shared.settings
        if self.settings.samples not in ("window", "delayed", "online"):
            raise ValueError(f"samples must be 'window', 'delayed' or 'online', got "
                             f"'{self.settings.samples}'")
        self.name = f"{self.settings.kind}_vbi"
        self.fallback = fallback
        self._windowed = False
        # only the 'delayed' samples are the residuals of the epochs leaving the window: the
        # window solver need not compute them for the other sample sets
        self.uses_delayed = self.settings.samples == "delayed"

    def seed_noise(self) -> PseudorangeNoise:
        """The static pass whose residuals seed the first mixture in batch."""
        return self.fallback

    def warmup_noise(self) -> PseudorangeNoise:
        """Online, the static fallback (not a Gaussian) while the solver warms up."""
        return self.fallback

    def reset(self) -> None:
        self.shared.reset()
        self._windowed = False  # set by a window solver's first observe_window

    def mixtures(self) -> dict[str, RowMixture]:
        self.shared.refresh()
        return self.shared.mixtures()

    def observe(self, ctx: EpochContext, residual_m: np.ndarray) -> None:
        if self.settings.samples == "online" or not self._windowed:
            self.shared.add_epoch(ctx.time_gps_s, ctx.gnss, residual_m, ctx.sigma_m)

    def observe_window(self, times, gnss, sigma_m, residual_m) -> None:
        self._windowed = True
        if self.settings.samples == "window":
            self.shared.set_window(gnss, residual_m, sigma_m)

    def observe_delayed(self, ctx: EpochContext, residual_m: np.ndarray) -> None:
        if self.settings.samples == "delayed":
            self.shared.add_epoch(ctx.time_gps_s, ctx.gnss, residual_m, ctx.sigma_m)

    def factor_noise(self, ctx: EpochContext, residual_m: np.ndarray | None
                     ) -> list[FactorNoise]:
        self.shared.refresh()
        base = self.fallback.factor_noise(ctx, residual_m)
        sigma = np.asarray(ctx.sigma_m, np.float64)
        res = (np.zeros(ctx.n) if residual_m is None
               else np.where(np.isfinite(residual_m), residual_m, 0.0))
        out = list(base)
        key_of = {g: self.shared.key_of(g) for g in set(ctx.gnss.tolist())}
        keys = [key_of[g] for g in ctx.gnss.tolist()]
        for key in set(keys):
            mix = self.shared.mixture(key)
            idx = [i for i, k in enumerate(keys) if k == key]
            if mix is None:
                for i in idx:
                    f = base[i]
                    out[i] = FactorNoise(f.sigma_m, f.shift_m, f.kernel, -1, key)
                continue
            scale = sigma[idx] if mix.per_sigma else np.ones(len(idx))
            u = res[idx] / scale
            shift, sd = mix.local_gaussian(u)
            best = mix.best(u)
            for j, i in enumerate(idx):
                out[i] = FactorNoise(float(sd[j] * scale[j]), float(shift[j] * scale[j]),
                                     GAUSSIAN, int(best[j]), key)
        return out
