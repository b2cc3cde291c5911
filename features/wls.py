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

from .columns import Columns, distinct_codes, str_array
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
    var = np.negative(cn0)            # floor + scale * 10^(-cn0 / 10), in one array
    var /= 10.0
    np.power(10.0, var, out=var)
    var *= settings.var_scale_m2
    var += settings.var_floor_m2
    if settings.use_source_variance and "pr_var_m2" in obs.columns:
        src = np.asarray(obs["pr_var_m2"], dtype=np.float64)
        given = np.isfinite(src)
        given &= src > 0
        np.copyto(var, src, where=given)
    return var


def _clock_slots(epoch: np.ndarray, clock_idx: np.ndarray, n_clocks: int):
    """Padded (slot x epoch) layout with each clock's observations in its own block of
    slots: the slot of each observation (``epoch`` sorted) and each block's width (the most
    observations of that clock in one epoch)."""
    col = np.empty(len(epoch), dtype=np.int64)
    width = np.zeros(n_clocks, dtype=np.int64)
    offset = 0
    for k in range(n_clocks):
        idx = np.flatnonzero(clock_idx == k)
        if idx.size:
            e = epoch[idx]
            first = np.arange(idx.size)            # the position of the epoch's first
            first[1:][e[1:] == e[:-1]] = 0         # observation of this clock
            np.maximum.accumulate(first, out=first)
            rank = np.arange(idx.size)             # rank in (epoch, clock)
            rank -= first
            width[k] = int(rank.max()) + 1
            rank += offset
            col[idx] = rank
            offset += int(width[k])
    return col, width


def _robust_weight(u: np.ndarray, kind: str, k: float, out: np.ndarray | None = None
                   ) -> np.ndarray:
    """The kernel's weight of each normalised residual ``u`` (into ``out`` when given, which
    may be ``u`` itself)."""
    if kind not in ("huber", "cauchy", "none"):
        raise ValueError(f"unknown robust kernel '{kind}' (none, huber, cauchy)")
    if out is None:
        out = np.empty_like(u, dtype=np.float64)
    if kind == "huber":
        a = np.abs(u)
        np.divide(k, np.maximum(a, 1e-12), out=out)
        out[a <= k] = 1.0
    elif kind == "cauchy":                      # 1 / (1 + (u / k)^2)
        np.divide(u, k, out=out)
        np.square(out, out=out)
        out += 1.0
        np.divide(1.0, out, out=out)
    else:
        out.fill(1.0)
    return out


# spare float64 work memory of the last solve, for the next one: fresh pages fault on first
# touch, and the batch's work arrays are many MB (TST's 19 MB; at most _POOL_KEEP elements,
# 32 MB, are kept: a larger batch's memory goes back)
_POOL: list = []
_POOL_KEEP = 1 << 22


def _work_memory(size: int) -> np.ndarray:
    """At least ``size`` float64 of work memory: the last solve's, when it is large enough."""
    try:
        buf = _POOL.pop()
    except IndexError:
        buf = None
    if buf is None or buf.size < size:
        buf = np.empty(size + size // 4)
    return buf


def _return_memory(buf: np.ndarray) -> None:
    """Keep ``buf`` for the next solve (none of its values are used again)."""
    if buf.size <= _POOL_KEEP and not _POOL:
        _POOL.append(buf)


# an epoch whose reduced 3x3 position system has det / (product of its diagonal) below this
# (singular, or too ill-conditioned for the closed form) is solved by the pseudo-inverse
_MIN_HADAMARD_RATIO = 1e-10
# the upper triangle of a symmetric 3x3 as rows (i, j), and the adjugate's rows as indices
# into the cofactors (m11 m12 m13 m22 m23 m33)
_ROW_I, _COL_J = [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]
_ADJ = [[0, 1, 2], [1, 3, 4], [2, 4, 5]]
# the cofactors m11 m12 m13 m22 m23 m33 of the 3x3 as a * b - c * d of N's upper triangle:
# the rows of N that a, b, c and d take
_COF_ROWS = [[3, 2, 1, 0, 1, 0], [5, 4, 4, 5, 2, 3], [4, 1, 2, 2, 0, 1], [4, 5, 3, 2, 4, 1]]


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
    n_sats = np.bincount(epoch, minlength=n_ep).astype(np.int64) if n_obs else \
        np.zeros(n_ep, np.int64)
    if n_obs == 0:
        return (np.full((n_ep, 3), np.nan), np.full((n_ep, K), np.nan), ok, n_sats,
                np.full(n_obs, np.nan))
    if settings.robust != "none" and settings.robust_iter > 0:
        _robust_weight(np.zeros(1), settings.robust, settings.robust_k)   # a known kernel
    epoch = np.asarray(epoch, dtype=np.int64)
    clock_idx = np.asarray(clock_idx, dtype=np.int64)
    if np.any(epoch[1:] < epoch[:-1]):
        raise ValueError("observations must be sorted by epoch")
    w_obs = 1.0 / np.asarray(var_m2, dtype=np.float64)
    present = np.zeros((n_ep, K), dtype=bool)          # a clock with a weighted observation
    pos = w_obs > 0
    if pos.all():
        present[epoch, clock_idx] = True
    else:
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
    if rows.size and isinstance(sel, slice):     # every observation solved: r_obs in place
        resid = r_obs
        resid[~ok[epoch]] = np.nan
    else:
        resid = np.full(n_obs, np.nan)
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
    MR = M * R
    robust = settings.robust != "none" and settings.robust_iter > 0
    # one block of work memory (reused from the last call): the padded inputs (5), the robust
    # sigmas and weights (2), the Sagnac partials (2), the model and normal-equation work
    # arrays (23), two sets of copies of the 7 inputs for a subset of the epochs, then
    # normal_step's per-epoch arrays (name -> offset, shape of one epoch's values)
    layout, at = {}, 46 * MR
    for name, shape in (("per_clock", (13, K)), ("sums", (9,)), ("u", (3, K)), ("cn", (6, K)),
                        ("ce", (3, K)), ("N", (6,)), ("e", (3,)), ("gather", (4, 6)),
                        ("cof", (6,)), ("det", (2,)), ("adj", (3, 3)), ("tmp", (3,)),
                        ("step", (3 + K,)), ("cx", (3, K)), ("ck", (K,))):
        size = int(np.prod(shape))
        layout[name] = (at, shape, size)
        at += size * R
    mem = _work_memory(at)

    def rows(i, count):
        return mem[i * MR:(i + count) * MR].reshape(count, M, R)

    pads = rows(0, 5)
    pads.fill(0.0)
    Sx, Sy, Sz, Y, W0 = pads
    for k in range(3):
        pads[k][so, ro] = sv_xyz[:, k]
    Y[so, ro] = y_m
    W0[so, ro] = w_obs
    ends = np.cumsum(np.bincount(col_clock, minlength=K))
    blocks = list(zip((ends - np.bincount(col_clock, minlength=K)).tolist(), ends.tolist()))
    k_sag = OMEGA_E_RADPS / C_MPS
    tol = max(settings.tol_m, 1e-6)
    Kx, Ky = rows(7, 2)                  # the Sagnac term's partials: x_sv, y_sv times w / c
    np.multiply(Sx, k_sag, out=Kx)
    np.multiply(Sy, k_sag, out=Ky)
    # work arrays, reused (the first n columns' worth of each) so that iterations do not
    # allocate them: model outputs d (3) rng r, scratch t u, q (3), 13 weighted products
    work = mem[9 * MR:32 * MR].reshape(23, MR)
    subsets = (mem[32 * MR:39 * MR], mem[39 * MR:46 * MR])

    def small(name, n):
        """normal_step's array ``name`` for n epochs, (*shape, n), in the work memory."""
        off, shape, size = layout[name]
        return mem[off:off + size * n].reshape(*shape, n)

    def view(i, n, count=1):
        return work[i:i + count].reshape(-1)[:count * M * n].reshape(
            (count, M, n) if count > 1 else (M, n))

    def block_sums(b, out=None):
        """(Q, K, n) sums of (Q, M, n) over each clock's slots, added in slot order (numpy
        reduces a leading axis row after row when n >= 2; one column would be summed as a
        line, in another order, so it is added explicitly)."""
        if out is None:
            out = np.zeros((b.shape[0], K, b.shape[2]))
        else:
            out.fill(0.0)
        for k, (lo, hi) in enumerate(blocks):
            if hi > lo and b.shape[2] > 1:
                np.add.reduce(b[:, lo:hi], axis=1, out=out[:, k])
            else:
                for j in range(lo, hi):
                    out[:, k] += b[:, j]
        return out

    def model(X, C, s, yy):
        """(d (3, M, n): x_sv - x, y_sv - y, z_sv - z; range and residual, each (M, n)) at
        the state X (3, n), C (K, n); ``s`` (3, M, n): the satellites' x, y, z."""
        n = X.shape[1]
        d, rng, r, t, u = view(0, n, 3), view(3, n), view(4, n), view(5, n), view(6, n)
        sq = view(7, n, 3)                  # scratch (normal_step's q)
        np.subtract(s, X[:, None, :], out=d)
        np.multiply(d, d, out=sq)
        np.add(sq[0], sq[1], out=rng)
        rng += sq[2]
        np.sqrt(rng, out=rng)
        np.multiply(s[0], X[1], out=t)                                 # Sagnac term
        t -= np.multiply(s[1], X[0], out=u)
        t *= k_sag
        np.add(rng, t, out=r)
        for k, (lo, hi) in enumerate(blocks):                          # + the slot's clock
            r[lo:hi] += C[k]
        np.subtract(yy, r, out=r)
        return d, rng, r

    def normal_step(W, D, Ds, Dpos, kx, ky, d, rng, r):
        """The Gauss-Newton step (3 + K, n) of each epoch from its normal equations, built
        from weighted sums: the clock columns of H are one-hot, so the clock block of
        H^T W H is diagonal (D (K, n): the weights' sum per clock, 1 where absent; Ds: D
        where positive, else 1; Dpos: whether all of an epoch's D are positive) and
        its cross terms with xyz are per-clock sums of the weighted xyz partials. kx, ky:
        x_sv w / c and y_sv w / c."""
        n = rng.shape[1]
        # q = -(the xyz columns of H): dx/|d| + w sy/c, dy/|d| - w sx/c, dz/|d| (the sign
        # cancels in the xyz block; the cross terms c and the xyz gradient g change sign)
        u, q = view(6, n), view(7, n, 3)
        np.maximum(rng, 1.0, out=u)
        np.divide(1.0, u, out=u)
        np.multiply(d, u, out=q)
        q[0] += ky
        q[1] -= kx
        # the weighted products: W q (3), W r, then W qx (qx qy qz), W qy (qy qz), W qz qz,
        # W q r (3)
        b = view(10, n, 13)
        np.multiply(W, q, out=b[0:3])
        np.multiply(W, r, out=b[3])
        np.multiply(b[0], q, out=b[4:7])
        np.multiply(b[1], q[1:], out=b[7:9])
        np.multiply(b[2], q[2], out=b[9])
        np.multiply(b[0:3], r, out=b[10:13])
        # the per-epoch arrays below live in the work memory too (``small``)
        per_clock = block_sums(b, small("per_clock", n))   # (13, K, n): c (3), clock
        sums = small("sums", n)                            # gradient, the rest; the xyz
        np.copyto(sums, per_clock[4:, 0])                  # block (6) and gradient (3)
        for k in range(1, K):
            sums += per_clock[4:, k]
        per_clock = per_clock[:4]
        # eliminate the clocks: the reduced 3x3 system N (-d) = e (N's upper triangle
        # n11 n12 n13 n22 n23 n33 as rows 0-5), then each clock's step
        u = np.divide(per_clock[:3], Ds, out=small("u", n))            # (3, K, n)
        cn, ce = small("cn", n), small("ce", n)                        # (6, K, n), (3, K, n)
        for p, (i, j) in enumerate(zip(_ROW_I, _COL_J)):
            np.multiply(per_clock[i], u[j], out=cn[p])
        np.multiply(u, per_clock[3], out=ce)
        N = np.subtract(sums[:6], cn[:, 0], out=small("N", n))
        e = np.subtract(sums[6:], ce[:, 0], out=small("e", n))
        for k in range(1, K):
            N -= cn[:, k]
            e -= ce[:, k]
        g = small("gather", n)                                         # (4, 6, n)
        for gi, rows_ in enumerate(_COF_ROWS):
            np.take(N, rows_, axis=0, out=g[gi])
        cof = np.multiply(g[0], g[1], out=small("cof", n))            # m11 m12 m13 m22 m23 m33
        cof -= np.multiply(g[2], g[3], out=g[2])
        det, dt = small("det", n)
        np.multiply(N[0], cof[0], out=det)
        det += np.multiply(N[1], cof[1], out=dt)
        det += np.multiply(N[2], cof[2], out=dt)
        step = small("step", n)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            adj = small("adj", n)                                      # (3, 3, n)
            np.take(cof, _ADJ, axis=0, out=adj)
            xyz, tmp = step[:3], small("tmp", n)
            np.multiply(adj[:, 0], e[0], out=xyz)
            xyz += np.multiply(adj[:, 1], e[1], out=tmp)
            xyz += np.multiply(adj[:, 2], e[2], out=tmp)
            xyz /= np.negative(det, out=dt)
            cx = np.multiply(per_clock[:3], xyz[:, None, :], out=small("cx", n))  # (3, K, n)
            ck = np.add(per_clock[3], cx[0], out=small("ck", n))
            ck += cx[1]
            ck += cx[2]
            np.divide(ck, Ds, out=step[3:])
            good = ((N[0] > 0) & (N[3] > 0) & (N[5] > 0) & Dpos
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
        fin = np.isfinite(step).all(axis=0)
        if not fin.all():
            step[:, ~fin] = 0.0
        return step

    def gauss_newton(W, X, C, iters, first=None):
        """Up to ``iters`` steps (in place on X, C) of every epoch not yet converged (step
        below tol); returns conv: the epoch's last step below 1 cm.

        The arrays are narrowed to the epochs still iterating (copies) only once these are
        fewer than 4/5 of those computed: until then a converged epoch's step is computed
        and dropped (its iterate kept), which costs less than the copies."""
        D = block_sums(W[None])[0] + absent
        Ds, Dpos = np.where(D > 0, D, 1.0), (D > 0).all(axis=0)
        last = np.zeros(R)
        cols = None                      # the epochs computed: all, or these (copied arrays)
        live = None                      # of those, the ones still iterating: all, or these
        s, yy, ww, kx, ky = pads[:3], Y, W, Kx, Ky
        spare = 0                        # the copy set that the next narrowing fills
        for it in range(iters):
            Xa, Ca = (X, C) if cols is None else (X[:, cols], C[:, cols])
            m = first if (it == 0 and first is not None) else model(Xa, Ca, s, yy)
            step = normal_step(ww, D, Ds, Dpos, kx, ky, *m)
            if live is not None:
                step[:, ~live] = 0.0
            if cols is None:
                X += step[:3]
                C += step[3:]
            else:
                X[:, cols] += step[:3]
                C[:, cols] += step[3:]
            nrm = step[0] * step[0]
            for i in range(1, 3 + K):
                nrm += step[i] * step[i]
            nrm = np.sqrt(nrm)
            keep = nrm >= tol
            if live is None:
                last[slice(None) if cols is None else cols] = nrm
            else:
                keep &= live
                at = np.flatnonzero(live)
                last[at if cols is None else cols[at]] = nrm[at]
            n_keep = int(np.count_nonzero(keep))
            if n_keep == 0:
                break
            if n_keep == keep.size:
                live = None
            elif 5 * n_keep >= 4 * keep.size:
                live = keep
            else:                                              # narrow the arrays
                idx = np.flatnonzero(keep)
                cols = idx if cols is None else cols[idx]
                into = subsets[spare].reshape(-1)[:7 * M * n_keep].reshape(7, M, n_keep)
                np.take(s, idx, axis=2, out=into[:3])
                for v, o in zip((yy, ww, kx, ky), into[3:]):
                    np.take(v, idx, axis=1, out=o)
                s, (yy, ww, kx, ky) = into[:3], into[3:]
                spare = 1 - spare
                D, Ds, Dpos = D[:, idx], Ds[:, idx], Dpos[idx]
                live = None
        return last < 1e-2

    try:
        X = np.repeat(start[:, None], R, axis=1)
        C = np.zeros((K, R))
        # first pass from the start point; epochs that start far away need more iterations
        conv = gauss_newton(W0, X, C, settings.max_iter)
        if robust:
            sig, w = rows(5, 2)
            sig.fill(1.0)                               # sigma: sqrt(1 / W0), 1 in padding
            np.divide(1.0, W0, out=sig, where=W0 > 0)
            np.sqrt(sig, out=sig)
            for _ in range(settings.robust_iter):
                m = model(X, C, pads[:3], Y)
                np.divide(m[2], sig, out=w)
                _robust_weight(w, settings.robust, settings.robust_k, out=w)
                w *= W0
                # the model at this point is also the first iteration's
                conv = gauss_newton(w, X, C, 4, first=m)
        r = model(X, C, pads[:3], Y)[2]
        return X.T, C.T, conv, r[so, ro]
    finally:
        _return_memory(mem)


def windowed_rss(time_gps_s: np.ndarray, sv_id: np.ndarray, residual_m: np.ndarray,
                 window: int) -> np.ndarray:
    """Causal windowed root-sum-square of each satellite's residuals, m.

    RSS^k_t = sqrt( sum over epochs tau in the last ``window`` receiver epochs up to and
    including t, where satellite k has a residual, of r_{k,tau}^2 ). Epochs are the distinct
    times in ``time_gps_s``; a missing residual (satellite not tracked, epoch not solved)
    contributes nothing. NaN where the current residual is NaN.
    """
    t_codes, t_idx = distinct_codes(np.asarray(time_gps_s, dtype=np.float64))
    return _windowed_rss_coded(len(t_codes), t_idx, sv_id, residual_m, window)


def _windowed_rss_coded(n_times: int, t_idx: np.ndarray, sv_id, residual_m, window: int):
    """:func:`windowed_rss` with the times given as codes ``t_idx`` into ``n_times`` epochs."""
    s_codes, s_idx = distinct_codes(str_array(sv_id))
    n_sv = len(s_codes)
    r = np.asarray(residual_m, dtype=np.float64)
    fin = np.isfinite(r)
    at = (t_idx + 1) * n_sv + s_idx                  # (epoch + 1, satellite), flat
    r2 = np.zeros((n_times + 1) * n_sv)
    r2[at] = np.where(fin, r * r, 0.0)
    cs = np.cumsum(r2.reshape(n_times + 1, n_sv), axis=0).reshape(-1)
    lo = np.maximum(t_idx + 1 - window, 0) * n_sv + s_idx
    out = cs[at]
    out -= cs[lo]
    np.maximum(out, 0.0, out=out)
    np.sqrt(out, out=out)
    out[~fin] = np.nan
    return out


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
    times, epoch = distinct_codes(t_obs)
    systems, clock_idx = distinct_codes(str_array(obs["gnss"]))
    sv_xyz = np.column_stack([col(k) for k in ("x_sv_m", "y_sv_m", "z_sv_m")])
    y = col("pseudorange_m") + col("clock_sv_m")
    y -= col("iono_m")
    y -= col("tropo_m")
    var = pseudorange_variance_m2(obs, settings)
    xyz, clocks, ok, n_sats, resid = solve_epochs(times, epoch, clock_idx, len(systems), sv_xyz,
                                                  y, var, settings, x0)
    wls = Columns({"time_gps_s": times, "x_m": xyz[:, 0], "y_m": xyz[:, 1],
                   "z_m": xyz[:, 2], "n_sats": n_sats, "ok": ok})
    for k, s in enumerate(systems):
        wls[f"clock_{s}_m"] = clocks[:, k]
    obs["residual_ls_m"] = resid
    obs["rss_ls_m"] = _windowed_rss_coded(len(times), epoch, np.asarray(obs["sv_id"]), resid,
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
