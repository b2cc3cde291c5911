"""One-sided ("lower") Cauchy kernel: robust mainly against pseudoranges measured too long.

NLOS reception and multipath only delay a signal, so a pseudorange longer than modelled is
suspect while a shorter one is not. The kernel is a Cauchy with constant ``c_long`` for long
pseudoranges and ``c_short`` for short ones (whitened residual e = measured − modelled, in σ):

    w(e) = 1 / (1 + e²/c²),   ρ(e) = c²/2 · ln(1 + e²/c²),   c = c_long if e > 0 else c_short.

Efficiency. ψ is not odd, so under unit Gaussian residuals E[ψ(Z − δ)] = 0 has a root δ ≠ 0:
a common shift of every pseudorange, which the receiver clock absorbs (it moves no position).
The asymptotic relative efficiency is taken at that shift,
eff = (E[ψ'(Z − δ)])² / E[ψ(Z − δ)²], and ``tuning_constant`` solves it for ``c_long`` with
``c_short`` held at the symmetric Cauchy's 95 % constant (short gross errors, e.g. a clock
glitch, stay bounded). The variants ``lcauchy_80 … lcauchy_50`` span the range where it pays:
the long side must be much harder than the symmetric kernels' 80 % (c = 1.14).
"""

from __future__ import annotations

import math
from functools import lru_cache

import gtsam
import numpy as np
from scipy import integrate, optimize

from .kernels import tuning_constant as symmetric_constant
from .registry import ONE_SIDED_EFFICIENCIES
from .registry import ONE_SIDED_KERNEL as NAME

_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)


def short_constant() -> float:
    """c_short: the symmetric Cauchy's 95 % constant."""
    return symmetric_constant("cauchy", 95)


def _c(e, c_long: float, c_short: float):
    return np.where(np.asarray(e, dtype=float) > 0, c_long, c_short)


def weight(e, c_long: float, c_short: float) -> np.ndarray:
    """IRLS weight of the signed whitened residual e (measured − modelled, σ)."""
    e = np.asarray(e, dtype=float)
    u = e / _c(e, c_long, c_short)
    return 1.0 / (1.0 + u * u)


def loss(e, c_long: float, c_short: float) -> np.ndarray:
    e = np.asarray(e, dtype=float)
    c = _c(e, c_long, c_short)
    return 0.5 * c * c * np.log1p((e / c) ** 2)


def psi(e, c_long: float, c_short: float) -> np.ndarray:
    return weight(e, c_long, c_short) * np.asarray(e, dtype=float)


def dpsi(e, c_long: float, c_short: float) -> np.ndarray:
    e = np.asarray(e, dtype=float)
    u2 = (e / _c(e, c_long, c_short)) ** 2
    return (1.0 - u2) / (1.0 + u2) ** 2


def _gauss_mean(f, shift: float) -> float:
    """E[f(Z − shift)], Z ~ N(0, 1), split at the kink z = shift."""
    g = lambda z: float(f(z - shift)) * _INV_SQRT_2PI * math.exp(-0.5 * z * z)  # noqa: E731
    return (integrate.quad(g, -np.inf, shift, limit=200)[0]
            + integrate.quad(g, shift, np.inf, limit=200)[0])


def clock_shift(c_long: float, c_short: float) -> float:
    """δ (σ) with E[ψ(Z − δ)] = 0: the common shift the receiver clock takes up."""
    if math.isclose(c_long, c_short):
        return 0.0
    f = lambda d: _gauss_mean(lambda z: psi(z, c_long, c_short), d)  # noqa: E731
    return float(optimize.brentq(f, -10.0, 10.0, xtol=1e-12))


def efficiency(c_long: float, c_short: float) -> float:
    """Asymptotic relative efficiency at unit Gaussian residuals, at the clock shift δ."""
    d = clock_shift(c_long, c_short)
    e_dpsi = _gauss_mean(lambda z: dpsi(z, c_long, c_short), d)
    e_psi2 = _gauss_mean(lambda z: psi(z, c_long, c_short) ** 2, d)
    return e_dpsi * e_dpsi / e_psi2


@lru_cache(maxsize=None)
def tuning_constant(eff_pct: float) -> float:
    """c_long reaching ``eff_pct`` % efficiency with c_short = ``short_constant()``."""
    eff = eff_pct / 100.0 if eff_pct > 1.0 else float(eff_pct)
    cs = short_constant()
    f = lambda c: efficiency(c, cs) - eff  # noqa: E731
    lo, hi = 0.02, cs
    if not (f(lo) < 0 < f(hi)):
        raise ValueError(f"efficiency {eff:.3f} is not reachable by the one-sided Cauchy with "
                         f"c_short = {cs:.4f} (range {f(lo) + eff:.3f} .. {f(hi) + eff:.3f})")
    return float(optimize.brentq(f, lo, hi, xtol=1e-10))


def mestimator(c_long: float, c_short: float):
    """A GTSAM ``mEstimator.Custom`` of the kernel.

    GTSAM hands the kernel the whitened right-hand side of the linearised factor, which for
    ``PseudorangeFactor`` (error = modelled − measured) is measured − modelled: a long (NLOS)
    pseudorange arrives positive. Scalar reweighting keeps the sign (Block: its norm)."""
    cl, cs = float(c_long), float(c_short)

    def w(e):
        c = cl if e > 0 else cs
        return 1.0 / (1.0 + (e / c) ** 2)

    def rho(e):
        c = cl if e > 0 else cs
        return 0.5 * c * c * math.log1p((e / c) ** 2)

    return gtsam.noiseModel.mEstimator.Custom(
        w, rho, gtsam.noiseModel.mEstimator.Base.ReweightScheme.Scalar, NAME)


@lru_cache(maxsize=4096)
def _robust_cached(c_long: float, c_short: float, sigma_m: float):
    return gtsam.noiseModel.Robust.Create(mestimator(c_long, c_short),
                                          gtsam.noiseModel.Isotropic.Sigma(1, sigma_m))


def robust_noise(c_long: float, c_short: float, sigma_m: float):
    """1-D one-sided Cauchy noise model on an isotropic σ (m), shared per (c, σ to 1 cm):
    each object carries Python callbacks, so fewer distinct objects are cheaper."""
    if not sigma_m > 0:
        raise ValueError(f"sigma_m must be positive, got {sigma_m}")
    return _robust_cached(round(float(c_long), 9), round(float(c_short), 9),
                          max(round(float(sigma_m), 2), 1e-2))
