"""Maximum Posterior Mean Augmentation (MPMA): the motion-induced shift of a mixture mode.

A residual ε is explained by the dominant mode N(μ_k + Δμ, Λ_k⁻¹) whose mean may have moved
by Δμ ~ N(0, Σ̃) since the window was fitted, Σ̃ = Δr²/9 (so that |Δμ| ≤ Δr with 99.7 %
probability, Δr the distance driven since the previous epoch). The MAP shift minimises
L(Δμ) = Λ_k (ε − μ_k − Δμ)² + Δμ² / Σ̃, whose closed form is
Δμ = Λ_k Σ̃ (ε − μ_k) / (1 + Λ_k Σ̃).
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
