"""Gaussian-mixture factor rows: the max-mixture and the max-sum-mixture (after libRSF).

A 1-D mixture p(u) = sum_k w_k N(u; mu_k, s_k^2) of the whitened residual u (measured minus
modelled over the a-priori sigma, or metres with sigma = 1). With the scalings
a_k = w_k / s_k and the component errors e_k = (u - mu_k) / s_k, the negative log-likelihood
is -log sum_k a_k exp(-e_k^2 / 2) up to a constant. A least-squares solver needs it as a sum
of squared rows:

- **max-mixture** (Olson & Agarwal 2012; libRSF ``MaxMix``): the single most likely
  component k* = argmax_k a_k exp(-e_k^2/2); rows [e_k*, sqrt(-2 log(a_k*/a_max))]. The
  second row is constant in u (it only ranks the components), so the factor is a Gaussian on
  the chosen component: well conditioned, but its cost jumps where the choice switches.
- **max-sum-mixture** (Pfeifer et al.; libRSF ``MaxSumMix``, its default): rows
  [e_k*, sqrt(2 (log(N + D) - LSE(u)))] with LSE(u) = log sum_k a_k exp(-(e_k^2 - e_k*^2)/2),
  N = K a_max and D = 10 (libRSF's damping). The squared rows sum to the exact sum-mixture
  negative log-likelihood (plus a constant), so the cost is smooth; the first row is linear
  in u, and the second is bounded and varies slowly (LSE lies in [log a_k*, log N], far below
  log(N + D)), so far from every component the factor behaves like the Gaussian of its
  widest component instead of vanishing as a sum-mixture's gradient does.

``RowMixture.rows`` returns both rows and their derivatives d/du for any number of residuals
(vectorised over rows and components); ``local_gaussian`` the Gaussian that the GTSAM solvers
use in their place (the chosen component for the max-mixture, the Gauss-Newton quadratic of
the two rows for the max-sum-mixture).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .arrays import sum_first_as_last

#: libRSF's damping of the max-sum-mixture's non-linear row
DAMPING = 10.0
KINDS = ("mm", "msm")
_TINY = 1e-20


@dataclass(frozen=True)
class RowMixture:
    """A mixture of the whitened residual as factor rows (see the module docstring).

    weights, means, sds: (K,) component weights (sum 1), means and standard deviations in
    the units of the residual the rows take; kind: 'mm' (max-mixture) or 'msm'
    (max-sum-mixture); per_sigma: the rows take residuals over their a-priori sigma (True)
    or in metres (False)."""

    weights: np.ndarray
    means: np.ndarray
    sds: np.ndarray
    kind: str = "msm"
    per_sigma: bool = True
    #: density of a flat outlier component (0: none): a residual it explains best has no
    #: linear row and a bounded cost, so its influence vanishes far from every component
    floor: float = 0.0

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"mixture kind must be one of {KINDS}, got '{self.kind}'")
        w, m, s = (np.asarray(a, np.float64) for a in (self.weights, self.means, self.sds))
        if not (w.ndim == m.ndim == s.ndim == 1 and w.size == m.size == s.size >= 1):
            raise ValueError("weights, means and sds must be 1-D arrays of one length >= 1")
        if not (np.isfinite(w).all() and np.isfinite(m).all() and np.isfinite(s).all()
                and (w > 0).all() and (s > 0).all()):
            raise ValueError("mixture parameters must be finite with positive weights and sds")
        object.__setattr__(self, "weights", w / w.sum())
        object.__setattr__(self, "means", m)
        object.__setattr__(self, "sds", s)

    @property
    def n_components(self) -> int:
        return int(self.weights.size)

    @cached_property
    def log_scaling(self) -> np.ndarray:
        """log a_k = log(w_k / s_k) (and log of the floor's density, last, when it has one)."""
        la = np.log(self.weights) - np.log(self.sds)
        return np.append(la, np.log(self.floor)) if self.floor > 0 else la

    def parts_by_component(self, u):
        """(u, e, ll) stored component-major, (K[+1], *u.shape): component errors e_k (the
        floor's: 0) and log a_k - e_k^2 / 2, the unnormalised log-likelihood of each residual
        under each component, every broadcast along the long residual axis."""
        u = np.asarray(u, np.float64)
        col = (-1,) + (1,) * u.ndim
        e = (u[None] - self.means.reshape(col)) / self.sds.reshape(col)
        if self.floor > 0:
            e = np.concatenate([e, np.zeros((1,) + u.shape)])
        ll = self.log_scaling.reshape(col) - 0.5 * e * e
        return u, e, ll

    def parts(self, u):
        """``parts_by_component`` with the components last, (*u.shape, K[+1]): views."""
        u, e, ll = self.parts_by_component(u)
        return u, np.moveaxis(e, 0, -1), np.moveaxis(ll, 0, -1)

    def best(self, u, gaussian_only: bool = False) -> np.ndarray:
        """Index of the most likely component of each residual (K: the floor), or of the
        most likely Gaussian one."""
        ll = self.parts_by_component(u)[2]
        return np.argmax(ll[:self.n_components] if gaussian_only else ll, axis=0)

    def nll(self, u) -> np.ndarray:
        """-log sum_k a_k exp(-e_k^2/2): the sum-mixture cost (msm) or -max_k of it (mm)."""
        _, _, ll = self.parts_by_component(u)
        mx = ll.max(axis=0)
        if self.kind == "mm":
            return -mx
        return -(mx + np.log(sum_first_as_last(np.exp(ll - mx))))

    def rows(self, u) -> tuple[np.ndarray, np.ndarray]:
        """(e, de): the two factor rows (n, 2) of each residual and their derivatives d/du
        (computed component-major; sums over the components rounded as over the last axis
        of the (n, K) arrays, ``arrays.sum_first_as_last``)."""
        u, e, ll = self.parts_by_component(u)
        n = u.shape[0]
        i = np.arange(n)
        k = np.argmax(ll, axis=0)
        sds = np.append(self.sds, np.inf) if self.floor > 0 else self.sds
        s_k = sds[k]
        e1 = e[k, i]
        d1 = 1.0 / s_k   # 0 where the floor is the best
        la = self.log_scaling
        if self.kind == "mm":
            e2 = np.sqrt(np.maximum(-2.0 * (la[k] - la.max()), _TINY))
            d2 = np.zeros(n)
        else:
            rel = -0.5 * (e * e - (e1 * e1)[None, :])             # (K, n), 0 at k*
            z = la[:, None] + rel
            zmax = z.max(axis=0)
            p = np.exp(z - zmax)
            total = sum_first_as_last(p)
            lse = np.log(total) + zmax
            p /= total
            big_n = la.size * np.exp(la.max())
            arg = np.maximum(2.0 * (np.log(big_n + DAMPING) - lse), _TINY)
            e2 = np.sqrt(arg)
            # d rel_k / du = -e_k / s_k + e_k* / s_k*
            drel = -e / sds[:, None] + (e1 / s_k)[None, :]
            d_lse = sum_first_as_last(p * drel)
            d2 = -d_lse / e2
        rows, de = np.empty((n, 2)), np.empty((n, 2))
        rows[:, 0], rows[:, 1] = e1, e2
        de[:, 0], de[:, 1] = d1, d2
        return rows, de

    def local_gaussian(self, u) -> tuple[np.ndarray, np.ndarray]:
        """(shift, sd) per residual: the Gaussian N(u; shift, sd^2) standing in for the rows
        at u in a solver that only takes Gaussian factors -- the chosen component (mm), or the
        Gauss-Newton quadratic of the two rows (msm: sd = 1/sqrt(J^T J), shift = u - J^T e /
        J^T J)."""
        u = np.asarray(u, np.float64)
        if self.kind == "mm" and self.floor <= 0:
            k = self.best(u)
            return self.means[k], self.sds[k]
        e, d = self.rows(u)
        h = np.maximum((d * d).sum(axis=1), 1e-12)  # 0 on the floor: no information
        g = (d * e).sum(axis=1)
        return u - g / h, 1.0 / np.sqrt(h)

    def without_offset(self, min_weight_factor: float = 0.8) -> RowMixture:
        """The mixture shifted so that its line-of-sight component has mean 0: the component
        of lowest mean among those weighing at least ``min_weight_factor`` / K (NLOS and
        multipath only lengthen a pseudorange; libRSF's ``removeOffset``). A common offset of
        every pseudorange is the receiver clock's to absorb, not the error model's."""
        heavy = self.weights >= min_weight_factor / self.n_components
        los = int(np.flatnonzero(heavy)[np.argmin(self.means[heavy])])
        return RowMixture(self.weights, self.means - self.means[los], self.sds, self.kind,
                          self.per_sigma, self.floor)

