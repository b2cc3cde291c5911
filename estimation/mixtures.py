"""Pseudorange noise models: Gaussian, static M-estimators, adaptive GMM and MH-GMM (± MPMA).

All classes implement ``noise_models.PseudorangeNoise``.

``GaussianNoise``, ``RobustKernelNoise`` (any kernel of the table, the one-sided Cauchy
included): static, on the a-priori
σ; they ignore feedback.

``GMMNoise`` (after Pfeifer): every satellite keeps a sliding window of its residuals from the
solved estimates (``observe``), fitted by variational Bayesian EM (``vbgmm.VBGMM``, warm
started from the previous fit). It is a *max-mixture*: each pseudorange gets the Gaussian
component k maximising π_k N(ε; μ_k, σ_k²) of its current residual (shift μ_k, σ_k), so the
choice is re-made while the localizer iterates: the window solver re-makes it at every
Gauss–Newton step for every epoch of its window (each row carries all its components,
``noise_models.Switch.components``), the GTSAM solvers in their noise rounds; before the
first solve the dominant component is used. Until a satellite's window holds
``min_samples`` residuals it falls back to the receiver's shared mixture
(``shared_mixture.SharedMixture``: every pseudorange of the receiver, thousands of samples;
its components scaled by the a-priori σ), before that one exists to a Cauchy kernel on the
a-priori σ.

``MHGMMNoise``: the paper's multi-hypothesis model. Per pseudorange a discrete d:
d = 0 -> a robust kernel on the a-priori σ (no shift): the one-sided Cauchy at 80 % by default,
hard on long pseudoranges only (NLOS only delays), where the paper has the symmetric Cauchy
(``one_sided_efficiency=None``);
d = 1 -> Λ_k^{1/2}(ε − μ_k*), a Gaussian on the selected mixture component k* (the dominant
one by default), μ_k* = μ_k, or μ_k + Δμ with MPMA (``mpma.py``, Σ̃ = Δr²/9). d is chosen by
comparing the paper's pseudo-probabilities with the same normaliser |Λ|^{1/2}/(2π)^{1/2}:
p(ε|d=0) ∝ 1 − exp(−m²/2) and p(ε|d=1) ∝ exp(−m²/2), m² = Λ_k (ε − μ_k*)², so d = 1 exactly
when m² < 2 ln 2. While a satellite's window is short, the shared mixture's line-of-sight
component is its d = 1 hypothesis; once it is fitted, the per-satellite fit takes the shared
mixture as its prior (the prior variance of its components: the shared line-of-sight
variance at the window's a-priori σ, instead of the window's own MAD scale), so the
hypothesis selection and MPMA work on a component no narrower than the receiver's.

Why an alternation and not GTSAM's hybrid module: d is chosen DCSAM-style, alternating with
the continuous solve through the localizer's ``iterative`` loop (fix d from the current
residuals, re-solve, until no d changes). A ``HybridNonlinearFactor`` would need the
localizer to build hybrid factors with discrete keys and to switch to ``HybridSmoother``
(losing the native fixed-lag smoothers the online runs use), only Gaussian hypotheses
linearize inside it (the Cauchy one must be recast as a unit-noise factor with residual
sign(e)·√(2ρ(e))), and its mode choice weighs each hypothesis by its Gaussian normaliser,
not by the paper's pseudo-probability 1 − exp(−m²/2), which is no Gaussian. The alternation
keeps the contract at the noise-model level (one ``FactorNoise`` per pseudorange) and
reproduces the paper's rule exactly.
"""

from __future__ import annotations

import inspect
import math
from collections import deque

import numpy as np

from . import kernels as K
from .kernels import tuning_constant
from .mpma import mpma_inlier
from .noise_models import (EpochContext, FactorNoise, Kernel, PseudorangeNoise, Switch,
                           max_mixture_index)
from .registry import ONE_SIDED_KERNEL
from .shared_mixture import SharedMixture, SharedMixtureSettings
from .vbgmm import GMM1D, VBGMM

_D1_THRESHOLD = 2.0 * math.log(2.0)  # m² below which p(ε|d=1) > p(ε|d=0)
#: the MH-GMMs' d = 0 hypothesis (and guard before a fit): the one-sided Cauchy at this
#: efficiency (%), hard on long pseudoranges only, instead of the paper's symmetric Cauchy:
#: the lowest mean of both over the 22 drives of the default's choice among the symmetric
#: guard and one-sided 50-90 % (80-90 % all below the symmetric guard, none worse than
#: Gaussian on more drives; ``docs/localizer.md``, "The MH-GMMs' one-sided guard")
ONE_SIDED_GUARD_EFFICIENCY = 80.0


def _flag(name: str, value) -> bool:
    """A yes/no parameter, refused unless it is a bool (the string "False" is true)."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be true or false, got {value!r}")
    return bool(value)


class _Static(PseudorangeNoise):
    """A static model: the same kernel on the a-priori σ of every pseudorange."""

    kernel = Kernel()

    def factor_noise(self, ctx: EpochContext, residual_m: np.ndarray | None
                     ) -> list[FactorNoise]:
        k = self.kernel
        return [FactorNoise(float(s), 0.0, k) for s in np.asarray(ctx.sigma_m, np.float64)]


class GaussianNoise(_Static):
    """Plain Gaussian on the a-priori σ."""

    name = "gaussian"


class RobustKernelNoise(_Static):
    """A static robust kernel (``kernel``: a row of ``kernels.KERNEL_TABLE``, the one-sided
    Cauchy included) on the a-priori σ, its constant from ``efficiency`` (%) or given as
    ``c`` (``c2``: the second constant of a two-constant kernel, None: its default)."""

    def __init__(self, kernel: str, efficiency: float | None = 95, c: float | None = None,
                 name: str | None = None, c2: float | None = None):
        row = K.kernel(kernel)
        self.efficiency = efficiency
        self.c = float(c) if c is not None else row.constant(efficiency)
        self.c2 = row.second(c2)
        self.kernel = Kernel(kernel, self.c, self.c2)
        self.name = name or (f"{kernel}_{int(round(efficiency))}" if c is None
                             else f"{kernel}_c{self.c:g}")


class WindowedMixtures(PseudorangeNoise):
    """Per-satellite residual windows (``window`` samples) and their VB-GMM posteriors, refitted
    lazily every ``refit_every`` new residuals; ``cauchy_efficiency`` (%) sets the Cauchy
    fallback / d = 0 hypothesis, ``one_sided_efficiency`` (%, None: the paper's symmetric
    Cauchy) makes it the one-sided Cauchy of ``one_sided.py`` instead; ``fixed_zero`` pins
    one component at 0 m; ``sigma_floor`` bounds a component's σ from below by that multiple
    of the pseudorange's a-priori σ (0: no bound; a window of residuals from the solved
    estimate is narrower than the truth, since the estimate followed it); ``warm_max_iter``
    caps the EM iterations of a warm refit (None: run to convergence); ``shared``: the
    receiver's shared mixture as fallback and prior (None: the paper's model alone).
    ``tied`` (the default): the components are the shared mixture's, weighted by the
    satellite's window, and the satellite's own VB fit is not used, so its parameters
    (``min_samples``, ``n_components``, ``fixed_zero``, ``refit_every``, ``warm_max_iter``,
    ``vb``) are refused unless ``tied=False``.

    The satellites of an epoch that are due for a refit are fitted together
    (``VBGMM.fit_many``), and each posterior is copied into a padded table (weights, means,
    variances per component) so an epoch's components are gathered by one indexing step."""

    iterative = True
    ungated = True

    def __init__(self, window: int = 30, min_samples: int = 15, n_components: int = 3,
                 fixed_zero: bool = False, cauchy_efficiency: float = 85,
                 refit_every: int = 3, sigma_floor: float = 1.0, warm_max_iter: int | None = None,
                 vb: VBGMM | None = None, one_sided_efficiency: float | None = None,
                 shared: SharedMixtureSettings | None = SharedMixtureSettings(kind="mm",
                                                                               refit_every=5),
                 tied: bool = True, prior_strength: float = 10.0):
        if min_samples > window:
            raise ValueError(f"min_samples ({min_samples}) exceeds the window ({window})")
        if sigma_floor < 0:
            raise ValueError(f"sigma_floor must be >= 0, got {sigma_floor}")
        self.sigma_floor = float(sigma_floor)
        self.window = int(window)
        self.min_samples = int(min_samples)
        self.refit_every = max(1, int(refit_every))
        self.vb = vb or VBGMM(n_components=n_components, min_samples=min_samples,
                              fixed_means=(0.0,) if fixed_zero else (),
                              warm_max_iter=warm_max_iter)
        self.cauchy_c = tuning_constant("cauchy", cauchy_efficiency)
        self._one_sided = (None if one_sided_efficiency is None
                           else RobustKernelNoise(ONE_SIDED_KERNEL, one_sided_efficiency))
        self.shared = None if shared is None else SharedMixture(shared)
        self.tied = _flag("tied", tied)
        if self.tied and self.shared is None:
            raise ValueError("tied components need the shared mixture (shared=None given)")
        own_fit = {"min_samples": min_samples, "n_components": n_components,
                   "fixed_zero": fixed_zero, "refit_every": refit_every,
                   "warm_max_iter": warm_max_iter, "vb": vb}
        defaults = inspect.signature(WindowedMixtures.__init__).parameters
        unused = [name for name, value in own_fit.items() if value != defaults[name].default]
        if self.tied and unused:
            raise ValueError(f"{', '.join(unused)}: parameter(s) of the satellite's own VB fit, "
                             f"which tied components (the default) do not use; give them "
                             f"with tied=False")
        self.prior_strength = float(prior_strength)
        self.reset()

    def reset(self) -> None:
        """Forget every window and fit."""
        self._windows: dict[str, deque] = {}
        self._sigmas: dict[str, deque] = {}
        self._fits: dict[str, GMM1D | None] = {}
        self._new: dict[str, int] = {}
        self.motion_delta_m = 0.0
        self.n_fits = 0
        self._n_observed = 0
        self._components_cache = None
        if self.shared is not None:
            self.shared.reset()
        # row 0 of the table: "no usable fit" (fallback)
        self._row: dict[str, int] = {}
        k = max(1, self.vb.n_components)
        self._tab_ok = np.zeros(8, bool)
        self._tab_dom = np.zeros(8, np.int64)
        self._tab_nc = np.zeros(8, np.int64)
        self._tab_w = np.zeros((8, k))
        self._tab_m = np.zeros((8, k))
        self._tab_v = np.ones((8, k))

    def observe(self, ctx: EpochContext, residual_m: np.ndarray) -> None:
        res = np.asarray(residual_m, dtype=float)
        self._n_observed += 1
        for sv, r, sg in zip(ctx.sv_ids, res, ctx.sigma_m):
            if not np.isfinite(r):
                continue
            w = self._windows.get(sv)
            if w is None:
                w = self._windows[sv] = deque(maxlen=self.window)
                self._sigmas[sv] = deque(maxlen=self.window)
            w.append(float(r))
            self._sigmas[sv].append(float(sg))
            self._new[sv] = self._new.get(sv, 0) + 1
        if self.shared is not None:
            self.shared.add_epoch(ctx.time_gps_s, ctx.gnss, res, ctx.sigma_m)
        if ctx.motion_delta_m is not None and np.isfinite(ctx.motion_delta_m):
            self.motion_delta_m = float(ctx.motion_delta_m)

    def observe_window(self, times, gnss, sigma_m, residual_m) -> None:
        if self.shared is not None:
            self.shared.set_window(gnss, residual_m, sigma_m)

    def _prior_variance(self, sv: str) -> float | None:
        """The shared line-of-sight variance at the median a-priori σ of sv's window (m²)."""
        if self.shared is None:
            return None
        self.shared.refresh()
        mix = self.shared.mixture(self.shared.key_of(sv[:1]))
        if mix is None:
            return None
        los = int(np.argmin(np.abs(mix.means)))
        scale = float(np.median(self._sigmas[sv])) if mix.per_sigma else 1.0
        return float((mix.sds[los] * scale) ** 2)

    def _refresh(self, sv_ids) -> None:
        """Refit, together and warm started, every satellite of ``sv_ids`` that got
        ``refit_every`` new residuals (or any, before its first fit) and holds at least
        ``min_samples``."""
        due = []
        for sv in dict.fromkeys(sv_ids):
            n_new = self._new.get(sv, 0)
            if (n_new and (n_new >= self.refit_every or sv not in self._fits)
                    and len(self._windows[sv]) >= self.min_samples):
                due.append(sv)
        if not due:
            return
        xs = [np.fromiter(self._windows[sv], float, len(self._windows[sv])) for sv in due]
        prior = [self._prior_variance(sv) for sv in due]
        fits = self.vb.fit_many(xs, [self._fits.get(sv) for sv in due],
                                prior_variances=prior if any(v is not None for v in prior)
                                else None)
        for sv, g in zip(due, fits):
            self._new[sv] = 0
            self._fits[sv] = g
            self.n_fits += 1
            self._store(sv, g)

    def _store(self, sv: str, g: GMM1D | None) -> None:
        row = self._row.get(sv)
        if row is None:
            row = self._row[sv] = len(self._row) + 1
            if row >= self._tab_ok.size:
                grow = lambda a, fill: np.concatenate([a, np.full_like(a, fill)])  # noqa: E731
                self._tab_ok, self._tab_dom = grow(self._tab_ok, False), grow(self._tab_dom, 0)
                self._tab_nc = grow(self._tab_nc, 0)
                self._tab_w, self._tab_m = grow(self._tab_w, 0.0), grow(self._tab_m, 0.0)
                self._tab_v = grow(self._tab_v, 1.0)
        ok = g is not None and not self._degenerate(g)
        self._tab_ok[row] = ok
        if not ok:
            return
        k = g.n_components
        if k > self._tab_w.shape[1]:
            pad = k - self._tab_w.shape[1]
            self._tab_w = np.pad(self._tab_w, ((0, 0), (0, pad)))
            self._tab_m = np.pad(self._tab_m, ((0, 0), (0, pad)))
            self._tab_v = np.pad(self._tab_v, ((0, 0), (0, pad)), constant_values=1.0)
        self._tab_w[row] = 0.0
        self._tab_m[row] = 0.0
        self._tab_v[row] = 1.0
        self._tab_w[row, :k] = g.weights
        self._tab_m[row, :k] = g.means
        self._tab_v[row, :k] = g.variances
        self._tab_dom[row] = g.dominant
        self._tab_nc[row] = k

    def _gather(self, sv_ids):
        """Refresh the fits of ``sv_ids`` and return their table rows (0: no usable fit)."""
        self._refresh(sv_ids)
        get = self._row.get
        return np.fromiter((get(sv, 0) for sv in sv_ids), np.int64, len(sv_ids))

    def window_of(self, sv: str) -> tuple[np.ndarray, np.ndarray]:
        """The residuals (m) in satellite ``sv``'s window and their a-priori σ (m)."""
        w = self._windows.get(sv, ())
        return (np.fromiter(w, float, len(w)),
                np.fromiter(self._sigmas.get(sv, ()), float, len(w)))

    def mixture(self, sv: str) -> GMM1D | None:
        """The current posterior of satellite ``sv`` (refitted, warm, once ``refit_every`` new
        residuals arrived or at its first full window), or None while its window is shorter
        than ``min_samples``."""
        self._refresh([sv])
        return self._fits.get(sv)

    def learned_offset_m(self, ctx: EpochContext) -> np.ndarray:
        """The mean (m) of each pseudorange's dominant component (the bias its satellite's
        window holds most of the time); 0 where no mixture is fitted yet."""
        ok, w, means, _ = self.components(ctx)
        k = np.argmax(w, axis=1)
        return np.where(ok, means[np.arange(ctx.n), k], 0.0)

    def seed_noise(self) -> RobustKernelNoise:
        """The static model of the pass whose residuals seed the windows in batch (the
        Cauchy fallback)."""
        if self._one_sided is not None:
            return self._one_sided
        return RobustKernelNoise("cauchy", c=self.cauchy_c, name="cauchy_seed")

    def warmup_noise(self) -> RobustKernelNoise:
        """Online, the same static guard while the solver warms up: the windows then fill
        with the residuals of a robust (and innovation-gated) solution."""
        return self.seed_noise()

    def guard(self, sigma: float, hypothesis: int = 0) -> FactorNoise:
        """The robust guard on the a-priori σ (no fit yet, d = 0, or no component fits)."""
        if self._one_sided is not None:
            return FactorNoise(float(sigma), 0.0, self._one_sided.kernel, hypothesis)
        return FactorNoise(float(sigma), 0.0, Kernel("cauchy", self.cauchy_c), hypothesis)

    def _floored_var(self, var, sigma) -> np.ndarray:
        """Component variance(s) bounded below by (sigma_floor · a-priori σ)²."""
        return np.maximum(var, (self.sigma_floor * np.asarray(sigma, dtype=float)) ** 2)

    @staticmethod
    def _degenerate(g: GMM1D) -> bool:
        """A fit not to be trusted: no component or non-finite parameters."""
        return (g.n_components == 0 or not np.isfinite(g.means).all()
                or not (np.isfinite(g.variances) & (g.variances > 0)).all())

    def components(self, ctx: EpochContext):
        """The mixture each pseudorange of ``ctx`` is judged by, in metres: (ok (n,), weights,
        means, variances (n, K), padded with weight 0). Tied (default): the receiver's shared
        components scaled by the pseudorange's a-priori σ, weighted by its satellite's
        posterior weights -- the shared weights as a Dirichlet prior of ``prior_strength``
        samples, updated by the responsibilities of the satellite's window. Untied (the seed's
        model): the satellite's own VB fit, the shared mixture while its window is short."""
        key = (ctx.k, ctx.time_gps_s, ctx.n, self._n_observed,
               -1 if self.shared is None else self.shared.n_fits)
        if self._components_cache is not None and self._components_cache[0] == key:
            return self._components_cache[1]  # a noise round of the same epoch
        out = self._components(ctx)
        self._components_cache = (key, out)
        return out

    def _components(self, ctx: EpochContext):
        if not self.tied:
            rows = self._gather(ctx.sv_ids)
            ok = self._tab_ok[rows].copy()
            w, m, v = self._tab_w[rows], self._tab_m[rows], self._tab_v[rows]
            if ok.all() or self.shared is None:
                return ok, w, m, v
            sw, sm, sv_, sok = self._tied(ctx, use_window=False)
            fill = ~ok & sok
            kk = max(w.shape[1], sw.shape[1])
            pad = lambda a, c: np.pad(a, ((0, 0), (0, kk - a.shape[1])), constant_values=c)  # noqa: E731
            w, m, v, sw, sm, sv_ = (pad(w, 0.0), pad(m, 0.0), pad(v, 1.0), pad(sw, 0.0),
                                    pad(sm, 0.0), pad(sv_, 1.0))
            w[fill], m[fill], v[fill] = sw[fill], sm[fill], sv_[fill]
            return ok | fill, w, m, v
        sw, sm, sv_, sok = self._tied(ctx, use_window=True)
        return sok, sw, sm, sv_

    def _tied(self, ctx: EpochContext, use_window: bool):
        """Shared components per row (see ``components``); ok False where the shared
        mixture of the row's constellation is not fitted yet. The responsibilities of every
        window of the epoch are computed at once, per constellation."""
        n = ctx.n
        self.shared.refresh()
        sigma = np.asarray(ctx.sigma_m, float)
        groups = {}
        for g in np.unique(ctx.gnss):
            mix = self.shared.mixture(self.shared.key_of(str(g)))
            if mix is not None:
                groups[str(g)] = mix
        kk = max([1] + [mix.n_components for mix in groups.values()])
        ok = np.zeros(n, bool)
        w, mu, var = np.zeros((n, kk)), np.zeros((n, kk)), np.ones((n, kk))
        for g, mix in groups.items():
            rows = np.flatnonzero(ctx.gnss == g)
            K = mix.n_components
            scale = sigma[rows] if mix.per_sigma else np.ones(len(rows))
            weights = np.broadcast_to(mix.weights, (len(rows), K)).copy()
            if use_window:
                lens = np.array([len(self._windows.get(sv, ())) for sv in ctx.sv_ids[rows]])
                have = np.flatnonzero(lens > 0)
                if have.size:
                    sv_have = ctx.sv_ids[rows][have]
                    r = np.concatenate([np.fromiter(self._windows[sv], float) for sv in sv_have])
                    s_w = np.concatenate([np.fromiter(self._sigmas[sv], float)
                                          for sv in sv_have])
                    ll = mix.parts(r / (s_w if mix.per_sigma else 1.0))[2][:, :K]
                    resp = np.exp(ll - ll.max(axis=1, keepdims=True))
                    resp /= resp.sum(axis=1, keepdims=True)
                    starts = np.r_[0, np.cumsum(lens[have])[:-1]]
                    counts = np.add.reduceat(resp, starts, axis=0)
                    a = self.prior_strength
                    weights[have] = ((a * mix.weights + counts)
                                     / (a + lens[have])[:, None])
            ok[rows] = True
            w[rows, :K] = weights
            mu[rows, :K] = mix.means[None, :] * scale[:, None]
            var[rows, :K] = (mix.sds[None, :] * scale[:, None]) ** 2
        return w, mu, var, ok


class GMMNoise(WindowedMixtures):
    """Adaptive per-satellite GMM as a max-mixture (see the module docstring); ``gate_sigma``:
    a residual beyond that many σ of its chosen component gets the Cauchy guard instead (None:
    never), without which a wide outlier component pulls the solution away;
    ``window_rechoice``: in max-mixture mode every row carries all its components, so the
    window solver re-makes the choice at every step for every epoch of its window (False:
    the component chosen when the row was built is kept, only the gate re-decided)."""

    name = "gmm"

    def __init__(self, mode: str = "max_mixture", gate_sigma: float | None = 2.0,
                 window_rechoice: bool = True, **kw):
        if mode not in ("max_mixture", "dominant"):
            raise ValueError(f"mode must be 'max_mixture' or 'dominant', got '{mode}'")
        self.mode = mode
        self.window_rechoice = _flag("window_rechoice", window_rechoice)
        self.gate_sigma = None if gate_sigma is None else float(gate_sigma)
        super().__init__(**kw)

    def factor_noise(self, ctx: EpochContext, residual_m: np.ndarray | None
                     ) -> list[FactorNoise]:
        sigma = np.asarray(ctx.sigma_m, dtype=float)
        n = ctx.n
        ok, w, means, var = self.components(ctx)
        var = self._floored_var(var, sigma[:, None])
        nc = (w > 0).sum(axis=1)
        k = np.argmax(w, axis=1)
        res = None if residual_m is None else np.asarray(residual_m, dtype=float)
        sds = np.sqrt(var)
        if self.mode == "max_mixture":
            # the max-mixture's log(w_k / σ_k) on the floored components (padding: weight 0)
            with np.errstate(divide="ignore"):
                la = np.log(w) - np.log(sds)
            if res is not None:
                fin = np.isfinite(res)
                k[fin] = max_mixture_index(res[fin], la[fin], means[fin], sds[fin])
        i = np.arange(n)
        mu, sd = means[i, k], sds[i, k]
        gated = np.zeros(n, bool)
        if self.gate_sigma is not None and res is not None:
            # no component explains the residual: the Cauchy guard, not a wide Gaussian
            with np.errstate(invalid="ignore"):
                gated = np.abs(res - mu) > self.gate_sigma * sd
        m2 = np.inf if self.gate_sigma is None else self.gate_sigma ** 2
        rechoice = self.window_rechoice and self.mode == "max_mixture"
        out = []
        for j in range(n):
            if not ok[j]:
                out.append(self.guard(sigma[j]))
                continue
            g = self.guard(sigma[j], int(nc[j]))
            comps = (tuple(zip(la[j, w[j] > 0].tolist(), means[j, w[j] > 0].tolist(),
                               sds[j, w[j] > 0].tolist())) if rechoice else ())
            sw = Switch(float(mu[j]), float(sd[j]), m2, g.sigma_m, g.kernel, comps)
            if gated[j]:
                out.append(FactorNoise(g.sigma_m, 0.0, g.kernel, int(nc[j]), switch=sw))
            else:
                out.append(FactorNoise(float(sd[j]), float(mu[j]), Kernel(), int(k[j]),
                                       switch=sw))
        return out


class MHGMMNoise(WindowedMixtures):
    """The paper's multi-hypothesis GMM noise model, with or without MPMA.

    component: 'dominant' (the paper's k*, the largest weight) or 'max_likelihood'
    (k* maximising π_k N(ε; μ_k, σ_k²) of the current residual). one_sided_efficiency: the
    d = 0 hypothesis, the one-sided Cauchy at that efficiency (%; None: the paper's symmetric
    Cauchy at ``cauchy_efficiency``). d1_threshold: the squared whitened distance m² below
    which d = 1 (the paper's 2 ln 2, where p(ε|d=1) = p(ε|d=0) at p = ½). With MPMA the motion
    predicted into the epoch (``EpochContext.motion_delta_m``) sets Σ̃; at the start of a
    chain, the last motion observed.
    """

    def __init__(self, mpma: bool = False, component: str = "dominant",
                 one_sided_efficiency: float | None = ONE_SIDED_GUARD_EFFICIENCY,
                 d1_threshold: float = _D1_THRESHOLD, **kw):
        if component not in ("dominant", "max_likelihood"):
            raise ValueError(f"component must be 'dominant' or 'max_likelihood', got '{component}'")
        if not d1_threshold > 0:
            raise ValueError(f"d1_threshold must be > 0, got {d1_threshold}")
        self.d1_threshold = float(d1_threshold)
        self.mpma = _flag("mpma", mpma)
        self.component = component
        self.name = "mhgmm_mpma" if self.mpma else "mhgmm"
        super().__init__(one_sided_efficiency=one_sided_efficiency, **kw)

    def inlier_hypothesis(self, ctx: EpochContext, residual_m: np.ndarray | None):
        """The d = 1 hypothesis of each pseudorange of ``ctx``: (ok, mean μ (m), variance
        (m²), m², the paper's squared distance Λ_k (ε − μ*)², and ratio, the inlier's
        variance times Λ_k), ok False where no component is fitted yet or no residual is
        given. Λ_k is the selected component's precision, its variance floored by
        ``sigma_floor``; μ* its mean, with MPMA shifted by the MAP Δμ at ε. With MPMA the
        inlier is the MAP shift at its fixed point, N(μ_k, Λ_k⁻¹ + Σ̃) (``mpma.py``), so its
        own squared whitened residual is m² · ratio; without, N(μ_k, Λ_k⁻¹) and ratio 1."""
        if ctx.motion_delta_m is not None and np.isfinite(ctx.motion_delta_m):
            self.motion_delta_m = float(ctx.motion_delta_m)
        sigma = np.asarray(ctx.sigma_m, dtype=float)
        n = ctx.n
        ready, w, m, v = self.components(ctx)
        mu, var, ratio = np.zeros(n), sigma ** 2, np.ones(n)
        m2 = np.full(n, np.inf)
        if residual_m is None:
            return np.zeros(n, bool), mu, var, m2, ratio
        res = np.asarray(residual_m, dtype=float)
        k = np.argmax(w, axis=1)
        if self.component == "max_likelihood":
            sd_k = np.sqrt(v)
            with np.errstate(divide="ignore", invalid="ignore"):
                la = np.log(w) - np.log(sd_k)
            fin = np.isfinite(res)
            k = np.where(fin, max_mixture_index(res, la, m, sd_k), k)
        i = np.arange(n)
        ok = ready & np.isfinite(res)
        var_k = self._floored_var(v[i, k], sigma)
        mu = np.where(ok, m[i, k], 0.0)
        if self.mpma:
            m2_k, var_in = mpma_inlier(res, mu, var_k, self.motion_delta_m)
        else:
            m2_k, var_in = (res - mu) ** 2 / var_k, var_k
        m2 = np.where(ok, m2_k, np.inf)
        var = np.where(ok, var_in, var)
        ratio = np.where(ok, var / var_k, 1.0)
        return ok, mu, var, m2, ratio

    def factor_noise(self, ctx: EpochContext, residual_m: np.ndarray | None
                     ) -> list[FactorNoise]:
        sigma = np.asarray(ctx.sigma_m, dtype=float)
        n = ctx.n
        with_component, mu, var, m2, ratio = self.inlier_hypothesis(ctx, residual_m)
        d = (with_component & (m2 < self.d1_threshold)).astype(int)
        sd = np.sqrt(var)
        switch_m2 = self.d1_threshold * ratio  # the same test in the inlier's own whitening
        out = []
        for j in range(n):
            g = self.guard(sigma[j])
            sw = (Switch(float(mu[j]), float(sd[j]), float(switch_m2[j]), g.sigma_m, g.kernel)
                  if with_component[j] else None)
            if d[j] == 1:
                out.append(FactorNoise(float(sd[j]), float(mu[j]), Kernel(), 1, switch=sw))
            else:
                out.append(FactorNoise(g.sigma_m, 0.0, g.kernel, 0, switch=sw))
        return out
