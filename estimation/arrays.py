"""Array helpers the estimators share: exact replacements for numpy calls that are slow on
the shapes the per-epoch code has (many rows, a few columns)."""

from __future__ import annotations

import numpy as np


def max_last(a: np.ndarray) -> np.ndarray:
    """``a.max(axis=-1)`` as a running maximum over the (few) columns of the last axis: the
    same values (a maximum does not depend on the order, NaN propagates alike), without
    numpy's slow reduction over a short contiguous axis."""
    out = a[..., 0].copy()
    for j in range(1, a.shape[-1]):
        np.maximum(out, a[..., j], out=out)
    return out
