"""One-sided ("lower") Cauchy kernel: robust mainly against pseudoranges measured too long.

NLOS reception and multipath only delay a signal, so a pseudorange longer than modelled is
suspect while a shorter one is not. The kernel is a Cauchy with constant ``c_long`` for long
pseudoranges and ``c_short`` for short ones (whitened residual e = measured − modelled, in σ):

    w(e) = 1 / (1 + e²/c²),   ρ(e) = c²/2 · ln(1 + e²/c²),   c = c_long if e > 0 else c_short.

Efficiency. ψ is not odd, so under unit Gaussian residuals E[ψ(Z − δ)] = 0 has a root δ ≠ 0:
a common shift of every pseudorange, which the receiver clock absorbs (it moves no position).
The asymptotic relative efficiency is taken at that shift,
eff = (E[ψ'(Z − δ)])² / E[ψ(Z − δ)²], and the kernel table (``kernels.KERNEL_TABLE``, the
row ``lcauchy``) solves it for ``c_long`` with ``c_short`` held at the symmetric Cauchy's
95 % constant (``kernels.short_constant``). The variants ``lcauchy_80 … lcauchy_50`` span
the range where it pays: the long side must be much harder than the symmetric kernels' 80 %
(c = 1.14). This module holds the kernel's elementwise functions and its GTSAM form.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np

from .registry import ONE_SIDED_KERNEL as NAME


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
