"""A seeded synthetic FEATURES table with plausible urban structure, for model tests and the
model benchmark (real feature tables come from the features stage)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from gnss_outliers.features.feature_sets import INVARIANT_COLUMNS
from gnss_outliers.features.invariant import invariant_features

GPS_T0 = 1240000000.0  # an arbitrary GPS second


def make_features(n_epochs: int = 300, n_sats: int = 14, seed: int = 0, n_sequences: int = 1,
                  nlos_rate: float = 0.3, dropout: float = 0.03) -> pd.DataFrame:
    """About ``n_epochs * n_sats * n_sequences`` rows at 1 Hz, in the FEATURES schema.

    Each satellite has a slowly varying elevation/azimuth and a persistent (Markov) NLOS
    state, more likely at low elevation; NLOS lowers C/N0 and adds a mostly positive
    pseudorange error (some large negative ones); the LS residual is a noisy, shrunk copy of
    the error and ``rss_ls_m`` its per-satellite root-mean-square over 5 epochs. Random
    dropouts break tracks.
    """
    rng = np.random.default_rng(seed)
    frames = []
    for q in range(n_sequences):
        e_idx = np.arange(n_epochs)
        el0 = rng.uniform(10, 80, n_sats)
        el_rate = rng.uniform(-0.02, 0.02, n_sats)
        az0 = rng.uniform(0, 360, n_sats)
        el = np.clip(el0[None, :] + el_rate[None, :] * e_idx[:, None], 5, 89)
        az = (az0[None, :] + 0.01 * e_idx[:, None]) % 360
        # persistent NLOS state: switching probability small, stationary rate by elevation
        p_on = nlos_rate * (1.5 - el / 90.0)
        state = np.zeros((n_epochs, n_sats), dtype=bool)
        state[0] = rng.random(n_sats) < p_on[0]
        u = rng.random((n_epochs, n_sats))
        for t in range(1, n_epochs):  # Markov chain along time, vectorised over satellites
            flip_on = u[t] < 0.08 * p_on[t] / np.maximum(1 - p_on[t], 0.05)
            flip_off = u[t] < 0.08
            state[t] = np.where(state[t - 1], ~flip_off, flip_on)
        cn0 = (30 + 0.2 * el - 9.0 * state + rng.normal(0, 2.5, state.shape)).clip(10, 55)
        err = rng.normal(0, 2.0, state.shape)
        big = rng.exponential(20.0, state.shape)
        sign = np.where(rng.random(state.shape) < 0.15, -1.0, 1.0)
        err = np.where(state, err + sign * big, err)
        resid = 0.6 * err + rng.normal(0, 2.0, state.shape)
        r2 = pd.DataFrame(resid ** 2).rolling(5, min_periods=1).mean().to_numpy()
        rss = np.sqrt(r2)
        keep = rng.random(state.shape) > dropout
        ei, si = np.nonzero(keep)
        frames.append(pd.DataFrame({
            "time_gps_s": GPS_T0 + 100000.0 * q + ei.astype(float),
            "sv_id": np.array([f"G{k + 1:02d}" for k in range(n_sats)], dtype=object)[si],
            "gnss": "G",
            "el_deg": el[ei, si], "az_deg": az[ei, si], "cn0_dbhz": cn0[ei, si],
            "residual_ls_m": resid[ei, si], "rss_ls_m": rss[ei, si],
            "pr_error_m": err[ei, si],
            "is_nlos": (np.abs(err[ei, si]) > 10.0) | state[ei, si],
            "label_rule": "synthetic_truth",
            "dataset": "synthetic", "sequence": f"seq{q}",
        }))
    df = pd.concat(frames, ignore_index=True)
    # the receiver-invariant columns, from this table's own rows (the features stage computes
    # them from every observation)
    inv = invariant_features(df)
    for c in INVARIANT_COLUMNS:
        df[c] = inv[c].to_numpy()
    df["sv_id"] = df["sv_id"].astype(object)
    df["dataset"] = df["dataset"].astype(object)
    df["sequence"] = df["sequence"].astype(object)
    df["label_rule"] = df["label_rule"].astype(object)
    df["gnss"] = df["gnss"].astype(object)
    return df


FAST_PARAMS = {
    "cn0_threshold": {},
    "elevation_threshold": {},
    "cn0_elevation_threshold": {},
    "svm": {"n_components": 60},
    "svm_balanced": {"n_components": 60},
    "xgboost": {"n_estimators": 40, "max_depth": 4},
    "lstm": {"num_threads": 1, "max_epochs": 3, "hidden": 16, "window_length": 5, "batch_size": 64},
    "te_lstm": {"num_threads": 1, "max_epochs": 3, "batch_size": 16, "hidden": 16, "d_model": 16, "heads": 2, "window_length": 5},
}
"""Small settings so that fitting every model kind in a test takes seconds."""


def split_frames(df: pd.DataFrame):
    """Train / validation / test by time blocks (70/15/15, no guard gap)."""
    from gnss_outliers.features.splits import TimeSplit
    return tuple(TimeSplit.from_frames([df], (0.7, 0.15, 0.15), guard_s=0.0).split(df).values())
