"""Online solver: the last ``window_s`` seconds re-solved at every epoch (libRSF's "window").

At every epoch the whole window is re-linearised and solved by ``window_iterations``
Gauss-Newton steps from the previous solution; an epoch that leaves the window is eliminated
into a linearised prior on the next one (its robust weights frozen then), so nothing it knew
is lost. Unlike the fixed-lag smoother, whose window is a few epochs, every robust weight of
the last ``window_s`` seconds is re-decided at every epoch: an NLOS stretch that pulled the
estimate away is out-voted by the satellites that follow it, not frozen into the prior.

The graph is the one of ``graph.py`` (pseudoranges with Sagnac, white-noise-on-acceleration
motion, bias + drift clocks cut at resets, odometry), but the window is solved here in numpy,
not by GTSAM: the state of an epoch is one vector [position (3), velocity (3), clock drift,
one clock per constellation] in metres, every factor of the model touches one epoch or two
neighbours, so the normal equations are block-tridiagonal and one banded Cholesky solves them
(LAPACK's ``pbsv``). Every linear factor between two epochs (motion, clocks,
heading, zero and up velocity) is folded once, when its epoch enters, into that link's
information matrix; the pseudoranges and the odometry distance are re-linearised at every
step, vectorised over the window. GTSAM's elimination of the same window of 150 epochs
(3,000 factors) cost 8 ms per solve on this machine; this costs a fraction of a millisecond,
and it lets a row be anything a residual maps to: an M-estimator's IRLS row, as GTSAM's
``Robust`` model has it, or the two rows of a max-sum-mixture (``max_sum_mixture.py``).
``tests/estimation/test_window.py`` checks each factor against its GTSAM counterpart.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.linalg.lapack import dpbsv

from gnss_outliers.features.constants import C_MPS, OMEGA_E_RADPS

from . import graph as G
from . import kernels as K
from .arrays import norm_last
from .mixtures import GaussianNoise
from .noise_models import EpochContext, max_mixture_index
from .registry import KERNEL_NAMES
from .problem import SOLVE_ERRORS, EpochProblem, EpochState, LocalizationProblem, OnlineRecord

_GAUSSIAN = GaussianNoise()
#: kernel name -> code of the row arrays (0: Gaussian; every row of the kernel table)
KERNEL_CODES = {"gaussian": 0, **{k: i + 1 for i, k in enumerate(KERNEL_NAMES)}}
_KERNEL_ROWS = {i + 1: K.KERNEL_TABLE[k] for i, k in enumerate(KERNEL_NAMES)}


class StateLayout:
    """Where each state of an epoch sits in its vector (clocks and drift in metres)."""

    def __init__(self, gnss: list[str]):
        self.gnss = list(gnss)
        self.ns = 7 + len(gnss)

    def pack(self, st: EpochState) -> np.ndarray:
        return np.r_[st.x, st.v, st.drift_mps, [st.clocks_m[g] for g in self.gnss]]

    def unpack(self, s: np.ndarray) -> EpochState:
        return EpochState(s[0:3].copy(), s[3:6].copy(),
                          {g: float(s[7 + i]) for i, g in enumerate(self.gnss)}, float(s[6]))


@dataclass
class Link:
    """The factors from epoch k-1 into epoch k over z = [s(k-1); s(k)]: the linear ones as
    information ``L`` = A^T A and ``l`` = A^T b of their whitened rows A z = b, and the
    odometry distance (d, sigma) or None."""

    L: np.ndarray
    l: np.ndarray
    distance: tuple[float, float] | None


class LinearRows:
    """Whitened linear rows a z = b collected over a vector of dimension n."""

    def __init__(self, n: int):
        self.n = n
        self.a: list[np.ndarray] = []
        self.b: list[float] = []

    def add(self, terms: list[tuple[int | slice, np.ndarray | float]], target: float,
            sigma: float) -> None:
        row = np.zeros(self.n)
        for idx, coef in terms:
            row[idx] += coef
        self.a.append(row / sigma)
        self.b.append(target / sigma)

    def information(self) -> tuple[np.ndarray, np.ndarray]:
        if not self.a:
            return np.zeros((self.n, self.n)), np.zeros(self.n)
        a = np.array(self.a)
        return a.T @ a, a.T @ np.array(self.b)


@lru_cache(maxsize=256)
def motion_whitener(dt: float, q: float) -> np.ndarray:
    """W with W^T W = cov^-1 for the white-noise-on-acceleration covariance of one axis over
    dt, q [[dt^3/3, dt^2/2], [dt^2/2, dt]] (read-only: shared by every link of that dt)."""
    cov = q * np.array([[dt ** 3 / 3.0, dt ** 2 / 2.0], [dt ** 2 / 2.0, dt]])
    w = np.linalg.cholesky(np.linalg.inv(cov)).T
    w.setflags(write=False)
    return w


def link_factors(p: LocalizationProblem, lay: StateLayout, k: int, jump_m: float | None,
                 direction: np.ndarray | None) -> Link:
    """The transition factors of ``LocalizationProblem.transition_factors`` between epochs
    k-1 and k and epoch k's unary factors, as a ``Link``."""
    s, ep, ns = p.settings, p.ep, lay.ns
    dt = float(ep.times[k] - ep.times[k - 1])
    rows = LinearRows(2 * ns)
    x0, v0, d0 = slice(0, 3), slice(3, 6), 6
    x1, v1, d1 = slice(ns, ns + 3), slice(ns + 3, ns + 6), ns + 6
    # white noise on acceleration: [x1 - x0 - v0 dt, v1 - v0] ~ N(0, q [[dt^3/3, dt^2/2],
    # [dt^2/2, dt]]) per axis (GTSAM's WnoaMotionFactorPoint3)
    w = motion_whitener(dt, float(s.motion_q_m2ps3))
    for axis in range(3):
        e_pos = np.zeros(2 * ns)
        e_pos[[ns + axis, axis, 3 + axis]] = [1.0, -1.0, -dt]
        e_vel = np.zeros(2 * ns)
        e_vel[[ns + 3 + axis, 3 + axis]] = [1.0, -1.0]
        for r in w @ np.array([e_pos, e_vel]):
            rows.a.append(r)
            rows.b.append(0.0)
    pn = s.process_noise()
    sig_b, sig_d = G.clock_sigmas(dt, pn)
    for i, g in enumerate(lay.gnss):
        b0, b1 = 7 + i, ns + 7 + i
        if jump_m is None:
            rows.add([(b1, 1.0), (b0, -1.0), (d0, -dt)], 0.0, sig_b)
        else:
            rows.add([(b1, 1.0), (b0, -1.0), (d0, -dt)], jump_m, pn.jump_sigma_m)
            if g != p.ref:
                rows.add([(b1, 1.0), (ns + 7 + lay.gnss.index(p.ref), -1.0)],
                         p.isb_at(k).get(g, 0.0), pn.isb_sigma_m)
    rows.add([(d1, 1.0), (d0, -1.0)], 0.0, sig_d)
    step = p.odometry_step(k - 1, k, direction)
    distance = None
    if step is not None:
        if step.vertical is not None:
            rows.add([(v1, step.vertical[0])], 0.0, step.vertical[1])
        if step.stop_sigma_mps is not None:
            for axis in range(3):
                rows.add([(ns + 3 + axis, 1.0)], 0.0, step.stop_sigma_mps)
        distance = step.distance
        if step.heading is not None:
            a1, a0, sig = step.heading
            for r in range(len(sig)):
                rows.add([(v1, a1[r]), (v0, a0[r])], 0.0, sig[r])
    for up, sigma in unary_terms(p):
        rows.add([(v1, up)], 0.0, sigma)
    L, l = rows.information()
    return Link(L, l, distance)


def unary_terms(p: LocalizationProblem) -> list[tuple[np.ndarray, float]]:
    """``LocalizationProblem.unary_factors`` as (up vector on the velocity, sigma) rows."""
    s = p.settings
    return [(p.frame[2], s.vertical_velocity_sigma_mps)] if s.vertical_velocity_sigma_mps else []


@dataclass
class Prior:
    """A Gaussian on the oldest epoch's state s: cost 0.5 d^T H d - b^T d, d = s - s_lin."""

    H: np.ndarray
    b: np.ndarray
    s_lin: np.ndarray


def start_prior(p: LocalizationProblem, lay: StateLayout, st: EpochState) -> Prior:
    """``LocalizationProblem.prior_factors`` and the unary factors of a chain's first epoch."""
    sx, sv, sb, sd = p.prior_sigmas()
    sig = np.r_[np.full(3, sx), np.full(3, sv), sd, np.full(len(lay.gnss), sb)]
    H = np.diag(1.0 / sig ** 2)
    for up, sigma in unary_terms(p):
        a = np.zeros(lay.ns)
        a[3:6] = up / sigma
        H += np.outer(a, a)
    s_lin = lay.pack(st)
    # unary rows a s = 0 at s_lin: b = a^T (0 - a s_lin)
    b = np.zeros(lay.ns)
    for up, sigma in unary_terms(p):
        a = np.zeros(lay.ns)
        a[3:6] = up / sigma
        b -= a * (a @ s_lin)
    return Prior(H, b, s_lin)


@lru_cache(maxsize=64)
def _band_index(n_w: int, ns: int):
    """Flat scatter indices of the diagonal (lower triangle) and sub-diagonal blocks of a
    block-tridiagonal matrix into LAPACK's lower banded storage, held transposed (row-major
    (n_w ns, 2 ns), i.e. the Fortran-ordered (2 ns, n_w ns) that LAPACK reads in place):
    (destinations, sources in the flattened Hd) and (destinations, sources in Ho)."""
    tr, tc = np.tril_indices(ns)
    cols = np.arange(n_w)[:, None] * ns
    blocks = np.arange(n_w)[:, None] * (ns * ns)
    band = 2 * ns
    d_dst = ((cols + tc) * band + (tr - tc)).ravel()
    d_src = (blocks + tr * ns + tc).ravel()
    r, c = np.meshgrid(np.arange(ns), np.arange(ns), indexing="ij")
    r, c = r.ravel(), c.ravel()
    o_dst = ((cols[:-1] + c) * band + (ns + r - c)).ravel()
    o_src = (blocks[:-1] + r * ns + c).ravel()
    return (d_dst, d_src), (o_dst, o_src)


def solve_block_tridiagonal(Hd: np.ndarray, Ho: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve the symmetric positive definite block-tridiagonal system with diagonal blocks
    Hd (n, ns, ns), sub-diagonal blocks Ho (n-1, ns, ns) (Ho[i] = H[i+1, i]) and right-hand
    side rhs (n, ns) by LAPACK's banded Cholesky (``pbsv``, as ``scipy.linalg.solveh_banded``
    calls it, on a band built in the order LAPACK reads, so nothing is copied); LinAlgError
    when it is not positive definite."""
    n_w, ns = rhs.shape
    (d_dst, d_src), (o_dst, o_src) = _band_index(n_w, ns)
    band = np.zeros((n_w * ns, 2 * ns))
    flat = band.reshape(-1)
    flat[d_dst] = Hd.reshape(-1)[d_src]
    if n_w > 1:
        flat[o_dst] = Ho.reshape(-1)[o_src]
    _, x, info = dpbsv(band.T, rhs.reshape(-1), lower=1, overwrite_ab=1)
    if info > 0:
        raise np.linalg.LinAlgError(f"{info}th leading minor not positive definite")
    if info < 0:
        raise ValueError(f"illegal value in {-info}th argument of internal pbsv")
    return x.reshape(n_w, ns)


class RowSpecs:
    """The pseudorange rows of the window (concatenated over its epochs): global row index,
    window epoch, constellation index, and the FactorNoise of each as arrays."""

    FIELDS = ("ridx", "rep", "rg", "shift", "sigma", "kcode", "kc", "kc2", "mix", "sw_shift",
              "sw_sigma", "sw_m2", "sw_la", "sw_mus", "sw_sds")
    _INT = ("ridx", "rep", "rg", "kcode", "mix")
    #: a switch row's max-mixture components, (rows, K) padded with NaN
    _COMPONENTS = ("sw_la", "sw_mus", "sw_sds")

    def __init__(self):
        for f in self.FIELDS:
            setattr(self, f, np.zeros((0, 0) if f in self._COMPONENTS else 0,
                                      np.int64 if f in self._INT else np.float64))

    @staticmethod
    def of_epoch(p: LocalizationProblem, e: EpochProblem, keys: list[str]) -> dict:
        """The row arrays of epoch e (``keys``: mixture keys seen so far, extended)."""
        sl = p.ep.rows(e.k)
        ridx = np.flatnonzero(e.mask) + sl.start
        fn = e.factor_noise
        mix = []
        for f in fn:
            if f.mixture is not None and f.mixture not in keys:
                keys.append(f.mixture)
            mix.append(-1 if f.mixture is None else keys.index(f.mixture))
        gi = {g: i for i, g in enumerate(p.gnss)}
        # a switch row keeps its guard in the kernel fields and its inlier in sw_*
        kern = [f.kernel if f.switch is None else f.switch.guard for f in fn]
        nan = float("nan")
        n_comp = max([0] + [len(f.switch.components) for f in fn if f.switch is not None])
        comp = np.full((3, len(fn), n_comp), nan)
        for j, f in enumerate(fn):
            if f.switch is not None and f.switch.components:
                comp[:, j, :len(f.switch.components)] = np.array(f.switch.components).T
        return {"ridx": ridx, "rg": np.array([gi[g] for g in p.ep.gnss[ridx]], np.int64),
                "shift": np.array([f.shift_m if f.switch is None else 0.0 for f in fn]),
                "sigma": np.array([f.sigma_m if f.switch is None else f.switch.guard_sigma_m
                                   for f in fn]),
                "kcode": np.array([KERNEL_CODES[k.name] for k in kern], np.int64),
                "kc": np.array([k.c for k in kern], np.float64),
                "kc2": np.array([k.second for k in kern], np.float64),
                "mix": np.array(mix, np.int64),
                "sw_shift": np.array([nan if f.switch is None else f.switch.shift_m for f in fn]),
                "sw_sigma": np.array([nan if f.switch is None else f.switch.sigma_m for f in fn]),
                "sw_m2": np.array([nan if f.switch is None else f.switch.m2 for f in fn]),
                "sw_la": comp[0], "sw_mus": comp[1], "sw_sds": comp[2]}

    def append(self, rows: dict, epoch_index: int) -> None:
        n = len(rows["ridx"])
        for f in self.FIELDS:
            new = np.full(n, epoch_index, np.int64) if f == "rep" else rows[f]
            old = getattr(self, f)
            if f in self._COMPONENTS and old.shape[1] != new.shape[1]:
                k = max(old.shape[1], new.shape[1])
                old, new = (np.pad(a, ((0, 0), (0, k - a.shape[1])), constant_values=np.nan)
                            for a in (old, new))
            setattr(self, f, np.concatenate([old, new]))

    def keep(self, sel: np.ndarray | slice) -> None:
        for f in self.FIELDS:
            setattr(self, f, getattr(self, f)[sel])

    def in_order(self) -> bool:
        """Whether the rows are in window-epoch order (as the solver appends them)."""
        return bool((self.rep[1:] >= self.rep[:-1]).all())

    def of_window_epoch(self, j: int) -> np.ndarray | slice:
        """The rows of window epoch j: a slice when the rows are in epoch order."""
        if self.in_order():
            lo, hi = np.searchsorted(self.rep, [j, j + 1])
            return slice(int(lo), int(hi))
        return self.rep == j

    def drop_epochs_before(self, j: int) -> None:
        """Forget the rows of window epochs < j and renumber the rest."""
        self.keep(slice(int(np.searchsorted(self.rep, j)), None) if self.in_order()
                  else self.rep >= j)
        self.rep = self.rep - j

    def replace_epoch(self, rows: dict, epoch_index: int) -> None:
        if self.in_order() and (len(self.rep) == 0 or self.rep[-1] <= epoch_index):
            self.keep(slice(0, int(np.searchsorted(self.rep, epoch_index))))
        else:
            self.keep(self.rep != epoch_index)
        self.append(rows, epoch_index)


def range_model(p: LocalizationProblem, S: np.ndarray, R: RowSpecs, idx: np.ndarray | slice):
    """Per pseudorange row ``idx``: the satellite position, the receiver-to-satellite vector
    d and its length at the states S, and f0, the modelled (range + Sagnac + clock) minus
    the measured pseudorange (m)."""
    ridx, rep, rg = R.ridx[idx], R.rep[idx], R.rg[idx]
    ep = p.ep
    x = S[rep, 0:3]
    clk = S[rep, 7 + rg]
    sat = ep.sat[ridx]
    d = sat - x
    rng = norm_last(d)
    w_c = OMEGA_E_RADPS / C_MPS
    f0 = rng + w_c * (sat[:, 0] * x[:, 1] - sat[:, 1] * x[:, 0]) + clk - ep.rho_m[ridx]
    return sat, d, rng, f0


def max_mixture_choice(res, shift, sigma, log_scaling, means, sds):
    """Per switch row, the inlier (shift, sigma) at the residual ``res`` (m): the component
    maximising a_k exp(-((res - μ_k) / σ_k)^2 / 2) where the row has components (NaN
    padding: none), its one inlier ``shift``, ``sigma`` elsewhere."""
    has = np.isfinite(log_scaling[:, 0])
    if not has.any():
        return shift, sigma
    k = max_mixture_index(res[has], log_scaling[has], means[has], sds[has])
    i = np.arange(k.size)
    shift, sigma = shift.copy(), sigma.copy()
    shift[has], sigma[has] = means[has][i, k], sds[has][i, k]
    return shift, sigma


def pseudorange_terms(p: LocalizationProblem, lay: StateLayout, S: np.ndarray, R: RowSpecs,
                      sel: np.ndarray | None, mixtures: dict, keys: list[str]):
    """Per pseudorange row (or the rows ``sel``): the Jacobian row of the modelled range over
    its epoch's state (n, ns), and the Gauss-Newton terms h = sum_r c_r^2, g = sum_r c_r e_r
    of its whitened rows e_r (c_r = d e_r / d modelled)."""
    idx = slice(None) if sel is None else sel
    ridx, rg = R.ridx[idx], R.rg[idx]
    ep = p.ep
    sat, d, rng, f0 = range_model(p, S, R, idx)
    w_c = OMEGA_E_RADPS / C_MPS
    n = len(ridx)
    J = np.zeros((n, lay.ns))
    J[:, 0:3] = -d / rng[:, None]
    J[:, 0] -= w_c * sat[:, 1]
    J[:, 1] += w_c * sat[:, 0]
    J[np.arange(n), 7 + rg] = 1.0
    h = np.zeros(n)
    g = np.zeros(n)
    mix = R.mix[idx]
    with_mixture = np.zeros(n, bool)
    if n and mix[0] >= 0 and keys[mix[0]] in mixtures and (mix == mix[0]).all():
        ids, whole = mix[:1], True  # every row whitened by one mixture (the usual case)
    else:
        ids, whole = np.unique(mix[mix >= 0]), False
    for m_id in ids:
        rows_mix = mixtures.get(keys[m_id])
        if rows_mix is None:
            continue
        m = slice(None) if whole else mix == m_id
        with_mixture[m] = True
        scale = ep.sigma_m[ridx[m]] if rows_mix.per_sigma else np.ones(len(ridx[m]))
        e, de = rows_mix.rows(-f0[m] / scale)
        c = -de / scale[:, None]
        h[m] = (c * c).sum(axis=1)
        g[m] = (c * e).sum(axis=1)
    plain = ~with_mixture
    if not whole and plain.any():
        sigma = R.sigma[idx][plain].copy()
        shift = R.shift[idx][plain].copy()
        kcode = R.kcode[idx][plain].copy()
        # switch rows: the inlier Gaussian where its squared whitened residual is below m2
        sw_sigma = R.sw_sigma[idx][plain]
        sw = np.isfinite(sw_sigma)
        if sw.any():
            sw_shift = R.sw_shift[idx][plain]
            if R.sw_la.shape[1]:
                sw_shift, sw_sigma = max_mixture_choice(
                    -f0[plain], sw_shift, sw_sigma, R.sw_la[idx][plain],
                    R.sw_mus[idx][plain], R.sw_sds[idx][plain])
            u_in = (-f0[plain][sw] - sw_shift[sw]) / sw_sigma[sw]
            inl = np.flatnonzero(sw)[u_in * u_in < R.sw_m2[idx][plain][sw]]
            sigma[inl], shift[inl], kcode[inl] = sw_sigma[inl], sw_shift[inl], 0
        fk = f0[plain] + shift
        u = -fk / sigma
        wgt = np.ones(int(plain.sum()))
        for code in np.unique(kcode[kcode > 0]):
            m = kcode == code
            wgt[m] = _KERNEL_ROWS[int(code)].weight(u[m], R.kc[idx][plain][m],
                                                    R.kc2[idx][plain][m])
        h[plain] = wgt / sigma ** 2
        g[plain] = wgt * fk / sigma ** 2
    return J, h, g, f0


class RateRows(RowSpecs):
    """The range-rate (Doppler) rows of the window: global row index and window epoch."""

    FIELDS = ("ridx", "rep")
    _INT = ("ridx", "rep")

    @staticmethod
    def of_epoch(p: LocalizationProblem, e: EpochProblem) -> dict:
        """The range-rate rows of epoch e: its used pseudoranges that have a range rate."""
        ep = p.ep
        if not p.settings.use_doppler or ep.rate_mps is None:
            return {"ridx": np.zeros(0, np.int64)}
        ridx = np.flatnonzero(e.mask) + ep.rows(e.k).start
        return {"ridx": ridx[np.isfinite(ep.rate_mps[ridx])]}


def range_rate_terms(p: LocalizationProblem, S: np.ndarray, ridx: np.ndarray,
                     rep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per range-rate row: the Jacobian (n, 3) of the modelled range rate over the receiver
    velocity, and the measured minus modelled range rate (m/s, before the epoch's common
    rate). Modelled: (v_sat - v) . u + the rate of the Sagnac term, u the unit vector from the
    receiver to the satellite (its change with the position, about 1e-4 (m/s)/m, is left
    out of the Jacobian)."""
    ep = p.ep
    x, v = S[rep, 0:3], S[rep, 3:6]
    sat, vs = ep.sat[ridx], ep.sat_vel[ridx]
    d = sat - x
    u = d / norm_last(d)[:, None]
    w_c = OMEGA_E_RADPS / C_MPS
    model = (np.sum((vs - v) * u, axis=1)
             + w_c * (vs[:, 0] * x[:, 1] + sat[:, 0] * v[:, 1]
                      - vs[:, 1] * x[:, 0] - sat[:, 1] * v[:, 0]))
    jac = -u
    jac[:, 0] -= w_c * sat[:, 1]
    jac[:, 1] += w_c * sat[:, 0]
    return jac, ep.rate_mps[ridx] - model


def range_rate_blocks(p: LocalizationProblem, S: np.ndarray, ridx: np.ndarray,
                      rep: np.ndarray, cauchy_c: float | None):
    """Per window epoch with range rates: (epochs, H (m, 3, 3), r (m, 3)), the Gauss-Newton
    terms of its rows on the velocity with the epoch's common rate eliminated (the Schur
    complement of a free rate per epoch: H = sum W J J' - (sum W J)(sum W J)' / sum W),
    robust by IRLS with a Cauchy of constant ``cauchy_c`` (None: Gaussian) on the residual
    less the epoch's weighted mean."""
    if len(ridx) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 3, 3)), np.zeros((0, 3))
    order = np.argsort(rep, kind="stable")
    ridx, rep = ridx[order], rep[order]
    jac, e = range_rate_terms(p, S, ridx, rep)
    sig = p.ep.rate_sigma_mps[ridx]
    starts = np.flatnonzero(np.r_[True, rep[1:] != rep[:-1]])
    group = np.cumsum(np.r_[False, rep[1:] != rep[:-1]])
    w0 = 1.0 / sig ** 2
    mean = np.add.reduceat(w0 * e, starts) / np.add.reduceat(w0, starts)
    wgt = (np.ones_like(e) if cauchy_c is None
           else K.weight("cauchy", (e - mean[group]) / sig, cauchy_c))
    W = wgt * w0
    sw = np.add.reduceat(W, starts)
    swj = np.add.reduceat(W[:, None] * jac, starts)
    swe = np.add.reduceat(W * e, starts)
    H = (np.add.reduceat(W[:, None, None] * jac[:, :, None] * jac[:, None, :], starts)
         - swj[:, :, None] * swj[:, None, :] / sw[:, None, None])
    r = np.add.reduceat((W * e)[:, None] * jac, starts) - swj * (swe / sw)[:, None]
    return rep[starts], H, r


class Window:
    """The epochs of the sliding window, their factors and the solver's state."""

    def __init__(self, p: LocalizationProblem):
        self.p = p
        self.lay = StateLayout(p.gnss)
        self.keys: list[str] = []
        eff = p.settings.doppler_cauchy_efficiency
        self.rate_c = None if eff is None else K.tuning_constant("cauchy", eff)
        self.start(p.first_fix, p.wls_state(p.first_fix))

    def start(self, k: int, st: EpochState) -> None:
        """A new chain at epoch k with its loose priors (no pseudorange rows)."""
        n2 = 2 * self.lay.ns
        self.first = k
        self.S = self.lay.pack(st)[None, :]
        # the link into each window epoch (row 0, the oldest epoch's, unused): its linear
        # information and the odometry distance (NaN: none)
        self.L = np.zeros((1, n2, n2))
        self.l = np.zeros((1, n2))
        self.dist = np.full((1, 2), np.nan)
        self.prior = start_prior(self.p, self.lay, st)
        self.R = RowSpecs()
        self.D = RateRows()

    @property
    def n(self) -> int:
        return len(self.S)

    @property
    def last(self) -> int:
        return self.first + self.n - 1

    def push(self, e: EpochProblem, link: Link) -> None:
        """Epoch e (the one after ``last``) with its link and pseudorange rows."""
        self.S = np.vstack([self.S, self.lay.pack(e.initial)])
        self.L = np.concatenate([self.L, link.L[None]])
        self.l = np.vstack([self.l, link.l])
        self.dist = np.vstack([self.dist, link.distance or (np.nan, np.nan)])
        self.add_rows(e)

    def add_rows(self, e: EpochProblem) -> None:
        self.R.replace_epoch(RowSpecs.of_epoch(self.p, e, self.keys), e.k - self.first)
        self.D.replace_epoch(RateRows.of_epoch(self.p, e), e.k - self.first)

    def _rate_blocks(self, sel):
        """Per-epoch Gauss-Newton terms of the range-rate rows (all, or ``sel``) on the whole
        state vector: (epochs, H (m, ns, ns), r (m, ns))."""
        D = self.D
        ridx, rep = (D.ridx, D.rep) if sel is None else (D.ridx[sel], D.rep[sel])
        eps, h3, r3 = range_rate_blocks(self.p, self.S, ridx, rep, self.rate_c)
        ns = self.lay.ns
        H = np.zeros((len(eps), ns, ns))
        r = np.zeros((len(eps), ns))
        H[:, 3:6, 3:6] = h3
        r[:, 3:6] = r3
        return eps, H, r

    def state(self, k: int) -> EpochState:
        return self.lay.unpack(self.S[k - self.first])

    # ------------------------------------------------------------------ Gauss-Newton
    def _link_terms(self, i0: int, i1: int):
        """Information (H2, r2) of the links into window epochs i0..i1-1 (from their
        predecessors) at the current states: (m, 2ns, 2ns), (m, 2ns)."""
        ns = self.lay.ns
        L = self.L[i0:i1]
        z = np.hstack([self.S[i0 - 1:i1 - 1], self.S[i0:i1]])
        r2 = self.l[i0:i1] - np.einsum("nij,nj->ni", L, z)
        H2 = L.copy()
        d, sig = self.dist[i0:i1, 0], self.dist[i0:i1, 1]
        has = np.flatnonzero(np.isfinite(d))
        if has.size:
            # the distance row's Jacobian is j on the new position and -j on the old one:
            # its outer product is +-(j j^T) in the four position blocks, zero elsewhere
            at = slice(None) if has.size == len(d) else has
            dx = z[has, ns:ns + 3] - z[has, 0:3]
            nrm = np.maximum(norm_last(dx), 1e-9)
            j1 = dx / (nrm * sig[has])[:, None]
            j0 = -j1
            jj = j1[:, :, None] * j1[:, None, :]
            p0, p1 = slice(0, 3), slice(ns, ns + 3)
            H2[at, p0, p0] += jj
            H2[at, p0, p1] -= jj
            H2[at, p1, p0] -= jj
            H2[at, p1, p1] += jj
            t = ((nrm - d[has]) / sig[has])[:, None]
            r2[at, p0] -= j0 * t
            r2[at, p1] -= j1 * t
        return H2, r2

    def _row_blocks(self, sel, mixtures):
        """Per-epoch sums of the pseudorange rows' Gauss-Newton terms: (epochs, H, r). A row's
        Jacobian is [d range/d position (3), 1 at its constellation's clock], so the sums are
        taken over those entries: position x position, position x clock, clock x clock."""
        J, h, g, _ = pseudorange_terms(self.p, self.lay, self.S, self.R, sel, mixtures,
                                       self.keys)
        rep = self.R.rep if sel is None else self.R.rep[sel]
        rg = self.R.rg if sel is None else self.R.rg[sel]
        if len(rep) == 0:
            return np.zeros(0, np.int64), None, None
        ns, G_ = self.lay.ns, len(self.lay.gnss)
        starts = np.flatnonzero(np.concatenate(([True], rep[1:] != rep[:-1])))
        a = J[:, 0:3]
        onehot = np.zeros((len(h), G_))
        onehot[np.arange(len(h)), rg] = 1.0
        ha = h[:, None] * a
        xx = np.add.reduceat(ha[:, :, None] * a[:, None, :], starts, axis=0)
        xb = np.add.reduceat(ha[:, :, None] * onehot[:, None, :], starts, axis=0)
        bb = np.add.reduceat(h[:, None] * onehot, starts, axis=0)
        gx = np.add.reduceat(g[:, None] * a, starts, axis=0)
        gb = np.add.reduceat(g[:, None] * onehot, starts, axis=0)
        n_e = len(starts)
        H = np.zeros((n_e, ns, ns))
        H[:, 0:3, 0:3] = xx
        H[:, 0:3, 7:] = xb
        H[:, 7:, 0:3] = np.transpose(xb, (0, 2, 1))
        H[:, 7 + np.arange(G_), 7 + np.arange(G_)] = bb
        r = np.zeros((n_e, ns))
        r[:, 0:3] = -gx
        r[:, 7:] = -gb
        return rep[starts], H, r

    def normal_equations(self, mixtures: dict):
        ns, n_w = self.lay.ns, self.n
        Hd = np.zeros((n_w, ns, ns))
        Ho = np.zeros((max(n_w - 1, 0), ns, ns))
        rhs = np.zeros((n_w, ns))
        pr = self.prior
        Hd[0] += pr.H
        rhs[0] += pr.b - pr.H @ (self.S[0] - pr.s_lin)
        if n_w > 1:
            H2, r2 = self._link_terms(1, n_w)
            Hd[:-1] += H2[:, :ns, :ns]
            Hd[1:] += H2[:, ns:, ns:]
            Ho[:] = H2[:, ns:, :ns]
            rhs[:-1] += r2[:, :ns]
            rhs[1:] += r2[:, ns:]
        for eps, Hr, rr in (self._row_blocks(None, mixtures), self._rate_blocks(None)):
            if len(eps):
                Hd[eps] += Hr
                rhs[eps] += rr
        return Hd, Ho, rhs

    def solve(self, iterations: int, mixtures: dict) -> None:
        """``iterations`` Gauss-Newton steps on the whole window."""
        for _ in range(iterations):
            Hd, Ho, rhs = self.normal_equations(mixtures)
            delta = solve_block_tridiagonal(Hd, Ho, rhs)
            if not np.isfinite(delta).all():
                raise np.linalg.LinAlgError("non-finite window step")
            self.S = self.S + delta

    # ------------------------------------------------------------------ marginalisation
    def marginalise_first(self, mixtures: dict) -> None:
        """Eliminate the oldest epoch into a prior on the next, linearised at the current
        states (its pseudorange weights frozen there)."""
        ns = self.lay.ns
        pr = self.prior
        A = pr.H.copy()
        ra = pr.b - pr.H @ (self.S[0] - pr.s_lin)
        for eps, Hr, rr in (self._row_blocks(self.R.of_window_epoch(0), mixtures),
                            self._rate_blocks(self.D.of_window_epoch(0))):
            if len(eps):
                A += Hr[0]
                ra += rr[0]
        H2, r2 = self._link_terms(1, 2)
        A += H2[0, :ns, :ns]
        ra += r2[0, :ns]
        B = H2[0, ns:, :ns]
        sol = np.linalg.solve(A, np.column_stack([B.T, ra]))
        H = H2[0, ns:, ns:] - B @ sol[:, :ns]
        b = r2[0, ns:] - B @ sol[:, ns]
        self.prior = Prior(0.5 * (H + H.T), b, self.S[1].copy())

    def drop_first(self) -> None:
        self.S, self.L, self.l, self.dist = self.S[1:], self.L[1:], self.l[1:], self.dist[1:]
        self.R.drop_epochs_before(1)
        self.D.drop_epochs_before(1)
        self.first += 1

    def residuals(self, sel=None) -> np.ndarray:
        """Measured minus modelled (m) of the window's rows (or ``sel``) at the states."""
        return -range_model(self.p, self.S, self.R, slice(None) if sel is None else sel)[3]


def resolve_epoch(p: LocalizationProblem, w: Window, e: EpochProblem, mixtures: dict
                  ) -> EpochState:
    """The lock-on guard's re-solve of the newest epoch e: Gaussian pseudoranges first,
    then its model's noise at the residuals of that solution."""
    k, iters = e.k, p.settings.window_iterations
    e.factor_noise = _GAUSSIAN.factor_noise(e.context, None)
    w.add_rows(e)
    w.solve(iters, mixtures)
    e.factor_noise = e.noise.factor_noise(e.context, p.residuals(k, w.state(k))[e.mask])
    w.add_rows(e)
    w.solve(iters, mixtures)
    return w.state(k)


def run_window(p: LocalizationProblem, rec: OnlineRecord) -> None:
    """Epoch-by-epoch sliding-window estimate into ``rec`` (``rec.smooth``: each epoch's
    estimate when it left the window)."""
    s, ep = p.settings, p.ep
    w = Window(p)
    prev: EpochState | None = None
    anchor = None
    t_chain = float(ep.times[p.first_fix])
    fit_window = p.noise.uses_window
    fit_delayed = p.noise.uses_delayed
    warm_model = p.noise.warmup_noise() or _GAUSSIAN

    def drop_before(j: int, marginalise: bool = True) -> None:
        mixtures = p.noise.mixtures()
        while w.first < j:
            rec.smooth[w.first] = w.S[0, 0:3]
            if fit_delayed and marginalise:
                oldest = w.R.rep == 0
                if oldest.any():
                    ridx = w.R.ridx[oldest]
                    k0 = w.first
                    ctx = EpochContext(k0, float(ep.times[k0]), ep.sv_id[ridx], ep.gnss[ridx],
                                       ep.sigma_m[ridx])
                    p.noise.observe_delayed(ctx, w.residuals(oldest))
            if marginalise and w.n > 1:
                try:
                    w.marginalise_first(mixtures)
                except np.linalg.LinAlgError:
                    p.events.append({"event": "marginalisation_failed",
                                     "time_gps_s": float(ep.times[w.first + 1])})
                    w.prior = start_prior(p, w.lay, w.state(w.first + 1))
            if w.n > 1:
                w.drop_first()
            else:
                w.first += 1

    for k in range(p.first_fix, ep.n):
        t = ep.times[k]
        t0 = time.perf_counter()
        c0 = time.thread_time()
        chained = prev is not None
        initial = p.predict(k, prev, anchor) if chained else p.wls_state(k)
        if not chained:
            t_chain = t
        # Adaptive models: Gaussian (or their own warm-up model) for online_warmup_s after
        # a (re)start, so that their windows start clean. Static kernels need no warm-up
        # here, the re-solved window recovers them (a Gaussian start on Berlin: first 100 s,
        # one-sided Cauchy 50 %, 7.7 -> 11.9 m).
        warm = p.noise.iterative and t - t_chain < s.online_warmup_s
        e = p.epoch(k, initial, chained, warm_model if warm else p.noise,
                    None if prev is None else prev.x)
        rec.n_sats[k] = e.n_used
        if chained:
            w.push(e, link_factors(p, w.lay, k, e.jump_m, initial.v))
        else:
            w.start(k, initial)
            w.add_rows(e)
        j = w.first
        while ep.times[j] < t - s.window_s:
            j += 1
        drop_before(j)
        bridged = e.n_used < s.min_sats
        failed = False
        try:
            mixtures = p.noise.mixtures()
            w.solve(s.window_iterations, mixtures)
            est = w.state(k)
            # adaptive models: re-choose the newest epoch's hypotheses at the solution, as the
            # fixed-lag smoother's noise rounds do (rows a shared mixture whitens need none)
            exact = all(f.mixture in mixtures for f in e.factor_noise)
            rounds = s.max_noise_rounds - 1 if e.noise.iterative and e.factor_noise else 0
            for _ in range(0 if exact else rounds):
                fn = e.noise.factor_noise(e.context, p.residuals(k, est)[e.mask])
                if [f.hypothesis for f in fn] == [f.hypothesis for f in e.factor_noise]:
                    break
                e.factor_noise = fn
                w.add_rows(e)
                w.solve(s.window_iterations, mixtures)
                est = w.state(k)
            if e.noise.name != "gaussian" and p.locked_on(e, est):
                p.events.append({"event": "lock_on_resolved", "time_gps_s": float(t)})
                est = resolve_epoch(p, w, e, mixtures)
        except SOLVE_ERRORS as exc:  # a numerical failure must not stop the run; a bug must
            p.record_solve_failure(t, exc)
            est = initial
            failed = bridged = True
        diverged = (not (np.isfinite(est.x).all() and np.isfinite(est.v).all())
                    or (chained and np.linalg.norm(est.x - initial.x) > s.divergence_step_m)
                    or (p.wls_ok[k] and np.linalg.norm(est.x - p.x0[k]) > s.divergence_wls_m))
        if diverged:
            p.events.append({"event": "diverged", "time_gps_s": float(t), "mode": "online"})
            est = p.wls_state(k)
            t_chain = t  # restarted from WLS: warm up again
            rec.status[k] = "reinitialised"
        elif bridged:
            rec.status[k] = "bridged"
        if diverged or failed:
            drop_before(k, marginalise=False)
            w.start(k, est)
        elif fit_window:
            # the rows of the epochs at least mixture_fit_delay_s old: re-solved with the
            # satellites that followed them, less pulled than the newest ones
            times = ep.times[w.first + w.R.rep]
            used = times <= t - s.mixture_fit_delay_s
            if used.any():
                used = slice(None) if used.all() else used
                ridx = w.R.ridx[used]
                p.noise.observe_window(times[used], ep.gnss[ridx], ep.sigma_m[ridx],
                                       w.residuals(used))
        rec.close_epoch(e, est, None if prev is None else prev.x, t0, c0)
        prev = est
        anchor = p.update_anchor(anchor, k, est.v)
    for j in range(w.first, w.last + 1):
        rec.smooth[j] = w.S[j - w.first, 0:3]
