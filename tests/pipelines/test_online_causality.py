"""Online use is causal: data after epoch t cannot change the features or predictions of t.

The observations are cut after t; the WLS residual, the windowed RSS and the model's
predictions (table and track-window layouts, offline and epoch-by-epoch, on the paper's
columns and on the receiver-invariant ones computed from the observations) of every epoch
up to t must equal those computed from the whole drive.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from gnss_outliers.features.feature_sets import INVARIANT_COLUMNS
from gnss_outliers.features.invariant import invariant_features
from gnss_outliers.features.synthetic.drive import generate_drive, settings_for
from gnss_outliers.features.wls import WlsSettings, solve_wls
from gnss_outliers.models.base import build_model
from gnss_outliers.pipelines.localize import model_predictions

# The batched WLS stops iterating when every epoch has converged (step < 1e-4 m), so an
# epoch can take one more or one fewer Gauss-Newton step when other epochs are present.
TOL_M = 1e-3


@pytest.fixture(scope="module")
def drive():
    d = generate_drive(settings_for("synthetic_suburban", duration_s=120, seed=7))
    return d.observations


def _features(obs: pd.DataFrame, wls: pd.DataFrame) -> pd.DataFrame:
    """A FEATURES-like frame with synthetic-truth labels (for training only)."""
    inv = invariant_features(obs, wls)
    f = obs.assign(**{c: inv[c].to_numpy() for c in INVARIANT_COLUMNS})
    f = f.dropna(subset=["residual_ls_m", "rss_ls_m"]).copy()
    f["pr_error_m"] = f["true_pr_error_m"]
    f["is_nlos"] = f["true_nlos"].astype(bool)
    f["label_rule"] = "synthetic_truth"
    f["dataset"] = "synthetic_suburban"
    f["sequence"] = "all"
    return f.reset_index(drop=True)


def _cut(obs, t_cut):
    return obs[obs["time_gps_s"] <= t_cut]


def _compare(full: pd.DataFrame, part: pd.DataFrame, cols, t_cut, tol):
    keys = ["time_gps_s", "sv_id"]
    a = full[full["time_gps_s"] <= t_cut].sort_values(keys).reset_index(drop=True)
    b = part.sort_values(keys).reset_index(drop=True)
    assert len(a) == len(b) and (a["sv_id"].to_numpy() == b["sv_id"].to_numpy()).all()
    for c in cols:
        np.testing.assert_allclose(b[c].to_numpy(float), a[c].to_numpy(float), atol=tol,
                                   rtol=0, equal_nan=True, err_msg=c)


@pytest.mark.parametrize("frac", [0.3, 0.7])
def test_wls_features_ignore_the_future(drive, frac):
    s = WlsSettings(rss_window=5)
    _, full = solve_wls(drive, s)
    times = np.unique(full["time_gps_s"])
    t_cut = times[int(frac * len(times))]
    _, part = solve_wls(_cut(drive, t_cut), s)
    _compare(full, part, ["residual_ls_m", "rss_ls_m"], t_cut, TOL_M)
    # and the features do depend on the past: the RSS window is not just the current epoch
    assert (full["rss_ls_m"] > np.abs(full["residual_ls_m"]) + 1e-6).mean() > 0.5


KINDS = {"xgboost": {"n_estimators": 20, "max_depth": 3},
         "lstm": {"hidden": 8, "max_epochs": 1, "window_length": 5},
         "te_lstm": {"hidden": 8, "d_model": 8, "heads": 2, "max_epochs": 1,
                     "window_length": 5}}


@pytest.fixture(scope="module")
def artifacts(drive, tmp_path_factory):
    wls, obs = solve_wls(drive)
    feats = _features(obs, wls)
    out = {}
    root = tmp_path_factory.mktemp("art")
    for kind, params in KINDS.items():
        for fs in ("paper", "invariant"):
            m = build_model(kind, {**params, "feature_set": fs}).fit(feats.iloc[:800],
                                                                      feats.iloc[800:1000])
            out[kind, fs] = m.save(root / f"{kind}-{fs}")
    return out, obs, wls


@pytest.mark.parametrize("fs", ["paper", "invariant"])
@pytest.mark.parametrize("kind", ["xgboost", "lstm"])
@pytest.mark.parametrize("online", [True, False])
def test_predictions_ignore_the_future(drive, artifacts, kind, fs, online):
    arts, obs, wls = artifacts
    times = np.unique(obs["time_gps_s"])
    t_cut = times[len(times) // 2]
    full = model_predictions(arts[kind, fs], obs, online=online, positions=wls)
    part_wls, part_obs = solve_wls(_cut(drive, t_cut))
    part = model_predictions(arts[kind, fs], part_obs, online=online, positions=part_wls)
    _compare(full, part, ["p_nlos", "pr_error_pred_m"], t_cut, 1e-4)


@pytest.mark.parametrize("fs", ["paper", "invariant"])
@pytest.mark.parametrize("kind", list(KINDS))
def test_online_predictor_matches_offline_windows(artifacts, kind, fs):
    arts, obs, wls = artifacts
    on = model_predictions(arts[kind, fs], obs, online=True, positions=wls)
    off = model_predictions(arts[kind, fs], obs, online=False, positions=wls)
    _compare(off, on, ["p_nlos", "pr_error_pred_m"], np.inf, 1e-4)
    assert len(on) > 0.9 * obs["residual_ls_m"].notna().sum()
