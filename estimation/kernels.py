"""The six M-estimator kernels under study, in GTSAM's conventions, and their tuning constants.

Conventions (``gtsam.noiseModel.mEstimator``, checked against ``.weight(e)`` / ``.loss(e)``
for the whitened residual e; w = ψ(e)/e, ψ = ρ'):

=========  =======================================  ==============================
kernel     ρ(e)                                     w(e)
=========  =======================================  ==============================
fair       c²(|e|/c − ln(1 + |e|/c))                 1 / (1 + |e|/c)
cauchy     c²/2 · ln(1 + e²/c²)                      1 / (1 + e²/c²)
gm         c² e² / (2 (c² + e²))                     c⁴ / (c² + e²)²
welsch     c²/2 · (1 − exp(−e²/c²))                  exp(−e²/c²)
huber      e²/2 if |e| ≤ c else c|e| − c²/2          1 if |e| ≤ c else c/|e|
tukey      c²/6 (1 − (1 − e²/c²)³) if |e| ≤ c        (1 − e²/c²)² if |e| ≤ c
           else c²/6                                 else 0
=========  =======================================  ==============================

The tuning constant c of a kernel at a given asymptotic relative efficiency solves
eff(c) = (E[ψ'(Z)])² / E[ψ(Z)²] = target, Z ~ N(0, 1), by quadrature and Brent's method.
Fair and Huber tend to the L1 efficiency 2/π ≈ 63.7 % as c → 0, so lower targets have no
solution for them.
"""

from __future__ import annotations

import math
from functools import lru_cache

import gtsam
import numpy as np
from scipy import integrate, optimize

from .registry import EFFICIENCIES, KERNELS


_GTSAM_CLASS = {
    "fair": "Fair",
    "cauchy": "Cauchy",
    "gm": "GemanMcClure",
    "welsch": "Welsch",
    "huber": "Huber",
    "tukey": "Tukey",
}


def _check(kernel: str) -> None:
    if kernel not in _GTSAM_CLASS:
        raise ValueError(f"unknown kernel '{kernel}'; valid: {', '.join(KERNELS)}")


def weight(kernel: str, e, c: float) -> np.ndarray:
    """IRLS weight w(e) = ψ(e)/e of the whitened residual e (vectorised)."""
    _check(kernel)
    e = np.abs(np.asarray(e, dtype=float))
    u = e / c
    if kernel == "fair":
        return 1.0 / (1.0 + u)
    if kernel == "cauchy":
        return 1.0 / (1.0 + u * u)
    if kernel == "gm":
        return 1.0 / (1.0 + u * u) ** 2
    if kernel == "welsch":
        return np.exp(-u * u)
    if kernel == "huber":
        return np.where(e <= c, 1.0, c / np.maximum(e, c))
    return np.where(e <= c, (1.0 - u * u) ** 2, 0.0)  # tukey


def loss(kernel: str, e, c: float) -> np.ndarray:
    """The kernel ρ(e) of the whitened residual e (vectorised)."""
    _check(kernel)
    e = np.abs(np.asarray(e, dtype=float))
    u = e / c
    c2 = c * c
    if kernel == "fair":
        return c2 * (u - np.log1p(u))
    if kernel == "cauchy":
        return 0.5 * c2 * np.log1p(u * u)
    if kernel == "gm":
        return 0.5 * c2 * u * u / (1.0 + u * u)
    if kernel == "welsch":
        return 0.5 * c2 * (1.0 - np.exp(-u * u))
    if kernel == "huber":
        return np.where(e <= c, 0.5 * e * e, c * e - 0.5 * c2)
    return np.where(e <= c, c2 / 6.0 * (1.0 - (1.0 - np.minimum(u, 1.0) ** 2) ** 3), c2 / 6.0)


def psi(kernel: str, e, c: float) -> np.ndarray:
    """Influence function ψ(e) = ρ'(e) = w(e)·e."""
    e = np.asarray(e, dtype=float)
    return weight(kernel, e, c) * e


def dpsi(kernel: str, e, c: float) -> np.ndarray:
    """Derivative ψ'(e), analytic (vectorised; one-sided at Huber's/Tukey's break point)."""
    _check(kernel)
    e = np.abs(np.asarray(e, dtype=float))
    u = e / c
    if kernel == "fair":
        return 1.0 / (1.0 + u) ** 2
    if kernel == "cauchy":
        return (1.0 - u * u) / (1.0 + u * u) ** 2
    if kernel == "gm":
        return (1.0 - 3.0 * u * u) / (1.0 + u * u) ** 3
    if kernel == "welsch":
        return (1.0 - 2.0 * u * u) * np.exp(-u * u)
    if kernel == "huber":
        return np.where(e <= c, 1.0, 0.0)
    return np.where(e <= c, (1.0 - u * u) * (1.0 - 5.0 * u * u), 0.0)  # tukey


_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)


def efficiency(kernel: str, c: float) -> float:
    """Asymptotic relative efficiency (E[ψ'])² / E[ψ²] at unit-variance Gaussian residuals."""
    _check(kernel)

    def gauss_mean(f) -> float:
        # symmetric integrands: twice the half line, split at the break point c of
        # Huber/Tukey so quad never straddles a kink
        g = lambda z: float(f(z)) * _INV_SQRT_2PI * math.exp(-0.5 * z * z)  # noqa: E731
        if kernel in ("huber", "tukey"):
            total = integrate.quad(g, 0.0, c, limit=200)[0]
            total += integrate.quad(g, c, np.inf, limit=200)[0]
        else:
            total = integrate.quad(g, 0.0, np.inf, limit=200)[0]
        return 2.0 * total

    e_dpsi = gauss_mean(lambda z: dpsi(kernel, z, c))
    e_psi2 = gauss_mean(lambda z: psi(kernel, z, c) ** 2)
    return e_dpsi * e_dpsi / e_psi2


def _as_fraction(eff: float) -> float:
    return eff / 100.0 if eff > 1.0 else float(eff)


@lru_cache(maxsize=None)
def _solve_constant(kernel: str, eff: float) -> float:
    f = lambda c: efficiency(kernel, c) - eff  # noqa: E731
    lo, hi = 1e-3, 50.0
    if f(lo) > 0 or f(hi) < 0:
        raise ValueError(f"efficiency {eff:.4f} is not reachable by kernel '{kernel}' "
                         f"(efficiency at c={lo}: {f(lo) + eff:.4f})")
    return float(optimize.brentq(f, lo, hi, xtol=1e-10, rtol=1e-12))


def tuning_constant(kernel: str, efficiency: float) -> float:
    """Tuning constant c of ``kernel`` reaching ``efficiency`` (95 or 0.95 both mean 95 %),
    derived once per (kernel, efficiency) and cached."""
    _check(kernel)
    eff = _as_fraction(efficiency)
    if not 0.0 < eff < 1.0:
        raise ValueError(f"efficiency must lie in (0, 1) or (0, 100) %, got {efficiency}")
    return _solve_constant(kernel, round(eff, 10))


def constants_table() -> dict[str, dict[int, float]]:
    """{kernel: {efficiency %: c}} for the six kernels at 95/90/85/80 %."""
    return {k: {e: tuning_constant(k, e) for e in EFFICIENCIES} for k in KERNELS}


def mestimator(kernel: str, c: float):
    """The GTSAM ``mEstimator`` object of ``kernel`` with constant ``c``."""
    _check(kernel)
    return getattr(gtsam.noiseModel.mEstimator, _GTSAM_CLASS[kernel]).Create(float(c))


@lru_cache(maxsize=4096)
def _robust_cached(kernel: str, c: float, sigma_m: float):
    return gtsam.noiseModel.Robust.Create(mestimator(kernel, c),
                                          gtsam.noiseModel.Isotropic.Sigma(1, sigma_m))


def robust_noise(kernel: str, c: float, sigma_m: float):
    """1-D robust noise model: ``kernel`` with constant c on an isotropic σ (metres).
    Objects are shared per (kernel, c, σ rounded to 1 mm)."""
    _check(kernel)
    if not sigma_m > 0:
        raise ValueError(f"sigma_m must be positive, got {sigma_m}")
    return _robust_cached(kernel, round(float(c), 9), max(round(float(sigma_m), 3), 1e-3))


@lru_cache(maxsize=4096)
def _gauss_cached(sigma_m: float):
    return gtsam.noiseModel.Isotropic.Sigma(1, sigma_m)


def gaussian_noise(sigma_m: float):
    """1-D Gaussian noise model (σ in metres, shared per σ rounded to 1 mm)."""
    if not sigma_m > 0:
        raise ValueError(f"sigma_m must be positive, got {sigma_m}")
    return _gauss_cached(max(round(float(sigma_m), 3), 1e-3))
