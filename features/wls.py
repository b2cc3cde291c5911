"""Per-epoch iterative weighted least squares: position + one receiver clock per constellation.

All epochs are solved together as one batch of small Gauss-Newton problems over padded
(epoch x satellite) arrays: one ``np.linalg.solve`` on an (E, P, P) stack per iteration.

Pseudorange model (``features.schemas``): pseudorange_m = |p_sv - p| + sagnac(p, p_sv)
+ b[gnss] - clock_sv_m + iono_m + tropo_m, b in metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .columns import Columns, str_array
from .constants import C_MPS, OMEGA_E_RADPS
from .geometry import ecef_to_enu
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


def _pad(epoch: np.ndarray, n_epochs: int):
    """Slot of each observation inside its epoch, for padded (E, M) arrays."""
    order_ok = np.all(np.diff(epoch) >= 0)
    if not order_ok:
        raise ValueError("observations must be sorted by epoch")
    starts = np.searchsorted(epoch, np.arange(n_epochs))
    slot = np.arange(len(epoch)) - starts[epoch]
    return slot, int(slot.max()) + 1 if len(slot) else 0


def _robust_weight(u: np.ndarray, kind: str, k: float) -> np.ndarray:
    a = np.abs(u)
    if kind == "huber":
        return np.where(a <= k, 1.0, k / np.maximum(a, 1e-12))
    if kind == "cauchy":
        return 1.0 / (1.0 + (u / k) ** 2)
    if kind == "none":
        return np.ones_like(u)
    raise ValueError(f"unknown robust kernel '{kind}' (none, huber, cauchy)")


def solve_epochs(times: np.ndarray, epoch: np.ndarray, clock_idx: np.ndarray, n_clocks: int,
                 sv_xyz: np.ndarray, y_m: np.ndarray, var_m2: np.ndarray,
                 settings: WlsSettings = WlsSettings(), x0=None):
    """Core batch solver over flat observation arrays sorted by ``epoch`` (0..E-1).

    ``y_m``: corrected pseudoranges (pseudorange + clock_sv - iono - tropo). Returns
    (xyz (E,3), clocks (E,K) m, ok (E,), n_sats (E,), residual (N,) m) with NaN where not ok.
    """
    n_ep = len(times)
    n_obs = len(y_m)
    P = 3 + n_clocks
    xyz = np.zeros((n_ep, 3))
    if x0 is not None and np.all(np.isfinite(x0)) and np.linalg.norm(x0) > 1e6:
        xyz[:] = np.asarray(x0, dtype=np.float64).reshape(3)
    clocks = np.zeros((n_ep, n_clocks))
    ok = np.zeros(n_ep, dtype=bool)
    resid = np.full(n_obs, np.nan)
    n_sats = np.bincount(epoch, minlength=n_ep).astype(np.int64) if n_obs else \
        np.zeros(n_ep, np.int64)
    if n_obs == 0:
        return np.full((n_ep, 3), np.nan), np.full((n_ep, n_clocks), np.nan), ok, n_sats, resid
    slot, M = _pad(epoch, n_ep)
    S = np.zeros((n_ep, M, 3))
    Y = np.zeros((n_ep, M))
    W0 = np.zeros((n_ep, M))
    CI = np.zeros((n_ep, M), dtype=np.int64)
    S[epoch, slot] = sv_xyz
    Y[epoch, slot] = y_m
    W0[epoch, slot] = 1.0 / var_m2
    CI[epoch, slot] = clock_idx
    onehot = np.zeros((n_ep, M, n_clocks))
    onehot[epoch, slot, clock_idx] = 1.0
    present = (onehot * (W0[..., None] > 0)).any(axis=1)          # (E, K)
    n_clk_present = present.sum(axis=1)
    enough = n_sats >= 3 + n_clk_present
    absent_reg = np.zeros((n_ep, P, P))
    idx = np.arange(n_clocks) + 3
    absent_reg[:, idx, idx] = (~present).astype(float)

    # one contiguous (E, M) array per coordinate: a reduction over a trailing axis of 3 is
    # about ten times slower than three whole-array operations (the same sums, bit for bit)
    Sx, Sy, Sz = (np.ascontiguousarray(S[..., k]) for k in range(3))

    def model(xyz_, clocks_):
        dx, dy, dz = Sx - xyz_[:, 0, None], Sy - xyz_[:, 1, None], Sz - xyz_[:, 2, None]
        rng = np.sqrt(dx * dx + dy * dy + dz * dz)
        sag = OMEGA_E_RADPS * (Sx * xyz_[:, None, 1] - Sy * xyz_[:, None, 0]) / C_MPS
        b = np.take_along_axis(clocks_, CI, axis=1)
        return (dx, dy, dz), rng, rng + sag + b

    # the parts of the Jacobian that do not change: Sagnac partials and clock columns
    sag_x = OMEGA_E_RADPS * Sy / C_MPS
    sag_y = OMEGA_E_RADPS * Sx / C_MPS
    H = np.empty((n_ep, M, P))
    H[..., 3:] = onehot

    def gauss_newton(W, xyz_, clocks_, iters):
        conv = np.zeros(n_ep, dtype=bool)
        HW = np.empty((n_ep, M, P))
        np.multiply(H[..., 3:], W[..., None], out=HW[..., 3:])
        for _ in range(iters):
            (dx, dy, dz), rng, pred = model(xyz_, clocks_)
            r = Y - pred
            scale = np.maximum(rng, 1.0)
            H[..., 0] = -(dx / scale) - sag_x
            H[..., 1] = -(dy / scale) + sag_y
            H[..., 2] = -(dz / scale)
            np.multiply(H[..., :3], W[..., None], out=HW[..., :3])
            HWt = HW.transpose(0, 2, 1)
            A = HWt @ H + absent_reg
            g = (HWt @ r[..., None])[..., 0]
            A[~enough] = np.eye(P)
            g[~enough] = 0.0
            try:
                dx = np.linalg.solve(A, g[..., None])[..., 0]
            except np.linalg.LinAlgError:
                # an epoch left without redundancy by the robust weights: least norm step
                dx = (np.linalg.pinv(A) @ g[..., None])[..., 0]
            dx[~np.isfinite(dx).all(axis=1)] = 0.0
            xyz_ = xyz_ + dx[:, :3]
            clocks_ = clocks_ + dx[:, 3:]
            conv = np.linalg.norm(dx, axis=1) < max(settings.tol_m, 1e-6)
            if conv[enough].all():
                break
        conv = np.linalg.norm(dx, axis=1) < 1e-2
        return xyz_, clocks_, conv

    # first pass from the start point; epochs that start far away need more iterations
    xyz, clocks, conv = gauss_newton(W0, xyz, clocks, settings.max_iter)
    if settings.robust != "none" and settings.robust_iter > 0:
        sig = np.sqrt(np.where(W0 > 0, 1.0 / np.where(W0 > 0, W0, 1.0), 1.0))
        for _ in range(settings.robust_iter):
            _, _, pred = model(xyz, clocks)
            w = W0 * _robust_weight((Y - pred) / sig, settings.robust, settings.robust_k)
            xyz, clocks, conv = gauss_newton(w, xyz, clocks, 4)
    _, _, pred = model(xyz, clocks)
    r_full = Y - pred
    surf = np.abs(np.linalg.norm(xyz, axis=1) - _EARTH_R_M)
    ok = enough & conv & np.isfinite(xyz).all(axis=1) & (surf < settings.max_surface_offset_m)
    resid = np.where(ok[epoch], r_full[epoch, slot], np.nan)
    xyz[~ok] = np.nan
    clocks = np.where(present & ok[:, None], clocks, np.nan)
    return xyz, clocks, ok, n_sats, resid


def windowed_rss(time_gps_s: np.ndarray, sv_id: np.ndarray, residual_m: np.ndarray,
                 window: int) -> np.ndarray:
    """Causal windowed root-sum-square of each satellite's residuals, m.

    RSS^k_t = sqrt( sum over epochs tau in the last ``window`` receiver epochs up to and
    including t, where satellite k has a residual, of r_{k,tau}^2 ). Epochs are the distinct
    times in ``time_gps_s``; a missing residual (satellite not tracked, epoch not solved)
    contributes nothing. NaN where the current residual is NaN.
    """
    t_codes, t_idx = np.unique(time_gps_s, return_inverse=True)
    s_codes, s_idx = np.unique(str_array(sv_id), return_inverse=True)
    r2 = np.zeros((len(t_codes) + 1, len(s_codes)))
    r = np.asarray(residual_m, dtype=np.float64)
    r2[t_idx + 1, s_idx] = np.where(np.isfinite(r), r * r, 0.0)
    cs = np.cumsum(r2, axis=0)
    lo = np.maximum(t_idx + 1 - window, 0)
    out = np.sqrt(np.maximum(cs[t_idx + 1, s_idx] - cs[lo, s_idx], 0.0))
    return np.where(np.isfinite(r), out, np.nan)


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
    obs = (observations.sorted_by("time_gps_s", "sv_id") if columns else
           observations.sort_values(["time_gps_s", "sv_id"], kind="stable").reset_index(drop=True))
    col = lambda k: np.asarray(obs[k], dtype=np.float64)  # noqa: E731
    times, epoch = np.unique(col("time_gps_s"), return_inverse=True)
    gnss = str_array(obs["gnss"])
    systems, clock_idx = np.unique(gnss, return_inverse=True)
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
    obs["rss_ls_m"] = windowed_rss(col("time_gps_s"), np.asarray(obs["sv_id"]), resid,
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
            "wls_2d_p95_m": float(np.percentile(err, 95)) if len(err) else float("nan"),
            "epochs": int(n)}


__all__ = ["WlsSettings", "solve_wls", "solve_epochs", "windowed_rss", "wls_summary",
           "pseudorange_variance_m2"]
