"""Variational Bayesian EM for a 1-D Gaussian mixture (Bishop, PRML ch. 10.2), in numpy.

Model: π ~ Dir(α0); per component λ_k ~ Gamma(ν0/2, rate 1/(2 W0)) (the 1-D Wishart) and
μ_k | λ_k ~ N(m0, (β0 λ_k)⁻¹); x_n | z_n = k ~ N(μ_k, λ_k⁻¹). The factorised posterior
q(π) q(μ, λ) keeps the same conjugate forms (α_k, β_k, m_k, ν_k, W_k).

Extras used for residual windows: a minimum sample count before a fit is trusted, pruning of
components that lost their responsibility, merging of near-identical components, warm start
from a previous window's posterior, and components whose mean is pinned (e.g. at 0 m: the
line-of-sight mode), for which q(λ_k) alone is learned.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.special import digamma

from .arrays import sum_first_as_last

_LN_2PI = float(np.log(2.0 * np.pi))


def _by_component(a: np.ndarray) -> np.ndarray:
    """A per-set, per-component array [S, K] as [K, S, 1], to broadcast over samples."""
    return a.T[:, :, None]


@dataclass(frozen=True)
class GMM1D:
    """A fitted 1-D mixture posterior. ``weights`` E[π_k], ``means`` m_k (units of the data),
    ``variances`` 1/E[λ_k]; the raw posterior parameters (alpha, beta, m, nu, W) allow a warm
    start; ``fixed`` marks components whose mean was pinned."""

    weights: np.ndarray
    means: np.ndarray
    variances: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    nu: np.ndarray
    W: np.ndarray
    fixed: np.ndarray
    n_samples: int
    n_iter: int
    converged: bool

    @property
    def n_components(self) -> int:
        return int(self.weights.size)

    @property
    def precisions(self) -> np.ndarray:
        """E[λ_k] = ν_k W_k."""
        return 1.0 / self.variances

    @property
    def dominant(self) -> int:
        """Index of the component with the largest weight."""
        return int(np.argmax(self.weights))

    def component_logpdf_by_component(self, x) -> np.ndarray:
        """log(π_k N(x; μ_k, σ_k²)) stored component-major: (K, *x.shape), every broadcast
        along the long sample axis."""
        x = np.asarray(x, dtype=float)
        col = (-1,) + (1,) * x.ndim
        const = np.log(self.weights) - 0.5 * (_LN_2PI + np.log(self.variances))
        return (const.reshape(col)
                - 0.5 * (x[None] - self.means.reshape(col)) ** 2 / self.variances.reshape(col))

    def component_logpdf(self, x) -> np.ndarray:
        """The same values for every x (rows) and component (columns): a view of
        ``component_logpdf_by_component``."""
        return np.moveaxis(self.component_logpdf_by_component(x), 0, -1)

    def logpdf(self, x) -> np.ndarray:
        """Mixture log density at x (plug-in parameters)."""
        lp = self.component_logpdf_by_component(x)
        mx = lp.max(axis=0)
        return mx + np.log(sum_first_as_last(np.exp(lp - mx)))

    def most_likely(self, x) -> np.ndarray:
        """Index of the component maximising π_k N(x; μ_k, σ_k²) (the max-mixture choice)."""
        return np.argmax(self.component_logpdf_by_component(x), axis=0)

    def with_component(self, weight: float, mean: float, variance: float) -> GMM1D:
        """This posterior with one more (free) component of the given weight, mean and
        variance, the other weights scaled to make room: the warm start of an incremental
        fit, which lets a new mode of the data grow a component of its own."""
        w = np.append(self.weights * (1.0 - weight), weight)
        return GMM1D(weights=w, means=np.append(self.means, mean),
                     variances=np.append(self.variances, variance),
                     alpha=np.append(self.alpha, weight * self.n_samples),
                     beta=np.append(self.beta, 1.0), nu=np.append(self.nu, 1.0),
                     W=np.append(self.W, 1.0 / variance), fixed=np.append(self.fixed, np.nan),
                     n_samples=self.n_samples, n_iter=0, converged=False)

    def without_smallest(self) -> GMM1D:
        """This posterior less its lightest component (weights renormalised)."""
        keep = np.argsort(self.weights)[1:]
        keep.sort()
        w = self.weights[keep]
        return GMM1D(weights=w / w.sum(), means=self.means[keep],
                     variances=self.variances[keep], alpha=self.alpha[keep],
                     beta=self.beta[keep], nu=self.nu[keep], W=self.W[keep],
                     fixed=self.fixed[keep], n_samples=self.n_samples, n_iter=self.n_iter,
                     converged=self.converged)


@dataclass
class VBGMM:
    """Variational Bayesian EM for 1-D mixtures.

    n_components: components at a cold start; alpha0 < 1 lets unused components die out;
    beta0, m0, nu0, W0: Normal-Wishart prior (m0 None: the median; W0 None: 1/(ν0·s²) with s
    the MAD scale of x, i.e. the prior precision matches the bulk of the samples);
    fixed_means: a mean per component or NaN for a free one (e.g. (0.0,) pins the first
    component at 0); min_samples: fewer samples give None;
    prune_weight: components with less expected mass than this fraction are dropped;
    merge_penalty: two components are merged when one Gaussian explains their samples to
    within merge_penalty·ln(N_pair) in log likelihood (1.5: the BIC of three parameters).
    """

    n_components: int = 3
    alpha0: float = 1e-2
    beta0: float = 1e-3
    m0: float | None = None
    nu0: float = 1.0
    W0: float | None = None
    fixed_means: tuple[float, ...] = ()
    min_samples: int = 10
    max_iter: int = 200
    #: cap for a warm-started fit (None: ``max_iter``): a window refitted every few epochs
    #: continues from the last posterior, so its EM goes on across refits
    warm_max_iter: int | None = None
    tol: float = 1e-5
    prune_weight: float = 1e-2
    merge_penalty: float = 1.5
    min_variance: float = 1e-4

    # ------------------------------------------------------------------ helpers
    def _prior_many(self, X: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per row of the NaN-padded X: m0 (the median unless set) and W0 (1/(ν0·s²), s the
        MAD scale, unless set). A robust scale: the sample variance of a window with outliers
        would make the prior inflate the narrow line-of-sight component."""
        rows = np.arange(X.shape[0])
        lo, hi = (n - 1) // 2, n // 2

        def median(a):  # NaN sorts last, so the first n entries of a sorted row are the data
            a = np.sort(a, axis=1)
            return 0.5 * (a[rows, lo] + a[rows, hi])

        med = median(X)
        mad = 1.4826 * median(np.abs(X - med[:, None]))
        var = np.maximum(mad * mad, self.min_variance)
        m0 = med if self.m0 is None else np.full(X.shape[0], float(self.m0))
        W0 = 1.0 / (self.nu0 * var) if self.W0 is None else np.full(X.shape[0], float(self.W0))
        return m0, W0

    def _m_step_many(self, XK, R, fixed, m0, W0):
        """Conjugate updates per set and component ([S, K]); padded rows carry R = 0. XK:
        the (zero-padded) samples repeated per component, [S, N, K] like R."""
        pinned = np.isfinite(fixed)
        Nk = R.sum(axis=1) + 1e-12
        xbar = (R * XK).sum(axis=1) / Nk
        xbar = np.where(pinned, fixed, xbar)
        dev = XK - xbar[:, None, :]
        np.multiply(dev, dev, out=dev)
        dev *= R
        Sk = dev.sum(axis=1) / Nk
        m0 = m0[:, None]
        alpha = self.alpha0 + Nk
        beta = np.where(pinned, np.inf, self.beta0 + Nk)
        m = np.where(pinned, fixed, (self.beta0 * m0 + Nk * xbar) / (self.beta0 + Nk))
        nu = self.nu0 + Nk
        # a pinned mean has no Normal part: its Gamma update has no prior-mean term
        spread = np.where(pinned, 0.0, self.beta0 * Nk / (self.beta0 + Nk) * (xbar - m0) ** 2)
        W_inv = 1.0 / W0[:, None] + Nk * Sk + spread
        W_inv = np.maximum(W_inv, nu * self.min_variance)
        return Nk, alpha, beta, m, nu, 1.0 / W_inv

    @staticmethod
    def _e_step_many(X0, valid, act, alpha, beta, m, nu, W):
        """Responsibilities [S, N, K]: zero for inactive components and padded rows."""
        e_ln_pi = digamma(alpha) - digamma(np.where(act, alpha, 0.0).sum(axis=1))[:, None]
        e_ln_lam = digamma(0.5 * nu) + np.log(2.0) + np.log(W)
        const = e_ln_pi + 0.5 * e_ln_lam - 0.5 * _LN_2PI
        # ln rho = const - (1/beta + nu W (x - m)^2) / 2, built component-major ([K, S, N]:
        # every broadcast along the long sample axis) and returned sample-major
        per_k = _by_component
        r = X0[None, :, :] - per_k(m)
        np.multiply(r, r, out=r)
        r *= per_k(nu * W)
        r += per_k(1.0 / beta)
        r *= 0.5
        np.subtract(per_k(const), r, out=r)
        if not act.all():
            np.copyto(r, -np.inf, where=~per_k(act))
        r -= r.max(axis=0)
        np.exp(r, out=r)
        r /= sum_first_as_last(r)
        r *= valid[None, :, :]
        return np.ascontiguousarray(r.transpose(1, 2, 0))

    def _merge_many(self, X0, valid, R, m, nu, W, fixed, act, which) -> np.ndarray:
        """For each set in ``which``: merge the pair of components that a single Gaussian
        explains best, if the pair's extra log likelihood over one moment-matched Gaussian is
        below the BIC penalty (3/2) ln N_pair of its three extra parameters; responsibilities
        are summed. Edits R, act in place; returns which sets merged."""
        S, _, K = R.shape
        var = 1.0 / (nu * W)
        pinned = np.isfinite(fixed)
        pairs = [(i, j) for i in range(K) for j in range(i + 1, K)]
        if not pairs:
            return np.zeros(S, bool)
        gains = np.full((S, len(pairs)), np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            for p, (i, j) in enumerate(pairs):
                ok = which & act[:, i] & act[:, j] & ~(pinned[:, i] & pinned[:, j])
                if not ok.any():
                    continue
                ri, rj = R[:, :, i], R[:, :, j]
                rp = ri + rj
                n_pair = rp.sum(axis=1)
                wi = (ri.sum(axis=1) / n_pair)[:, None]
                vi, vj = var[:, i, None], var[:, j, None]
                li = (np.log(np.maximum(wi, 1e-300))
                      - 0.5 * (np.log(vi) + (X0 - m[:, i, None]) ** 2 / vi))
                lj = (np.log(np.maximum(1.0 - wi, 1e-300))
                      - 0.5 * (np.log(vj) + (X0 - m[:, j, None]) ** 2 / vj))
                l2 = np.logaddexp(li, lj)
                pin = np.where(pinned[:, i], fixed[:, i], fixed[:, j])
                mm = np.where(np.isfinite(pin), pin, (rp * X0).sum(axis=1) / n_pair)[:, None]
                vm = np.maximum((rp * (X0 - mm) ** 2).sum(axis=1) / n_pair,
                                self.min_variance)[:, None]
                l1 = -0.5 * (np.log(vm) + (X0 - mm) ** 2 / vm)
                gain = (np.where(valid, rp * (l2 - l1), 0.0)).sum(axis=1) \
                    - self.merge_penalty * np.log(n_pair)
                gain = np.where(n_pair < 2.0, -np.inf, gain)
                gains[:, p] = np.where(ok & ~np.isnan(gain), gain, np.inf)
        best = np.argmin(gains, axis=1)
        merged = gains[np.arange(S), best] < 0.0
        for s in np.flatnonzero(merged):
            i, j = pairs[best[s]]
            keep, drop = (j, i) if pinned[s, j] else (i, j)
            R[s, :, keep] += R[s, :, drop]
            R[s, :, drop] = 0.0
            act[s, drop] = False
        return merged

    def _fixed_vector(self, k: int) -> np.ndarray:
        f = np.full(k, np.nan)
        n = min(len(self.fixed_means), k)
        f[:n] = np.asarray(self.fixed_means[:n], dtype=float)
        return f

    def _init_resp(self, x: np.ndarray, warm: GMM1D | None) -> tuple[np.ndarray, np.ndarray]:
        """Initial responsibilities: from the warm-start posterior, else a hard split of the
        sorted samples into equal-count blocks (deterministic)."""
        if warm is not None and warm.n_components > 0:
            # component-major (K, n), every broadcast along the samples; the same values
            lp = warm.component_logpdf_by_component(x)
            lp -= lp.max(axis=0)
            np.exp(lp, out=lp)
            lp /= sum_first_as_last(lp)
            return np.ascontiguousarray(lp.T), warm.fixed.copy()
        k = max(1, min(self.n_components, x.size // 2))
        fixed = self._fixed_vector(k)
        ranks = np.argsort(np.argsort(x, kind="stable"), kind="stable")
        block = np.minimum(ranks * k // x.size, k - 1)
        r = np.full((x.size, k), 1e-3)
        r[np.arange(x.size), block] = 1.0
        if np.isfinite(fixed).any():
            # a pinned component starts with the samples nearest its mean
            for j in np.flatnonzero(np.isfinite(fixed)):
                d = np.abs(x - fixed[j])
                near = d <= np.quantile(d, 1.0 / k)
                r[near] = 1e-3
                r[near, j] = 1.0
        return r / r.sum(axis=1, keepdims=True), fixed

    # ------------------------------------------------------------------ API
    def fit(self, x, warm_start: GMM1D | None = None) -> GMM1D | None:
        """Fit the mixture to the samples x (1-D); None when fewer than ``min_samples``.
        ``warm_start``: a previous posterior whose components initialise q."""
        return self.fit_many([x], [warm_start])[0]

    def fit_many(self, xs: Sequence, warm_starts: Sequence[GMM1D | None] | None = None,
                 prior_variances: Sequence[float | None] | None = None) -> list[GMM1D | None]:
        """Fit one mixture per sample set in ``xs`` (e.g. one residual window per satellite)
        at once: the sets are padded into an [S, N] array and the EM runs in lock step, each
        set with its own prior, pruning, merging and convergence test, so every result is
        the one ``fit`` alone would give. None for sets shorter than ``min_samples``.
        ``prior_variances``: per set, the variance the Wishart prior expects of a component
        (W0 = 1/(nu0 v)) instead of the set's own MAD scale (None entries keep it)."""
        warm_starts = list(warm_starts) if warm_starts is not None else [None] * len(xs)
        priors = list(prior_variances) if prior_variances is not None else [None] * len(xs)
        if len(warm_starts) != len(xs) or len(priors) != len(xs):
            raise ValueError(f"{len(xs)} sample sets but {len(warm_starts)} warm starts and "
                             f"{len(priors)} prior variances")
        clean = []
        for x in xs:
            x = np.asarray(x, dtype=float).ravel()
            clean.append(x[np.isfinite(x)])
        out: list[GMM1D | None] = [None] * len(clean)
        idx = [i for i, x in enumerate(clean) if x.size >= max(self.min_samples, 2)]
        if not idx:
            return out
        fits = self._fit_padded([clean[i] for i in idx], [warm_starts[i] for i in idx],
                                [priors[i] for i in idx])
        for i, g in zip(idx, fits):
            out[i] = g
        return out

    # ------------------------------------------------------------------ batched EM
    def _fit_padded(self, xs: list[np.ndarray], warms: list[GMM1D | None],
                    priors: list[float | None]) -> list[GMM1D]:
        S = len(xs)
        n = np.array([x.size for x in xs])
        N = int(n.max())
        X = np.full((S, N), np.nan)
        for s, x in enumerate(xs):
            X[s, :x.size] = x
        valid = np.isfinite(X)
        X0 = np.where(valid, X, 0.0)
        m0, W0 = self._prior_many(X, n)
        for s, v in enumerate(priors):
            if v is not None and self.W0 is None and v > 0:
                W0[s] = 1.0 / (self.nu0 * max(float(v), self.min_variance))

        inits = [self._init_resp(x, w) for x, w in zip(xs, warms)]
        K = max(r.shape[1] for r, _ in inits)
        R = np.zeros((S, N, K))
        fixed = np.full((S, K), np.nan)
        act = np.zeros((S, K), bool)
        for s, (r, f) in enumerate(inits):
            R[s, :n[s], :r.shape[1]] = r
            fixed[s, :f.size] = f
            act[s, :r.shape[1]] = True
        XK = np.ascontiguousarray(np.broadcast_to(X0[:, :, None], R.shape))

        cap = self.max_iter if self.warm_max_iter is None else min(self.warm_max_iter,
                                                                    self.max_iter)
        limit = np.array([cap if (w is not None and w.n_components > 0) else self.max_iter
                          for w in warms])
        running = np.ones(S, bool)
        converged = np.zeros(S, bool)
        n_iter = np.zeros(S, np.int64)
        prev_nk = np.zeros((S, K))
        has_prev = np.zeros(S, bool)
        thr = np.maximum(self.prune_weight * n, 1e-6)
        for it in range(1, self.max_iter + 1):
            running &= n_iter < limit
            if not running.any():
                break
            n_iter[running] = it
            Nk, alpha, beta, m, nu, W = self._m_step_many(XK, R, fixed, m0, W0)
            keep = act & (Nk >= thr[:, None])
            prune = running & (keep != act).any(axis=1) & keep.any(axis=1)
            if prune.any():
                act[prune] = keep[prune]
                Rp = R[prune] * act[prune][:, None, :]
                tot = Rp.sum(axis=2)
                # a sample whose whole responsibility sat on the pruned components is shared
                # evenly among the kept ones (the next E-step re-assigns it), not 0/0
                lost = valid[prune] & (tot <= 0.0)
                if lost.any():
                    even = act[prune] / act[prune].sum(axis=1, keepdims=True)
                    Rp = np.where(lost[..., None], even[:, None, :], Rp)
                    tot = np.where(lost, 1.0, tot)
                R[prune] = Rp / np.where(valid[prune], tot, 1.0)[..., None]
                has_prev[prune] = False
            step = running & ~prune
            if not step.any():
                continue
            R_new = self._e_step_many(X0, valid, act, alpha, beta, m, nu, W)
            dnk = np.where(act, np.abs(Nk - prev_nk), 0.0).max(axis=1)
            done = step & has_prev & (dnk < self.tol * n)
            merged = np.zeros(S, bool)
            try_merge = done if it % 10 else step
            if try_merge.any():
                merged = self._merge_many(X0, valid, R_new, m, nu, W, fixed, act, try_merge)
            finish = done & ~merged
            converged |= finish
            upd = step & ~finish
            # sets that merged restart their convergence test; the rest remember their Nk
            has_prev[upd] = ~merged[upd]
            prev_nk[upd] = Nk[upd]
            if step.all():
                R = R_new
            else:
                R[step] = R_new[step]
            running &= ~finish
        Nk, alpha, beta, m, nu, W = self._m_step_many(XK, R, fixed, m0, W0)
        out = []
        for s in range(S):
            a = act[s]
            al = alpha[s, a]
            out.append(GMM1D(weights=al / al.sum(), means=m[s, a],
                             variances=1.0 / (nu[s, a] * W[s, a]),
                             alpha=al, beta=beta[s, a], nu=nu[s, a], W=W[s, a],
                             fixed=fixed[s, a].copy(), n_samples=int(n[s]), n_iter=int(n_iter[s]),
                             converged=bool(converged[s])))
        return out
