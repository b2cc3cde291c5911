"""Gauss-Newton over a GTSAM graph whose variables differ in scale by many orders.

The graph's receiver clocks are in seconds (``PseudorangeFactor``'s unit), so a clock's
Jacobian column is the speed of light over a pseudorange sigma (about 1e8) and a clock random
walk's is larger still (about 1e10), while a position's is about 1. The normal equations then
span some 20 orders of magnitude and GTSAM's Cholesky (or QR) step loses the position
directions: on a HK 2021 drive its Gauss-Newton stops with a position gradient of 26 and a
step of 1e-8 m, and Levenberg-Marquardt creeps for 25-50 iterations at lambda = 1 to a
point metres away from the minimum.

Here GTSAM linearises the graph (its native factors, robust kernels reweighted as in its
own optimizers); the step is the least-squares solution of that linear system with every
column scaled to unit norm (Jacobi scaling, exactly invariant to the variables' units), by a
sparse LU of the scaled normal equations; a step that raises the error is halved until it
does not. The iteration stops when the error falls by less than ``rtol`` of itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla


@dataclass
class GaussNewtonResult:
    values: gtsam.Values
    error: float
    iterations: int


def scaled_step(linear: gtsam.GaussianFactorGraph, n_columns: int) -> np.ndarray:
    """The Gauss-Newton step of ``linear`` (GTSAM's sparse Jacobian order: keys ascending),
    solved with unit-norm columns."""
    t = linear.sparseJacobian_()
    rows, cols, a = t[0].astype(np.int64) - 1, t[1].astype(np.int64) - 1, t[2]
    rhs = cols == n_columns  # GTSAM appends b as the last column
    b = np.zeros(int(rows.max()) + 1)
    b[rows[rhs]] = a[rhs]
    jac = sp.csc_matrix((a[~rhs], (rows[~rhs], cols[~rhs])), shape=(len(b), n_columns))
    norm = np.sqrt(np.asarray(jac.multiply(jac).sum(axis=0)).ravel())
    norm[norm == 0.0] = 1.0
    scaled = jac @ sp.diags(1.0 / norm)
    normal = (scaled.T @ scaled).tocsc()
    try:
        step = sla.splu(normal, permc_spec="COLAMD").solve(scaled.T @ b) / norm
    except RuntimeError as exc:  # SuperLU: "Factor is exactly singular"
        raise np.linalg.LinAlgError(f"singular normal equations ({exc})") from None
    if not np.isfinite(step).all():
        raise np.linalg.LinAlgError("non-finite Gauss-Newton step")
    return step


def optimize(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
             max_iterations: int = 50, rtol: float = 1e-6,
             min_step: float = 1e-3) -> GaussNewtonResult:
    """Minimise ``graph``'s error from ``values``: scaled Gauss-Newton steps, each halved
    (down to ``min_step`` of itself) until the error does not rise. A singular system
    raises ``numpy.linalg.LinAlgError``."""
    keys = sorted(graph.keys())
    zero = values.zeroVectors()
    dims = np.array([zero.at(k).size for k in keys])
    read = set(keys)
    idle = [(k, zero.at(k)) for k in values.keys() if k not in read]
    offsets = np.r_[0, np.cumsum(dims)]
    error = graph.error(values)
    it = 0
    while it < max_iterations:
        step = scaled_step(graph.linearize(values), int(offsets[-1]))
        it += 1
        alpha = 1.0
        while True:
            delta = gtsam.VectorValues()
            for k, z in idle:  # a value no factor reads stays where it is
                delta.insert(k, z)
            for q, k in enumerate(keys):
                delta.insert(k, alpha * step[offsets[q]:offsets[q + 1]])
            trial = values.retract(delta)
            trial_error = graph.error(trial)
            if trial_error <= error or alpha <= min_step:
                break
            alpha *= 0.5
        if not trial_error <= error:  # no descent along the step: a minimum to this accuracy
            break
        converged = error - trial_error <= rtol * error
        values, error = trial, trial_error
        if converged:
            break
    return GaussNewtonResult(values, float(error), it)
