"""Trajectory scoring: 2-D error in a local east/north frame against ground truth."""

from __future__ import annotations

import numpy as np
import pandas as pd

from gnss_outliers.features.geometry import ecef_to_enu


def ground_truth_at(ground_truth: pd.DataFrame, times: np.ndarray,
                    max_gap_s: float = 1.5) -> np.ndarray:
    """GT ECEF (N,3) linearly interpolated at ``times``; NaN outside its span or in gaps
    longer than ``max_gap_s``."""
    gt = ground_truth.sort_values("time_gps_s")
    tg = gt["time_gps_s"].to_numpy(np.float64)
    xyz = gt[["x_m", "y_m", "z_m"]].to_numpy(np.float64)
    times = np.asarray(times, np.float64)
    out = np.column_stack([np.interp(times, tg, xyz[:, i]) for i in range(3)])
    j = np.clip(np.searchsorted(tg, times), 1, max(len(tg) - 1, 1))
    near = np.minimum(np.abs(times - tg[j - 1]), np.abs(tg[np.minimum(j, len(tg) - 1)] - times))
    bad = (times < tg[0] - 1e-6) | (times > tg[-1] + 1e-6) | (near > max_gap_s)
    out[bad] = np.nan
    return out


def add_errors(trajectory: pd.DataFrame, ground_truth: pd.DataFrame,
               xyz_cols=("x_m", "y_m", "z_m"), out_col: str = "err2d_m") -> pd.DataFrame:
    """Copy of ``trajectory`` with the horizontal error (m) vs GT in ``out_col`` (ENU at the
    first GT point; NaN where GT does not cover the epoch)."""
    out = trajectory.copy()
    ref = ground_truth.sort_values("time_gps_s")[["x_m", "y_m", "z_m"]].to_numpy(np.float64)[0]
    gt = ground_truth_at(ground_truth, out["time_gps_s"].to_numpy())
    est = out[list(xyz_cols)].to_numpy(np.float64)
    ok = np.isfinite(gt).all(axis=1)
    err = np.full(len(out), np.nan)
    if ok.any():
        d = ecef_to_enu(est[ok], ref) - ecef_to_enu(gt[ok], ref)
        err[ok] = np.hypot(d[:, 0], d[:, 1])
    out[out_col] = err
    return out


def _stats(e: np.ndarray, prefix: str) -> dict:
    e = e[np.isfinite(e)]
    if len(e) == 0:
        return {f"{prefix}err2d_mean_m": float("nan"), f"{prefix}err2d_std_m": float("nan"),
                f"{prefix}err2d_p95_m": float("nan"), f"{prefix}err2d_max_m": float("nan")}
    return {f"{prefix}err2d_mean_m": float(e.mean()), f"{prefix}err2d_std_m": float(e.std()),
            f"{prefix}err2d_p95_m": float(np.percentile(e, 95)),
            f"{prefix}err2d_max_m": float(e.max())}


def _summary_block(tr: pd.DataFrame, gt: pd.DataFrame) -> dict:
    out: dict = {}
    for mode, prefix in (("batch", ""), ("online", "online_")):
        part = tr[tr["mode"] == mode]
        if part.empty:
            continue
        scored = add_errors(part, gt)
        st = part["status"].to_numpy() if "status" in part else np.array(["ok"] * len(part))
        # an online epoch before the first WLS fix has no estimate: unscored, unavailable
        e = np.where(st == "no_fix", np.nan, scored["err2d_m"].to_numpy())
        out.update(_stats(e, prefix))
        out[f"{prefix}n_epochs"] = int(len(part))
        out[f"{prefix}n_scored"] = int(np.isfinite(e).sum())
        out[f"{prefix}availability"] = float(np.mean(~np.isin(st, ["diverged", "no_fix"])))
        out[f"{prefix}no_fix_epochs"] = int((st == "no_fix").sum())
        out[f"{prefix}diverged_epochs"] = int(np.isin(st, ["diverged", "reinitialised"]).sum())
        out[f"{prefix}bridged_epochs"] = int((st == "bridged").sum())
        ms = part["solve_ms"].to_numpy(np.float64) if "solve_ms" in part else np.zeros(len(part))
        out[f"{prefix}solve_ms_mean"] = float(np.nanmean(ms))
        out[f"{prefix}solve_ms_std"] = float(np.nanstd(ms))
        if mode == "online" and "x_smoothed_m" in part:
            sm = add_errors(part, gt, ("x_smoothed_m", "y_smoothed_m", "z_smoothed_m"))
            out.update(_stats(np.where(st == "no_fix", np.nan, sm["err2d_m"].to_numpy()),
                              "online_smoothed_"))
    return out


def summarize(trajectory: pd.DataFrame, ground_truth: pd.DataFrame,
              sequences: dict[str, tuple[float, float]] | None = None) -> dict:
    """Error statistics of a TRAJECTORY table (rows of mode 'batch' and/or 'online').

    Returns {'overall': {...}, '<sequence>': {...}} with err2d_mean_m/std/p95/max (batch),
    online_err2d_* (current-epoch estimates), online_smoothed_err2d_*, availability (share of
    epochs not diverged), diverged_epochs, bridged_epochs, solve_ms_mean/std (per epoch)."""
    out = {"overall": _summary_block(trajectory, ground_truth)}
    for name, (t0, t1) in (sequences or {}).items():
        t = trajectory["time_gps_s"]
        part = trajectory[(t >= t0) & (t <= t1)]
        if not part.empty:
            out[name] = _summary_block(part, ground_truth)
    return out
