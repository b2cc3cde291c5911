"""Seeded FEATURES-schema frames for pipeline tests (no upstream stages needed)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from gnss_outliers.features.feature_sets import INVARIANT_COLUMNS
from gnss_outliers.features.invariant import invariant_features
from gnss_outliers.features.schemas import FEATURES
from gnss_outliers.pipelines.context import PipelineContext, make_context


def two_drive_catalog(prefix: str, duration_s: int, seeds: tuple[int, int]) -> str:
    """A user catalog (YAML text) of two short generated drives, ``{prefix}_dense`` and
    ``{prefix}_suburban``, each one sequence."""
    entries = []
    for kind, seed in zip(("dense", "suburban"), seeds):
        entries.append(f"""  {prefix}_{kind}:
    reader: synthetic
    description: short generated {kind} drive
    constellations: [G, E, C]
    options: {{preset: synthetic_{kind}, settings: {{duration_s: {duration_s}, rate_hz: 1, seed: {seed}}}}}
    sequences: {{all: [0.0, {float(duration_s)}]}}
""")
    return "datasets:\n" + "".join(entries)


def two_dataset_tables() -> dict[str, pd.DataFrame]:
    """FEATURES frames of two datasets on different receiver scales (a dense drive and a
    Berlin-like one with weaker C/N0 and more NLOS)."""
    return {"synthetic_dense": synthetic_features("synthetic_dense", n_epochs=120, n_sats=6,
                                                  seed=5),
            "smartloc_berlin": synthetic_features("smartloc_berlin", n_epochs=120, n_sats=7,
                                                  seed=6, cn0_offset_db=-4, nlos_rate=0.5,
                                                  with_given=True)}


def context(cfg, data_dir=None, catalogs=()) -> PipelineContext:
    """A pipeline context for an in-memory config (workspace: the config's ``workspace``)."""
    return make_context(cfg, catalogs=list(catalogs), data_dir=data_dir,
                        workspace=cfg.workspace)


def synthetic_features(dataset: str, n_epochs: int = 300, n_sats: int = 10, seed: int = 0,
                       cn0_offset_db: float = 0.0, nlos_rate: float = 0.35,
                       with_given: bool = False, t0_gps_s: float = 1.24e9) -> pd.DataFrame:
    """A drive where NLOS signals are weaker (C/N0), lower and carry positive range errors.

    ``cn0_offset_db`` shifts every C/N0 (another receiver's scale); ``nlos_rate`` sets how
    often a low satellite is blocked.
    """
    rng = np.random.default_rng(seed)
    t = t0_gps_s + np.arange(n_epochs, dtype=np.float64)
    el0 = rng.uniform(12, 80, n_sats)
    az0 = rng.uniform(0, 360, n_sats)
    el = np.clip(el0[None, :] + 3 * np.sin(np.arange(n_epochs)[:, None] / 90.0 + az0), 10, 89)
    az = (az0[None, :] + 0.05 * np.arange(n_epochs)[:, None]) % 360
    # blockage persists along a track: a slowly varying latent per satellite
    latent = np.cumsum(rng.normal(0, 0.25, (n_epochs, n_sats)), axis=0)
    latent -= latent.mean(axis=0)
    p_block = 1 / (1 + np.exp(-(latent + (45 - el) / 10 + np.log(nlos_rate / (1 - nlos_rate)))))
    nlos = rng.random((n_epochs, n_sats)) < p_block
    cn0 = 30 + 0.2 * el - 9 * nlos + rng.normal(0, 3, el.shape) + cn0_offset_db
    err = np.where(nlos, rng.exponential(25, el.shape) - 3, rng.normal(0, 2.5, el.shape))
    # a few large negative errors, as the real data shows
    err = np.where(nlos & (rng.random(el.shape) < 0.08), -rng.exponential(20, el.shape), err)
    resid = 0.6 * (err - np.median(err, axis=1, keepdims=True)) + rng.normal(0, 2, el.shape)
    rss = np.sqrt(pd.DataFrame(resid ** 2).rolling(5, min_periods=1).mean().to_numpy()
                  * n_sats)
    sv = np.array([f"G{i + 1:02d}" for i in range(n_sats)], dtype=object)
    half = t0_gps_s + n_epochs / 2
    df = pd.DataFrame({
        "time_gps_s": np.repeat(t, n_sats),
        "sv_id": np.tile(sv, n_epochs),
        "gnss": "G",
        "el_deg": el.ravel(), "az_deg": az.ravel(), "cn0_dbhz": cn0.ravel(),
        "residual_ls_m": resid.ravel(), "rss_ls_m": rss.ravel(),
        "pr_error_m": err.ravel(),
        "is_nlos": nlos.ravel(),
        "label_rule": "synthetic_truth",
        "dataset": dataset,
        "sequence": np.where(np.repeat(t, n_sats) < half, "first_half", "second_half"),
        "true_nlos": nlos.ravel(),
        "true_pr_error_m": err.ravel(),
    })
    # the receiver-invariant columns, from this table's own rows
    inv = invariant_features(df)
    for c in INVARIANT_COLUMNS:
        df[c] = inv[c].to_numpy()
    if with_given:
        # the dataset's own label on the first 10 % of epochs only, with a few disagreements
        given = np.where(rng.random(len(df)) < 0.1, ~df["is_nlos"], df["is_nlos"]).astype(np.int8)
        given[df["time_gps_s"].to_numpy() >= t0_gps_s + 0.1 * n_epochs] = -1
        df["nlos_given"] = given
    return FEATURES.validate(df, where="synthetic_features")


def cn0_rule_table(name: str, n: int, seed: int) -> pd.DataFrame:
    """FEATURES rows whose NLOS label is exactly C/N0 < 30 dB-Hz (5 satellites an epoch)."""
    rng = np.random.default_rng(seed)
    cn0 = rng.uniform(15, 50, n)
    nlos = cn0 < 30
    return pd.DataFrame({
        "time_gps_s": np.repeat(np.arange(n // 5, dtype=float), 5)[:n] + 1e9,
        "sv_id": np.tile([f"G{i:02d}" for i in range(1, 6)], n // 5 + 1)[:n], "gnss": "G",
        "el_deg": rng.uniform(10, 80, n), "az_deg": rng.uniform(0, 360, n), "cn0_dbhz": cn0,
        "residual_ls_m": rng.normal(0, 5, n), "rss_ls_m": rng.uniform(0, 20, n),
        "pr_error_m": np.where(nlos, 30.0, 1.0), "is_nlos": nlos,
        "label_rule": "synthetic_truth", "dataset": name, "sequence": "all"})

