"""The robust kernels, one table row each: weight, loss, ψ', GTSAM form, efficiency, constant.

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
lcauchy    the Cauchy with c = c_long for e > 0 and c₂ = c_short for e ≤ 0 (``one_sided.py``)
=========  =======================================  ==============================

The tuning constant c of a kernel at a given asymptotic relative efficiency solves
eff(c) = (E[ψ'(Z − δ)])² / E[ψ(Z − δ)²] = target, Z ~ N(0, 1), by quadrature and Brent's
method; δ = 0 for a symmetric kernel, and for a one-sided one the root of E[ψ(Z − δ)] = 0 (a
common shift of every pseudorange, which the receiver clock absorbs). Fair and Huber tend to
the L1 efficiency 2/π ≈ 63.7 % as c → 0, so lower targets have no solution for them. A
kernel's second constant c₂ is used by the one-sided kernel only (default: the symmetric
Cauchy's 95 % constant, ``short_constant``).

Adding a kernel: one ``KernelRow`` in ``KERNEL_TABLE`` (its elementwise functions and its
GTSAM form) and one ``registry.KernelInfo`` line (its name, text and efficiencies); the
conformance suite (``tests/estimation/test_kernel_table.py``) checks every row.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Callable

import gtsam
import numpy as np
from scipy import integrate, optimize

from . import one_sided
from .registry import EFFICIENCIES, KERNEL_NAMES, KERNELS

Elementwise = Callable[[np.ndarray, float, float], np.ndarray]


def _abs_u(e, c):
    e = np.abs(np.asarray(e, dtype=float))
    return e, e / c


def _fair_w(e, c, c2=0.0):
    return 1.0 / (1.0 + _abs_u(e, c)[1])


def _fair_rho(e, c, c2=0.0):
    _, u = _abs_u(e, c)
    return c * c * (u - np.log1p(u))


def _fair_dpsi(e, c, c2=0.0):
    return 1.0 / (1.0 + _abs_u(e, c)[1]) ** 2


def _cauchy_w(e, c, c2=0.0):
    return 1.0 / (1.0 + _abs_u(e, c)[1] ** 2)


def _cauchy_rho(e, c, c2=0.0):
    return 0.5 * c * c * np.log1p(_abs_u(e, c)[1] ** 2)


def _cauchy_dpsi(e, c, c2=0.0):
    u2 = _abs_u(e, c)[1] ** 2
    return (1.0 - u2) / (1.0 + u2) ** 2


def _gm_w(e, c, c2=0.0):
    return 1.0 / (1.0 + _abs_u(e, c)[1] ** 2) ** 2


def _gm_rho(e, c, c2=0.0):
    u2 = _abs_u(e, c)[1] ** 2
    return 0.5 * c * c * u2 / (1.0 + u2)


def _gm_dpsi(e, c, c2=0.0):
    u2 = _abs_u(e, c)[1] ** 2
    return (1.0 - 3.0 * u2) / (1.0 + u2) ** 3


def _welsch_w(e, c, c2=0.0):
    return np.exp(-_abs_u(e, c)[1] ** 2)


def _welsch_rho(e, c, c2=0.0):
    return 0.5 * c * c * (1.0 - np.exp(-_abs_u(e, c)[1] ** 2))


def _welsch_dpsi(e, c, c2=0.0):
    u2 = _abs_u(e, c)[1] ** 2
    return (1.0 - 2.0 * u2) * np.exp(-u2)


def _huber_w(e, c, c2=0.0):
    a, _ = _abs_u(e, c)
    return np.where(a <= c, 1.0, c / np.maximum(a, c))


def _huber_rho(e, c, c2=0.0):
    a, _ = _abs_u(e, c)
    return np.where(a <= c, 0.5 * a * a, c * a - 0.5 * c * c)


def _huber_dpsi(e, c, c2=0.0):
    return np.where(_abs_u(e, c)[0] <= c, 1.0, 0.0)


def _tukey_w(e, c, c2=0.0):
    a, u = _abs_u(e, c)
    return np.where(a <= c, (1.0 - u * u) ** 2, 0.0)


def _tukey_rho(e, c, c2=0.0):
    a, u = _abs_u(e, c)
    return np.where(a <= c, c * c / 6.0 * (1.0 - (1.0 - np.minimum(u, 1.0) ** 2) ** 3),
                    c * c / 6.0)


def _tukey_dpsi(e, c, c2=0.0):
    a, u = _abs_u(e, c)
    return np.where(a <= c, (1.0 - u * u) * (1.0 - 5.0 * u * u), 0.0)


def _gtsam_class(cls: str):
    """The GTSAM form of a symmetric kernel: ``mEstimator.<cls>.Create(c)``."""
    return lambda c, c2=0.0: getattr(gtsam.noiseModel.mEstimator, cls).Create(float(c))


@dataclass(frozen=True)
class KernelRow:
    """One robust kernel: its IRLS weight w(e), loss ρ(e) and ψ'(e) of the whitened residual
    e for constants (c, c₂) (vectorised), its GTSAM ``mEstimator`` for (c, c₂), the points
    where ψ' jumps (for the quadrature), whether it is one-sided (its efficiency taken at
    the clock shift), and the bracket its constant is searched in."""

    name: str
    weight: Elementwise
    loss: Elementwise
    dpsi: Elementwise
    gtsam: Callable[[float, float], object]
    kinks: Callable[[float], tuple[float, ...]] = lambda c: ()
    one_sided: bool = False
    bracket: tuple[float, float] = (1e-3, 50.0)

    def second(self, c2: float | None) -> float:
        """c₂ as given, else the default (the one-sided short side; 0 otherwise)."""
        if c2 is not None:
            return float(c2)
        return short_constant() if self.one_sided else 0.0

    def psi(self, e, c: float, c2: float | None = None) -> np.ndarray:
        """Influence function ψ(e) = ρ'(e) = w(e)·e."""
        e = np.asarray(e, dtype=float)
        return self.weight(e, c, self.second(c2)) * e

    def shift(self, c: float, c2: float | None = None) -> float:
        """δ (σ) with E[ψ(Z − δ)] = 0: the common shift the receiver clock takes up (0 for
        a symmetric kernel)."""
        c2 = self.second(c2)
        if not self.one_sided or math.isclose(c, c2):
            return 0.0
        f = lambda d: _gauss_mean(lambda z: self.psi(z, c, c2), d, ())  # noqa: E731
        return float(optimize.brentq(f, -10.0, 10.0, xtol=1e-12))

    def efficiency(self, c: float, c2: float | None = None) -> float:
        """Asymptotic relative efficiency (E[ψ'])² / E[ψ²] at unit Gaussian residuals (at the
        clock shift for a one-sided kernel)."""
        c2 = self.second(c2)
        d = self.shift(c, c2)
        kinks = self.kinks(c) if not self.one_sided else ()
        e_dpsi = _gauss_mean(lambda z: self.dpsi(z, c, c2), d, kinks)
        e_psi2 = _gauss_mean(lambda z: self.psi(z, c, c2) ** 2, d, kinks)
        return e_dpsi * e_dpsi / e_psi2

    def constant(self, efficiency: float) -> float:
        """The constant c reaching ``efficiency`` (95 or 0.95 both mean 95 %), cached."""
        eff = efficiency / 100.0 if efficiency > 1.0 else float(efficiency)
        if not 0.0 < eff < 1.0:
            raise ValueError(f"efficiency must lie in (0, 1) or (0, 100) %, got {efficiency}")
        return _solve_constant(self.name, round(eff, 10))

    def mestimator(self, c: float, c2: float | None = None):
        """The GTSAM ``mEstimator`` of this kernel."""
        return self.gtsam(float(c), self.second(c2))


_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)


def _gauss_mean(f, shift: float, kinks: tuple[float, ...]) -> float:
    """E[f(Z − shift)], Z ~ N(0, 1), split where the integrand has a kink (at z = shift for
    the one-sided kernels, at ±c + shift for Huber and Tukey)."""
    g = lambda z: float(f(z - shift)) * _INV_SQRT_2PI * math.exp(-0.5 * z * z)  # noqa: E731
    cuts = sorted({shift, *(shift + k for k in kinks), *(shift - k for k in kinks)})
    edges = [-np.inf, *cuts, np.inf]
    return sum(integrate.quad(g, a, b, limit=200)[0] for a, b in zip(edges[:-1], edges[1:]))


#: the table: one row per kernel of ``registry.KERNEL_INFO``
KERNEL_TABLE: dict[str, KernelRow] = {r.name: r for r in (
    KernelRow("fair", _fair_w, _fair_rho, _fair_dpsi, _gtsam_class("Fair")),
    KernelRow("cauchy", _cauchy_w, _cauchy_rho, _cauchy_dpsi, _gtsam_class("Cauchy")),
    KernelRow("gm", _gm_w, _gm_rho, _gm_dpsi, _gtsam_class("GemanMcClure")),
    KernelRow("welsch", _welsch_w, _welsch_rho, _welsch_dpsi, _gtsam_class("Welsch")),
    KernelRow("huber", _huber_w, _huber_rho, _huber_dpsi, _gtsam_class("Huber"),
              kinks=lambda c: (c,)),
    KernelRow("tukey", _tukey_w, _tukey_rho, _tukey_dpsi, _gtsam_class("Tukey"),
              kinks=lambda c: (c,)),
    KernelRow(one_sided.NAME, one_sided.weight, one_sided.loss, one_sided.dpsi,
              one_sided.mestimator, one_sided=True, bracket=(0.02, None)),
)}


def kernel(name: str) -> KernelRow:
    """The table row of kernel ``name`` (ValueError naming the valid ones)."""
    try:
        return KERNEL_TABLE[name]
    except KeyError:
        raise ValueError(f"unknown kernel '{name}'; valid: {', '.join(KERNEL_NAMES)}"
                         ) from None


@lru_cache(maxsize=None)
def _solve_constant(name: str, eff: float) -> float:
    row = kernel(name)
    lo, hi = row.bracket
    if hi is None:  # the one-sided kernel: up to its short side (symmetric there)
        hi = short_constant()
    f = lambda c: row.efficiency(c) - eff  # noqa: E731
    f_lo, f_hi = f(lo), f(hi)
    if not (f_lo < 0 < f_hi or (f_lo <= 0 and f_hi >= 0)):
        raise ValueError(f"efficiency {eff:.4f} is not reachable by kernel '{name}' "
                         f"(efficiency {f_lo + eff:.4f} .. {f_hi + eff:.4f} for c in "
                         f"[{lo:g}, {hi:g}])")
    return float(optimize.brentq(f, lo, hi, xtol=1e-10, rtol=1e-12))


@lru_cache(maxsize=None)
def short_constant() -> float:
    """c₂ of the one-sided kernel: the symmetric Cauchy's 95 % constant (short gross errors,
    e.g. a clock glitch, stay bounded)."""
    return tuning_constant("cauchy", 95)


# ------------------------------------------------------------------ by name (the table's face)

def weight(name: str, e, c: float, c2: float | None = None) -> np.ndarray:
    """IRLS weight w(e) = ψ(e)/e of the whitened residual e (vectorised)."""
    row = kernel(name)
    return row.weight(e, c, row.second(c2))


def loss(name: str, e, c: float, c2: float | None = None) -> np.ndarray:
    """The kernel ρ(e) of the whitened residual e (vectorised)."""
    row = kernel(name)
    return row.loss(e, c, row.second(c2))


def psi(name: str, e, c: float, c2: float | None = None) -> np.ndarray:
    """Influence function ψ(e) = ρ'(e) = w(e)·e."""
    return kernel(name).psi(e, c, c2)


def dpsi(name: str, e, c: float, c2: float | None = None) -> np.ndarray:
    """Derivative ψ'(e), analytic (vectorised; one-sided at Huber's/Tukey's break point)."""
    row = kernel(name)
    return row.dpsi(e, c, row.second(c2))


def efficiency(name: str, c: float, c2: float | None = None) -> float:
    """Asymptotic relative efficiency of kernel ``name`` with constants (c, c₂)."""
    return kernel(name).efficiency(c, c2)


def clock_shift(name: str, c: float, c2: float | None = None) -> float:
    """The clock shift δ of kernel ``name`` (0 for a symmetric one)."""
    return kernel(name).shift(c, c2)


def tuning_constant(name: str, efficiency: float) -> float:
    """Tuning constant c of kernel ``name`` reaching ``efficiency`` (95 or 0.95 both mean
    95 %), derived once per (kernel, efficiency) and cached."""
    return kernel(name).constant(efficiency)


def constants_table() -> dict[str, dict[int, float]]:
    """{kernel: {efficiency %: c}} for the six symmetric kernels at 95/90/85/80 %."""
    return {k: {e: tuning_constant(k, e) for e in EFFICIENCIES} for k in KERNELS}


def mestimator(name: str, c: float, c2: float | None = None):
    """The GTSAM ``mEstimator`` object of kernel ``name`` with constants (c, c₂)."""
    return kernel(name).mestimator(c, c2)


@lru_cache(maxsize=4096)
def _robust_cached(name: str, c: float, c2: float, sigma_m: float):
    return gtsam.noiseModel.Robust.Create(kernel(name).gtsam(c, c2),
                                          gtsam.noiseModel.Isotropic.Sigma(1, sigma_m))


def robust_noise(name: str, c: float, sigma_m: float, c2: float | None = None):
    """1-D robust noise model: kernel ``name`` with constants (c, c₂) on an isotropic σ (m).
    Objects are shared per (kernel, c, c₂, σ rounded to 1 mm; to 1 cm for a kernel with
    Python callbacks, the one-sided one: fewer distinct objects are cheaper)."""
    row = kernel(name)
    if not sigma_m > 0:
        raise ValueError(f"sigma_m must be positive, got {sigma_m}")
    nd = 2 if row.one_sided else 3
    return _robust_cached(name, round(float(c), 9), round(row.second(c2), 9),
                          max(round(float(sigma_m), nd), 10.0 ** -nd))


@lru_cache(maxsize=4096)
def _gauss_cached(sigma_m: float):
    return gtsam.noiseModel.Isotropic.Sigma(1, sigma_m)


def gaussian_noise(sigma_m: float):
    """1-D Gaussian noise model (σ in metres, shared per σ rounded to 1 mm)."""
    if not sigma_m > 0:
        raise ValueError(f"sigma_m must be positive, got {sigma_m}")
    return _gauss_cached(max(round(float(sigma_m), 3), 1e-3))
