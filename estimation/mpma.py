"""Maximum Posterior Mean Augmentation (MPMA): the motion-induced shift of a mixture mode.

A residual ε is explained by the dominant mode N(μ_k + Δμ, Λ_k⁻¹) whose mean may have moved
by Δμ ~ N(0, Σ̃) since the window was fitted, Σ̃ = Δr²/9 (so that |Δμ| ≤ Δr with 99.7 %
probability, Δr the distance driven since the previous epoch). The MAP shift minimises
L(Δμ) = Λ_k (ε − μ_k − Δμ)² + Δμ² / Σ̃, whose closed form is
Δμ = Λ_k Σ̃ (ε − μ_k) / (1 + Λ_k Σ̃).

The shift depends on the residual, so a factor built with it is right only at the estimate
whose residual it was computed at. Re-computed at each new estimate until nothing moves, the
factor Λ_k (ε − μ_k − Δμ)² has its minimum where Λ_k (ε − μ_k) / (1 + Λ_k Σ̃) balances the
other factors, which is the minimum of the Gaussian N(μ_k, Λ_k⁻¹ + Σ̃) of the unshifted mean:
the MAP shift at its fixed point is Δμ marginalised (:func:`mpma_variance`). The noise model
builds that factor, so a solver that stops re-choosing after a few rounds (or when the
hypotheses stop changing, while the shift still would) never leaves the shift at the
residual of the prediction; the paper's hypothesis test is unchanged
(``MHGMMNoise``: m² = Λ_k (ε − μ_k − Δμ)², i.e. Λ_k (ε − μ_k)² / (1 + Λ_k Σ̃)²).
"""

from __future__ import annotations

import numpy as np


def motion_variance(motion_delta_m) -> np.ndarray:
    """Σ̃ = Δr²/9 (m²) from the distance moved between epochs (m)."""
    d = np.asarray(motion_delta_m, dtype=float)
    return d * d / 9.0


def mpma_loss(delta_mu, residual_m, mean_m, precision, motion_delta_m) -> np.ndarray:
    """The MAP loss L(Δμ) (dimensionless) of the paper (negative log posterior, constants
    dropped, times 2)."""
    s = motion_variance(motion_delta_m)
    r = np.asarray(residual_m, dtype=float) - mean_m - delta_mu
    return precision * r * r + np.asarray(delta_mu, dtype=float) ** 2 / s


def mpma_shift(residual_m, mean_m, precision, motion_delta_m) -> np.ndarray:
    """MAP mean shift Δμ (m), vectorised: Λ Σ̃ (ε − μ) / (1 + Λ Σ̃); zero when the vehicle
    did not move."""
    s = motion_variance(motion_delta_m)
    g = np.asarray(precision, dtype=float) * s
    return g * (np.asarray(residual_m, dtype=float) - mean_m) / (1.0 + g)


def mpma_mean(residual_m, mean_m, precision, motion_delta_m) -> np.ndarray:
    """The augmented mean μ* = μ_k + Δμ (m)."""
    return np.asarray(mean_m, dtype=float) + mpma_shift(residual_m, mean_m, precision,
                                                        motion_delta_m)


def mpma_variance(variance_m2, motion_delta_m) -> np.ndarray:
    """The variance (m²) of the MAP-shifted mode at its fixed point: Λ_k⁻¹ + Σ̃."""
    return np.asarray(variance_m2, dtype=float) + motion_variance(motion_delta_m)


def mpma_inlier(residual_m, mean_m, variance_m2, motion_delta_m):
    """(m², variance (m²)) of the MAP-shifted mode N(μ_k, Λ_k⁻¹) at ``residual_m``: the
    paper's squared distance Λ_k (ε − μ_k − Δμ)² that its hypothesis test reads, and the
    variance of the shift's fixed point, Λ_k⁻¹ + Σ̃ (:func:`mpma_variance`), its factor's."""
    var = np.asarray(variance_m2, dtype=float)
    shifted = mpma_mean(residual_m, mean_m, 1.0 / var, motion_delta_m)
    return ((np.asarray(residual_m, dtype=float) - shifted) ** 2 / var,
            mpma_variance(var, motion_delta_m))
