"""Conformance of every registered feature set (``features.feature_sets.FEATURE_SETS``): the
same checks over every entry, so a new set is one registry line and passes or fails here.

For each set: its columns are declared in the FEATURES schema, the features pipeline computes
all of them (finite) on a generated drive, every one is causal (the value at epoch k is the
same when the drive is cut right after k), and a model trained on the set alone predicts.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "models"))
from _synth_features import make_features, split_frames  # noqa: E402

from gnss_outliers.features.feature_sets import (FEATURE_SETS, feature_set,  # noqa: E402
                                                 feature_set_name)
from gnss_outliers.features.ingest import IngestSettings  # noqa: E402
from gnss_outliers.features.invariant import invariant_features  # noqa: E402
from gnss_outliers.features.readers import READERS  # noqa: E402
from gnss_outliers.features.schemas import FEATURES  # noqa: E402
from gnss_outliers.features.wls import solve_wls  # noqa: E402
from gnss_outliers.models.base import build_model  # noqa: E402

SETS = sorted(FEATURE_SETS)


@pytest.fixture(scope="module")
def drive():
    """Observations of a short generated drive, before and after the WLS columns."""
    spec = READERS["synthetic"]
    r = spec.load()({}, spec.resolve_options({"preset": "synthetic_dense", "settings": {
        "duration_s": 90, "rate_hz": 1, "seed": 5}}), IngestSettings())
    raw = r.observations.drop(columns=["residual_ls_m", "rss_ls_m"])
    return raw, r.observations, r.wls


def _features(raw: pd.DataFrame):
    """What the features pipeline computes for a model's inputs: the WLS residual columns,
    then the invariant columns (with the WLS positions for the direction of travel)."""
    wls, obs = solve_wls(raw)
    inv = invariant_features(obs, wls)
    return obs.assign(**{c: inv[c].to_numpy() for c in inv.columns})


@pytest.mark.parametrize("name", SETS)
def test_registered_and_declared(name):
    s = feature_set(name)
    assert s.name == name and s.description and s.columns
    assert len(set(s.columns)) == len(s.columns)
    assert feature_set_name(s.columns) == name
    declared = {c.name: c for c in FEATURES.columns}
    assert set(s.columns) <= set(declared), set(s.columns) - set(declared)


@pytest.mark.parametrize("name", SETS)
def test_computed_finite_and_causal(name, drive):
    raw, _, _ = drive
    cols = list(feature_set(name).columns)
    full = _features(raw).sort_values(["time_gps_s", "sv_id"], ignore_index=True)
    assert set(cols) <= set(full.columns)
    assert np.isfinite(full[cols].to_numpy(np.float64)).mean() > 0.95
    times = np.unique(full["time_gps_s"].to_numpy())
    cut = times[len(times) // 2]
    part = _features(raw[raw["time_gps_s"] <= cut]).sort_values(["time_gps_s", "sv_id"],
                                                               ignore_index=True)
    head = full[full["time_gps_s"] <= cut].reset_index(drop=True)
    assert len(part) == len(head)
    np.testing.assert_allclose(part[cols].to_numpy(np.float64),
                               head[cols].to_numpy(np.float64), rtol=0, atol=1e-9,
                               equal_nan=True, err_msg=f"{name}: a value reads the future")


@pytest.mark.parametrize("name", SETS)
def test_a_model_trains_on_the_set_alone(name):
    train, val, test = split_frames(make_features(n_epochs=60, n_sats=8, seed=2))
    m = build_model("xgboost", {"feature_set": name, "n_estimators": 5}).fit(train, val)
    assert m.feature_names_ == feature_set(name).columns
    p = m.predict_p_nlos(test[list(m.feature_names_) + ["time_gps_s", "sv_id"]])
    assert p.shape == (len(test),) and np.all(np.isfinite(p))
