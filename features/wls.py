"""Per-epoch iterative weighted least squares: position + one receiver clock per constellation.

All epochs are solved together as one batch of small Gauss-Newton problems over padded
(satellite slot x epoch) arrays, each constellation's satellites in a block of slots of their
own. The normal equations of an iteration come from weighted sums over the satellite axis
(the clock columns of the Jacobian are one-hot); the clocks are eliminated and the reduced
3x3 position systems solved in closed form, an epoch whose system is singular (or too
ill-conditioned for that) taking the least-norm step of its full normal equations. Each pass
iterates only the epochs that have not converged yet.

Pseudorange model (``features.schemas``): pseudorange_m = |p_sv - p| + sagnac(p, p_sv)
+ b[gnss] - clock_sv_m + iono_m + tropo_m, b in metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .columns import Columns, str_array
from .constants import C_MPS, OMEGA_E_RADPS
from .geometry import ecef_to_enu
from .quantiles import quantile
from .schemas import WLS

_EARTH_R_M = 6371000.0


@dataclass(frozen=True)
class WlsSettings:
    """WLS options. Weights 1/sigma^2 with sigma^2 = var_floor_m2 + var_scale_m2 *
    10^(-C/N0/10) (or the source's ``pr_var_m2`` when ``use_source_variance`` and present).

    ``robust``: 'none', 'huber' or 'cauchy' iteratively reweighted on residual/sigma with
    constant ``robust_k``, ``robust_iter`` rounds after the plain solution.
    ``rss_window``: epochs in the causal root-sum-square window of ``rss_ls_m``.
    ``max_surface_offset_m``: a solution farther than this from the Earth's mean surface
    is declared not ok (divergence guard).
    """

    max_iter: int = 12
    tol_m: float = 1e-4
    var_floor_m2: float = 1.0
    var_scale_m2: float = 5.6e4
    use_source_variance: bool = True
    robust: str = "cauchy"
    robust_k: float = 2.0
    robust_iter: int = 5
    rss_window: int = 5
    max_surface_offset_m: float = 1.0e5


def pseudorange_variance_m2(obs, settings: WlsSettings = WlsSettings()) -> np.ndarray:
    """Per-observation pseudorange variance in m^2 (source variance or the C/N0 model) of an
    observations table (a DataFrame or Columns)."""
    cn0 = np.asarray(obs["cn0_dbhz"], dtype=np.float64)
    var = settings.var_floor_m2 + settings.var_scale_m2 * 10.0 ** (-cn0 / 10.0)
    if settings.use_source_variance and "pr_var_m2" in obs.columns:
        src = np.asarray(obs["pr_var_m2"], dtype=np.float64)
        var = np.where(np.isfinite(src) & (src > 0), src, var)
    return var


def _clock_slots(epoch: np.ndarray, clock_idx: np.ndarray, n_clocks: int):
    """Padded (slot x epoch) layout with each clock's observations in its own block of
    slots: the slot of each observation (``epoch`` sorted) and each block's width (the most
    observations of that clock in one epoch)."""
    col = np.empty(len(epoch), dtype=np.int64)
    width = np.zeros(n_clocks, dtype=np.int64)
    for k in range(n_clocks):
        idx = np.flatnonzero(clock_idx == k)
        if idx.size:
            e = epoch[idx]
            pos = np.arange(idx.size)
            first = np.where(np.concatenate([[True], e[1:] != e[:-1]]), pos, 0)
            col[idx] = rank = pos - np.maximum.accumulate(first)   # rank in (epoch, clock)
            width[k] = int(rank.max()) + 1
    offset = np.concatenate([[0], np.cumsum(width)[:-1]])
    return col + offset[clock_idx], width


def _robust_weight(u: np.ndarray, kind: str, k: float) -> np.ndarray:
    a = np.abs(u)
    if kind == "huber":
        return np.where(a <= k, 1.0, k / np.maximum(a, 1e-12))
    if kind == "cauchy":
        return 1.0 / (1.0 + (u / k) ** 2)
    if kind == "none":
        return np.ones_like(u)
    raise ValueError(f"unknown robust kernel '{kind}' (none, huber, cauchy)")


# an epoch whose reduced 3x3 position system has det / (product of its diagonal) below this
# (singular, or too ill-conditioned for the closed form) is solved by the pseudo-inverse
_MIN_HADAMARD_RATIO = 1e-10
# the upper triangle of a symmetric 3x3 as rows (i, j), and the adjugate's rows as indices
# into the cofactors (m11 m12 m13 m22 m23 m33)
_ROW_I, _COL_J = [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]
_ADJ = [[0, 1, 2], [1, 3, 4], [2, 4, 5]]


def solve_epochs(times: np.ndarray, epoch: np.ndarray, clock_idx: np.ndarray, n_clocks: int,
                 sv_xyz: np.ndarray, y_m: np.ndarray, var_m2: np.ndarray,
                 settings: WlsSettings = WlsSettings(), x0=None):
    """Core batch solver over flat observation arrays sorted by ``epoch`` (0..E-1).

    ``y_m``: corrected pseudoranges (pseudorange + clock_sv - iono - tropo). Returns
    (xyz (E,3), clocks (E,K) m, ok (E,), n_sats (E,), residual (N,) m) with NaN where not ok.

    Each Gauss-Newton pass iterates only the epochs not yet converged: an epoch whose step
    is below ``settings.tol_m`` keeps that iterate while the others go on. An epoch's
    solution does not depend on the other epochs passed with it (bit for bit).
    """
    n_ep = len(times)
    n_obs = len(y_m)
    K = n_clocks
    start = np.zeros(3)
    if x0 is not None and np.all(np.isfinite(x0)) and np.linalg.norm(x0) > 1e6:
        start = np.asarray(x0, dtype=np.float64).reshape(3)
    ok = np.zeros(n_ep, dtype=bool)
    resid = np.full(n_obs, np.nan)
    n_sats = np.bincount(epoch, minlength=n_ep).astype(np.int64) if n_obs else \
        np.zeros(n_ep, np.int64)
    if n_obs == 0:
        return np.full((n_ep, 3), np.nan), np.full((n_ep, K), np.nan), ok, n_sats, resid
    if settings.robust != "none" and settings.robust_iter > 0:
        _robust_weight(np.zeros(1), settings.robust, settings.robust_k)   # a known kernel
    epoch = np.asarray(epoch, dtype=np.int64)
    clock_idx = np.asarray(clock_idx, dtype=np.int64)
    if np.any(epoch[1:] < epoch[:-1]):
        raise ValueError("observations must be sorted by epoch")
    w_obs = 1.0 / np.asarray(var_m2, dtype=np.float64)
    present = np.zeros((n_ep, K), dtype=bool)          # a clock with a weighted observation
    pos = w_obs > 0
    present[epoch[pos], clock_idx[pos]] = True
    enough = n_sats >= 3 + present.sum(axis=1)
    xyz = np.tile(start, (n_ep, 1))
    clocks = np.zeros((n_ep, K))
    conv = np.zeros(n_ep, dtype=bool)
    rows = np.flatnonzero(enough)          # only these epochs are solved
    if rows.size:
        if rows.size == n_ep:                   # every epoch solvable: no selection
            sel, ro = slice(None), epoch
        else:
            sel = np.flatnonzero(enough[epoch])
            row_of = np.full(n_ep, -1, dtype=np.int64)
            row_of[rows] = np.arange(rows.size)
            ro = row_of[epoch[sel]]
        so, width = _clock_slots(epoch[sel], clock_idx[sel], K)
        xyz[rows], clocks[rows], conv[rows], r_obs = _gauss_newton_rows(
            rows.size, int(width.sum()), ro, so, np.repeat(np.arange(K), width),
            np.asarray(sv_xyz, dtype=np.float64)[sel], np.asarray(y_m, np.float64)[sel],
            w_obs[sel], (~present[rows]).T.astype(np.float64), start, settings)
    surf = np.abs(np.linalg.norm(xyz, axis=1) - _EARTH_R_M)
    ok = enough & conv & np.isfinite(xyz).all(axis=1) & (surf < settings.max_surface_offset_m)
    if rows.size:
        resid[sel] = np.where(ok[epoch[sel]], r_obs, np.nan)
    xyz[~ok] = np.nan
    clocks = np.where(present & ok[:, None], clocks, np.nan)
    return xyz, clocks, ok, n_sats, resid


def _gauss_newton_rows(R, M, ro, so, col_clock, sv_xyz, y_m, w_obs, absent, start, settings):
    """The plain and robust Gauss-Newton passes of :func:`solve_epochs` over R solvable
    epochs laid out as padded (M, R) arrays, one column per epoch (observation i in slot
    ``so[i]`` of column ``ro[i]``; slot j holds clock ``col_clock[j]``, each clock's slots
    contiguous; padding has weight 0). ``absent`` (K, R): 1 where the epoch has no weighted
    observation of a clock (its diagonal of the normal matrix gets 1, so its step is 0).
    Returns (xyz (R,3), clocks (R,K), conv (R,), residual of each observation at the final
    solution).

    Every sum over an epoch's observations is accumulated slot by slot, in slot order, so
    that an epoch's solution does not depend, to the last bit, on the other epochs of the
    batch (how much padding they give it, how many are still iterating with it): the
    features computed from it stay causal."""
    K = absent.shape[0]

    def pad(v):
        a = np.zeros((M, R))
        a[so, ro] = v
        return a

    Sx, Sy, Sz = (pad(sv_xyz[:, k]) for k in range(3))
    Y, W0 = pad(y_m), pad(w_obs)
    ends = np.cumsum(np.bincount(col_clock, minlength=K))
    blocks = list(zip((ends - np.bincount(col_clock, minlength=K)).tolist(), ends.tolist()))
    k_sag = OMEGA_E_RADPS / C_MPS
    tol = max(settings.tol_m, 1e-6)
    # work arrays, reused (the first n columns' worth of each) so that iterations do not
    # allocate them: model outputs dx dy dz rng r, scratch t u, qx qy qz, 13 weighted products
    work = np.empty((23, M * R))

    def view(i, n, count=1):
        return work[i:i + count].reshape(-1)[:count * M * n].reshape(
            (count, M, n) if count > 1 else (M, n))

    def block_sums(b):
        """(Q, K, n) sums of (Q, M, n) over each clock's slots, added in slot order (numpy
        reduces a leading axis row after row when n >= 2; one column would be summed as a
        line, in another order, so it is added explicitly)."""
        out = np.zeros((b.shape[0], K, b.shape[2]))
        for k, (lo, hi) in enumerate(blocks):
            if hi > lo and b.shape[2] > 1:
                np.add.reduce(b[:, lo:hi], axis=1, out=out[:, k])
            else:
                for j in range(lo, hi):
                    out[:, k] += b[:, j]
        return out

    def model(X, C, sx, sy, sz, yy):
        """(dx, dy, dz, range, residual), each (M, n), at the state X (3, n), C (K, n)."""
        n = X.shape[1]
        dx, dy, dz, rng, r, t, u = (view(i, n) for i in range(7))
        np.subtract(sx, X[0], out=dx)
        np.subtract(sy, X[1], out=dy)
        np.subtract(sz, X[2], out=dz)
        np.multiply(dx, dx, out=rng)
        rng += np.multiply(dy, dy, out=t)
        rng += np.multiply(dz, dz, out=t)
        np.sqrt(rng, out=rng)
        np.multiply(sx, X[1], out=t)                                   # Sagnac term
        t -= np.multiply(sy, X[0], out=u)
        t *= k_sag
        np.add(rng, t, out=r)
        r += np.take(C, col_clock, axis=0, out=u)
        np.subtract(yy, r, out=r)
        return dx, dy, dz, rng, r

    def normal_step(W, D, sx, sy, dx, dy, dz, rng, r):
        """The Gauss-Newton step (3 + K, n) of each epoch from its normal equations, built
        from weighted sums: the clock columns of H are one-hot, so the clock block of
        H^T W H is diagonal (D (K, n): the weights' sum per clock, 1 where absent) and its
        cross terms with xyz are per-clock sums of the weighted xyz partials."""
        n = dx.shape[1]
        # q = -(the xyz columns of H): dx/|d| + w sy/c, dy/|d| - w sx/c, dz/|d| (the sign
        # cancels in the xyz block; the cross terms c and the xyz gradient g change sign)
        t, u, qx, qy, qz = view(5, n), view(6, n), view(7, n), view(8, n), view(9, n)
        np.maximum(rng, 1.0, out=u)
        np.divide(1.0, u, out=u)
        np.multiply(dx, u, out=qx)
        qx += np.multiply(sy, k_sag, out=t)
        np.multiply(dy, u, out=qy)
        qy -= np.multiply(sx, k_sag, out=t)
        np.multiply(dz, u, out=qz)
        b = view(10, n, 13)
        np.multiply(W, qx, out=b[0])
        np.multiply(W, qy, out=b[1])
        np.multiply(W, qz, out=b[2])
        np.multiply(W, r, out=b[3])
        for j, (i, v) in enumerate(((0, qx), (0, qy), (0, qz), (1, qy), (1, qz), (2, qz),
                                    (0, r), (1, r), (2, r))):
            np.multiply(b[i], v, out=b[4 + j])
        per_clock = block_sums(b)               # (13, K, n): c (3), clock gradient, the rest
        sums = per_clock[4:, 0].copy()          # xyz block (6) and gradient (3)
        for k in range(1, K):
            sums += per_clock[4:, k]
        per_clock = per_clock[:4]
        # eliminate the clocks: the reduced 3x3 system N (-d) = e (N's upper triangle
        # n11 n12 n13 n22 n23 n33 as rows 0-5), then each clock's step
        Ds = np.where(D > 0, D, 1.0)
        u = per_clock[:3] / Ds                                         # (3, K, n)
        N, e = sums[:6].copy(), sums[6:].copy()
        for k in range(K):
            N -= per_clock[_ROW_I, k] * u[_COL_J, k]
            e -= u[:, k] * per_clock[3, k]
        cof = N[[3, 2, 1, 0, 1, 0]] * N[[5, 4, 4, 5, 2, 3]] \
            - N[[4, 1, 2, 2, 0, 1]] * N[[4, 5, 3, 2, 4, 1]]           # m11 m12 m13 m22 m23 m33
        det = N[0] * cof[0] + N[1] * cof[1] + N[2] * cof[2]
        step = np.empty((3 + K, n))
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            for i, (a, b_, c) in enumerate(_ADJ):
                step[i] = (cof[a] * e[0] + cof[b_] * e[1] + cof[c] * e[2]) / -det
            ck = per_clock[3] + per_clock[0] * step[0]
            ck += per_clock[1] * step[1]
            ck += per_clock[2] * step[2]
            step[3:] = ck / Ds
            good = ((N[0] > 0) & (N[3] > 0) & (N[5] > 0) & (D > 0).all(axis=0)
                    & (det > _MIN_HADAMARD_RATIO * (N[0] * N[3] * N[5])))
        if not good.all():
            hard = np.flatnonzero(~good)
            hard = hard[np.isfinite(sums[:, hard]).all(axis=0)
                        & np.isfinite(per_clock[:, :, hard]).all(axis=(0, 1))
                        & np.isfinite(D[:, hard]).all(axis=0)]
            if hard.size:
                # singular (e.g. an epoch left without redundancy by the robust weights) or
                # too ill-conditioned for the closed form: the least-norm step of the full
                # normal equations
                P = 3 + K
                A = np.zeros((hard.size, P, P))
                for q, (i, j) in enumerate(zip(_ROW_I, _COL_J)):
                    A[:, i, j] = A[:, j, i] = sums[q, hard]
                for i in range(3):
                    A[:, i, 3:] = A[:, 3:, i] = -per_clock[i][:, hard].T
                kk = np.arange(3, P)
                A[:, kk, kk] = D[:, hard].T
                g = np.concatenate([-sums[6:], per_clock[3]])[:, hard].T
                step[:, hard] = (np.linalg.pinv(A) @ g[..., None])[..., 0].T
        step[:, ~np.isfinite(step).all(axis=0)] = 0.0
        return step

    def gauss_newton(W, X, C, iters, first=None):
        """Up to ``iters`` steps (in place on X, C) of every epoch not yet converged (step
        below tol); returns conv: the epoch's last step below 1 cm."""
        D = block_sums(W[None])[0] + absent
        last = np.zeros(R)
        act = np.arange(R)
        sx, sy, sz, yy, ww = Sx, Sy, Sz, Y, W
        part = False                      # a strict subset of the epochs (copied arrays)
        for it in range(iters):
            Xa, Ca = (X[:, act], C[:, act]) if part else (X, C)
            m = first if (it == 0 and first is not None) else model(Xa, Ca, sx, sy, sz, yy)
            step = normal_step(ww, D, sx, sy, *m)
            if part:
                X[:, act] += step[:3]
                C[:, act] += step[3:]
            else:
                X += step[:3]
                C += step[3:]
            nrm = step[0] * step[0]
            for i in range(1, 3 + K):
                nrm += step[i] * step[i]
            nrm = np.sqrt(nrm)
            last[act] = nrm
            keep = nrm >= tol
            if not keep.any():
                break
            if not keep.all():
                act = act[keep]
                sx, sy, sz, yy, ww = (v[:, keep] for v in (sx, sy, sz, yy, ww))
                D = D[:, keep]
                part = True
        return last < 1e-2

    X = np.repeat(start[:, None], R, axis=1)
    C = np.zeros((K, R))
    # first pass from the start point; epochs that start far away need more iterations
    conv = gauss_newton(W0, X, C, settings.max_iter)
    if settings.robust != "none" and settings.robust_iter > 0:
        sig = np.sqrt(np.where(W0 > 0, 1.0 / np.where(W0 > 0, W0, 1.0), 1.0))
        for _ in range(settings.robust_iter):
            m = model(X, C, Sx, Sy, Sz, Y)
            w = W0 * _robust_weight(m[4] / sig, settings.robust, settings.robust_k)
            # the model at this point is also the first iteration's
            conv = gauss_newton(w, X, C, 4, first=m)
    r = model(X, C, Sx, Sy, Sz, Y)[4]
    return X.T, C.T, conv, r[so, ro]


def _float_codes(values: np.ndarray):
    """``np.unique(values, return_inverse=True)`` of numbers, in linear time when they are
    already sorted (and NaN-free)."""
    v = np.asarray(values, dtype=np.float64)
    if len(v) and np.all(v[1:] >= v[:-1]):
        new = np.empty(len(v), dtype=bool)
        new[0] = True
        np.not_equal(v[1:], v[:-1], out=new[1:])
        return v[new], np.cumsum(new) - 1
    return np.unique(v, return_inverse=True)


def _str_codes(values):
    """``np.unique(values, return_inverse=True)`` of strings (as a ``U`` array), in linear time
    when each character position holds few distinct characters (satellite ids, systems)."""
    a = str_array(values)
    n, width = len(a), a.dtype.itemsize // 4
    if n == 0 or width == 0 or a.ndim != 1:
        return np.unique(a, return_inverse=True)
    chars = a.view(np.uint32).reshape(n, width)
    key = np.zeros(n, dtype=np.int64)
    span = 1
    for j in range(width):       # order-preserving dense codes per position, mixed radix
        c = chars[:, j]
        lo, hi = int(c.min()), int(c.max())
        if hi - lo > 4 * n + 1024:
            return np.unique(a, return_inverse=True)
        seen = np.bincount(c - lo, minlength=hi - lo + 1) > 0
        rank = np.cumsum(seen) - 1
        m = int(rank[-1]) + 1
        span *= m
        if span > 4 * n + 1024:
            return np.unique(a, return_inverse=True)
        key = key * m + rank[c - lo]
    rank = np.cumsum(np.bincount(key, minlength=span) > 0) - 1
    inv = rank[key]
    first = np.empty(int(rank[-1]) + 1, dtype=np.int64)
    first[inv] = np.arange(n)    # any row of each value: they are all the same string
    return a[first], inv


def windowed_rss(time_gps_s: np.ndarray, sv_id: np.ndarray, residual_m: np.ndarray,
                 window: int) -> np.ndarray:
    """Causal windowed root-sum-square of each satellite's residuals, m.

    RSS^k_t = sqrt( sum over epochs tau in the last ``window`` receiver epochs up to and
    including t, where satellite k has a residual, of r_{k,tau}^2 ). Epochs are the distinct
    times in ``time_gps_s``; a missing residual (satellite not tracked, epoch not solved)
    contributes nothing. NaN where the current residual is NaN.
    """
    t_codes, t_idx = _float_codes(time_gps_s)
    s_codes, s_idx = _str_codes(sv_id)
    r2 = np.zeros((len(t_codes) + 1, len(s_codes)))
    r = np.asarray(residual_m, dtype=np.float64)
    r2[t_idx + 1, s_idx] = np.where(np.isfinite(r), r * r, 0.0)
    cs = np.cumsum(r2, axis=0)
    lo = np.maximum(t_idx + 1 - window, 0)
    out = np.sqrt(np.maximum(cs[t_idx + 1, s_idx] - cs[lo, s_idx], 0.0))
    return np.where(np.isfinite(r), out, np.nan)


def _sorted_by_time_sv(obs) -> bool:
    """Whether the rows are in ``sorted_by("time_gps_s", "sv_id")`` order already."""
    t = np.asarray(obs["time_gps_s"])
    if len(t) < 2:
        return True
    sv = str_array(obs["sv_id"])
    return bool(np.all(t[1:] >= t[:-1]) and np.all((t[1:] != t[:-1]) | (sv[1:] >= sv[:-1])))


def solve_wls(observations, settings: WlsSettings = WlsSettings(), x0=None):
    """Per-epoch WLS over an OBSERVATIONS table (a DataFrame, or :class:`~.columns.Columns`:
    the tables come back as the same kind).

    Returns (wls table in the WLS schema plus ``clock_<S>_m`` columns, observations sorted
    by time and sv_id with ``residual_ls_m`` = measured minus modelled pseudorange at the
    epoch's WLS solution and ``rss_ls_m`` = ``windowed_rss`` over ``settings.rss_window``
    epochs). Epochs with fewer than 3 + (number of constellations) satellites, or that do not
    converge, have ok=False and NaN position; their residuals are NaN.
    """
    columns = isinstance(observations, Columns)
    if not columns:
        obs = observations.sort_values(["time_gps_s", "sv_id"], kind="stable").reset_index(
            drop=True)
    elif _sorted_by_time_sv(observations):       # already in order: copy the columns only
        obs = Columns({k: observations[k].copy() for k in observations.columns},
                      len(observations))
    else:
        obs = observations.sorted_by("time_gps_s", "sv_id")
    col = lambda k: np.asarray(obs[k], dtype=np.float64)  # noqa: E731
    t_obs = col("time_gps_s")
    times, epoch = _float_codes(t_obs)
    systems, clock_idx = _str_codes(obs["gnss"])
    sv_xyz = np.column_stack([col(k) for k in ("x_sv_m", "y_sv_m", "z_sv_m")])
    y = col("pseudorange_m") + col("clock_sv_m") - col("iono_m") - col("tropo_m")
    var = pseudorange_variance_m2(obs, settings)
    xyz, clocks, ok, n_sats, resid = solve_epochs(times, epoch, clock_idx, len(systems), sv_xyz,
                                                  y, var, settings, x0)
    wls = Columns({"time_gps_s": times, "x_m": xyz[:, 0], "y_m": xyz[:, 1],
                   "z_m": xyz[:, 2], "n_sats": n_sats, "ok": ok})
    for k, s in enumerate(systems):
        wls[f"clock_{s}_m"] = clocks[:, k]
    obs["residual_ls_m"] = resid
    obs["rss_ls_m"] = windowed_rss(t_obs, np.asarray(obs["sv_id"]), resid,
                                   settings.rss_window)
    wls = WLS.validate(wls, "solve_wls")
    return (wls if columns else wls.frame()), obs


def nearest_within(t_query: np.ndarray, t_sorted: np.ndarray, tol_s: float) -> np.ndarray:
    """Index into the increasing ``t_sorted`` of the time nearest each query (the earlier one
    on a tie), -1 where none lies within ``tol_s``."""
    t_query = np.asarray(t_query, np.float64)
    out = np.full(len(t_query), -1, dtype=np.int64)
    if not len(t_sorted):
        return out
    hi = np.clip(np.searchsorted(t_sorted, t_query), 1, len(t_sorted) - 1) \
        if len(t_sorted) > 1 else np.zeros(len(t_query), np.int64)
    lo = np.maximum(hi - 1, 0)
    d_lo, d_hi = np.abs(t_query - t_sorted[lo]), np.abs(t_sorted[hi] - t_query)
    j = np.where(d_lo <= d_hi, lo, hi)
    near = np.minimum(d_lo, d_hi) <= tol_s
    out[near] = j[near]
    return out


def wls_summary(wls, ground_truth, tol_s: float = 0.1) -> dict:
    """Availability and 2-D error (local ENU at the first ground-truth point) of a WLS table
    over the ground-truth epochs (DataFrames or Columns); a WLS epoch matches a ground-truth
    epoch within ``tol_s``."""
    gt = Columns.of(ground_truth).sorted_by("time_gps_s")
    w = Columns.of(wls).sorted_by("time_gps_s")
    n = len(gt)
    if n == 0:
        return {"wls_availability": float("nan"), "wls_2d_mean_m": float("nan"),
                "wls_2d_p95_m": float("nan"), "epochs": 0}
    j = nearest_within(gt["time_gps_s"], w["time_gps_s"].astype(np.float64), tol_s)
    okm = np.zeros(n, dtype=bool)
    okm[j >= 0] = w["ok"].astype(bool)[j[j >= 0]]
    xyz_gt = np.column_stack([gt[k] for k in ("x_m", "y_m", "z_m")]).astype(np.float64)
    xyz_w = np.column_stack([w[k] for k in ("x_m", "y_m", "z_m")]).astype(np.float64)
    ref = xyz_gt[0]
    e_gt = ecef_to_enu(xyz_gt[okm], ref)
    e_w = ecef_to_enu(xyz_w[j[okm]], ref)
    err = np.hypot(*(e_w - e_gt)[:, :2].T) if okm.any() else np.empty(0)
    return {"wls_availability": float(okm.mean()),
            "wls_2d_mean_m": float(err.mean()) if len(err) else float("nan"),
            "wls_2d_p95_m": quantile(err, 0.95) if len(err) else float("nan"),
            "epochs": int(n)}


__all__ = ["WlsSettings", "solve_wls", "solve_epochs", "windowed_rss", "wls_summary",
           "pseudorange_variance_m2"]
