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

import numpy as np
from scipy.special import digamma

_LN_2PI = float(np.log(2.0 * np.pi))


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

    def component_logpdf(self, x) -> np.ndarray:
        """log(π_k N(x; μ_k, σ_k²)) for every x (rows) and component (columns)."""
        x = np.asarray(x, dtype=float)[..., None]
        return (np.log(self.weights) - 0.5 * (_LN_2PI + np.log(self.variances))
                - 0.5 * (x - self.means) ** 2 / self.variances)

    def logpdf(self, x) -> np.ndarray:
        """Mixture log density at x (plug-in parameters)."""
        lp = self.component_logpdf(x)
        mx = lp.max(axis=-1, keepdims=True)
        return (mx + np.log(np.exp(lp - mx).sum(axis=-1, keepdims=True)))[..., 0]

    def most_likely(self, x) -> np.ndarray:
        """Index of the component maximising π_k N(x; μ_k, σ_k²) (the max-mixture choice)."""
        return np.argmax(self.component_logpdf(x), axis=-1)


@dataclass
class VBGMM:
    """Variational Bayesian EM for 1-D mixtures.

    n_components: components at a cold start; alpha0 < 1 lets unused components die out;
    beta0, m0, nu0, W0: Normal-Wishart prior (m0 None: the median; W0 None: 1/(ν0·s²) with s
    the MAD scale of x, i.e. the prior precision matches the bulk of the samples); fixed_means: a mean per component or NaN for a free one
    (e.g. (0.0,) pins the first component at 0); min_samples: fewer samples give None;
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
    tol: float = 1e-5
    prune_weight: float = 1e-2
    merge_penalty: float = 1.5
    min_variance: float = 1e-4

    # ------------------------------------------------------------------ helpers
    def _prior(self, x: np.ndarray) -> tuple[float, float]:
        m0 = float(np.median(x)) if self.m0 is None else float(self.m0)
        # a robust (MAD) scale: the sample variance of a window with outliers would make the
        # prior inflate the narrow line-of-sight component
        mad = 1.4826 * float(np.median(np.abs(x - np.median(x))))
        var = max(mad * mad, self.min_variance)
        W0 = 1.0 / (self.nu0 * var) if self.W0 is None else float(self.W0)
        return m0, W0

    def _fixed_vector(self, k: int) -> np.ndarray:
        f = np.full(k, np.nan)
        n = min(len(self.fixed_means), k)
        f[:n] = np.asarray(self.fixed_means[:n], dtype=float)
        return f

    def _init_resp(self, x: np.ndarray, warm: GMM1D | None) -> tuple[np.ndarray, np.ndarray]:
        """Initial responsibilities: from the warm-start posterior, else a hard split of the
        sorted samples into equal-count blocks (deterministic)."""
        if warm is not None and warm.n_components > 0:
            lp = warm.component_logpdf(x)
            lp -= lp.max(axis=1, keepdims=True)
            r = np.exp(lp)
            return r / r.sum(axis=1, keepdims=True), warm.fixed.copy()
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

    def _m_step(self, x, r, fixed, m0, W0):
        Nk = r.sum(axis=0) + 1e-12
        xbar = (r * x[:, None]).sum(axis=0) / Nk
        xbar = np.where(np.isfinite(fixed), fixed, xbar)
        Sk = (r * (x[:, None] - xbar) ** 2).sum(axis=0) / Nk
        alpha = self.alpha0 + Nk
        beta = np.where(np.isfinite(fixed), np.inf, self.beta0 + Nk)
        m = np.where(np.isfinite(fixed), fixed, (self.beta0 * m0 + Nk * xbar) / (self.beta0 + Nk))
        nu = self.nu0 + Nk
        # a pinned mean has no Normal part: its Gamma update has no prior-mean term
        spread = np.where(np.isfinite(fixed), 0.0,
                          self.beta0 * Nk / (self.beta0 + Nk) * (xbar - m0) ** 2)
        W_inv = 1.0 / W0 + Nk * Sk + spread
        W_inv = np.maximum(W_inv, nu * self.min_variance)
        return Nk, alpha, beta, m, nu, 1.0 / W_inv

    @staticmethod
    def _e_step(x, alpha, beta, m, nu, W):
        e_ln_pi = digamma(alpha) - digamma(alpha.sum())
        e_ln_lam = digamma(0.5 * nu) + np.log(2.0) + np.log(W)
        quad = 1.0 / beta + nu * W * (x[:, None] - m) ** 2
        ln_rho = e_ln_pi + 0.5 * e_ln_lam - 0.5 * _LN_2PI - 0.5 * quad
        ln_rho -= ln_rho.max(axis=1, keepdims=True)
        r = np.exp(ln_rho)
        return r / r.sum(axis=1, keepdims=True)

    def _merge(self, x, r, m, nu, W, fixed) -> tuple[np.ndarray, np.ndarray, bool]:
        """Merge the pair of components that a single Gaussian explains best, if the pair's
        extra log likelihood over one moment-matched Gaussian is below the BIC penalty
        (3/2) ln N_pair of its three extra parameters; responsibilities are summed."""
        var = 1.0 / (nu * W)
        k = m.size
        best, best_gain = None, np.inf
        for i in range(k):
            for j in range(i + 1, k):
                if np.isfinite(fixed[i]) and np.isfinite(fixed[j]):
                    continue
                rp = r[:, i] + r[:, j]
                n_pair = rp.sum()
                if n_pair < 2.0:
                    gain = -np.inf
                else:
                    wi = r[:, i].sum() / n_pair
                    li = np.log(max(wi, 1e-300)) - 0.5 * (np.log(var[i]) + (x - m[i]) ** 2 / var[i])
                    lj = (np.log(max(1.0 - wi, 1e-300))
                          - 0.5 * (np.log(var[j]) + (x - m[j]) ** 2 / var[j]))
                    l2 = np.logaddexp(li, lj)
                    pin = fixed[i] if np.isfinite(fixed[i]) else fixed[j]
                    mm = pin if np.isfinite(pin) else float((rp * x).sum() / n_pair)
                    vm = max(float((rp * (x - mm) ** 2).sum() / n_pair), self.min_variance)
                    l1 = -0.5 * (np.log(vm) + (x - mm) ** 2 / vm)
                    gain = float((rp * (l2 - l1)).sum()) - self.merge_penalty * np.log(n_pair)
                if gain < best_gain:
                    best, best_gain = (i, j), gain
        if best is None or best_gain >= 0.0:
            return r, fixed, False
        i, j = best
        keep, drop = (j, i) if np.isfinite(fixed[j]) else (i, j)
        r = r.copy()
        r[:, keep] += r[:, drop]
        sel = np.arange(k) != drop
        return r[:, sel], fixed[sel], True

    # ------------------------------------------------------------------ API
    def fit(self, x, warm_start: GMM1D | None = None) -> GMM1D | None:
        """Fit the mixture to the samples x (1-D); None when fewer than ``min_samples``.
        ``warm_start``: a previous posterior whose components initialise q."""
        x = np.asarray(x, dtype=float).ravel()
        x = x[np.isfinite(x)]
        if x.size < max(self.min_samples, 2):
            return None
        m0, W0 = self._prior(x)
        r, fixed = self._init_resp(x, warm_start)
        converged = False
        it = 0
        prev_nk = None
        for it in range(1, self.max_iter + 1):
            Nk, alpha, beta, m, nu, W = self._m_step(x, r, fixed, m0, W0)
            keep = Nk >= max(self.prune_weight * x.size, 1e-6)
            if not keep.all() and keep.any():
                r, fixed = r[:, keep], fixed[keep]
                r /= r.sum(axis=1, keepdims=True)
                prev_nk = None
                continue
            r_new = self._e_step(x, alpha, beta, m, nu, W)
            done = prev_nk is not None and np.max(np.abs(Nk - prev_nk)) < self.tol * x.size
            # two components splitting one mode converge slowly: try merging every 10 steps
            if done or it % 10 == 0:
                r_m, fixed, merged = self._merge(x, r_new, m, nu, W, fixed)
                if merged:
                    r, prev_nk = r_m, None
                    continue
                if done:
                    converged = True
                    r = r_new
                    break
            prev_nk = Nk
            r = r_new
        Nk, alpha, beta, m, nu, W = self._m_step(x, r, fixed, m0, W0)
        return GMM1D(weights=alpha / alpha.sum(), means=m, variances=1.0 / (nu * W),
                     alpha=alpha, beta=beta, nu=nu, W=W, fixed=fixed.copy(),
                     n_samples=int(x.size), n_iter=it, converged=converged)
