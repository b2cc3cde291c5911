"""Array helpers the estimators share: exact replacements for numpy calls that are slow on
the shapes the per-epoch code has (many rows, a few columns)."""

from __future__ import annotations

import numpy as np


def sum_first_as_last(a: np.ndarray) -> np.ndarray:
    """The sum over the first axis of a (K, ...) array, rounded as numpy rounds the sum over
    a contiguous last axis of length K (the same array stored (..., K)): below eight terms
    its pairwise summation adds them in order, as a reduction over the first axis does;
    from eight on the sum is taken over the transposed copy."""
    if a.shape[0] < 8:
        return a.sum(axis=0)
    return np.ascontiguousarray(np.moveaxis(a, 0, -1)).sum(axis=-1)


def norm_last(a: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(a, axis=-1)``, rounded alike: below eight entries numpy adds the
    squares in order, as here column by column, without its slow reduction over a short
    contiguous axis; from eight on numpy's own."""
    sq = a * a
    if a.shape[-1] >= 8:
        return np.sqrt(sq.sum(axis=-1))
    total = sq[..., 0].copy()
    for j in range(1, a.shape[-1]):
        total += sq[..., j]
    return np.sqrt(total)
