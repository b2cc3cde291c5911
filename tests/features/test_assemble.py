"""Feature assembly: join, NaN handling, carried truth columns, sequences, summary."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from gnss_outliers.features.assemble import build_features, feature_summary
from gnss_outliers.features.errors import SchemaError
from gnss_outliers.features.labels import make_labels
from gnss_outliers.features.feature_sets import INVARIANT_COLUMNS
from gnss_outliers.features.schemas import FEATURE_NAMES, FEATURES


def _observations(n_epochs=4, sats=("G01", "G07", "C11")):
    rows = []
    for k in range(n_epochs):
        for j, sv in enumerate(sats):
            rows.append({"time_gps_s": 2000.0 + k, "sv_id": sv, "gnss": sv[0],
                         "pseudorange_m": 2.2e7 + j, "cn0_dbhz": 30.0 + j + k,
                         "x_sv_m": 1.5e7, "y_sv_m": 1.0e7, "z_sv_m": 1.8e7,
                         "clock_sv_m": 0.0, "iono_m": 0.0, "tropo_m": 0.0,
                         "el_deg": 20.0 + 10 * j, "az_deg": 90.0 * j,
                         "residual_ls_m": float(j - 1), "rss_ls_m": 1.5})
    # shuffled on purpose: the output must come out sorted
    return pd.DataFrame(rows).sample(frac=1.0, random_state=3).reset_index(drop=True)


def test_build_features_join_and_columns():
    obs = _observations()
    err = np.where(obs["sv_id"] == "C11", 40.0, 1.0)
    lab = make_labels(obs, err)
    f = build_features(obs, lab, "tst", {"first": (2000.0, 2002.0)})
    assert len(f) == 12
    assert f.attrs["report"]["rows_out"] == 12
    assert list(f.columns[:len(FEATURES.required)]) == FEATURES.required
    assert f["is_nlos"].tolist() == (f["sv_id"] == "C11").tolist()
    assert (f["dataset"] == "tst").all()
    assert f.groupby("sequence").size().to_dict() == {"all": 6, "first": 6}
    assert f[["time_gps_s", "sv_id"]].equals(
        f[["time_gps_s", "sv_id"]].sort_values(["time_gps_s", "sv_id"]).reset_index(drop=True))
    # values travel with their key, not with the row position
    row = f[(f.time_gps_s == 2003.0) & (f.sv_id == "G07")].iloc[0]
    assert row["cn0_dbhz"] == 34.0 and row["el_deg"] == 30.0 and row["pr_error_m"] == 1.0
    FEATURES.validate(f)


def test_nan_features_and_missing_labels_dropped_and_counted():
    obs = _observations()
    obs.loc[0, "rss_ls_m"] = np.nan
    obs.loc[1, "residual_ls_m"] = np.inf
    obs.loc[2, "cn0_dbhz"] = np.nan
    lab = make_labels(obs, np.ones(len(obs)))
    lab = lab.drop(index=[3]).reset_index(drop=True)
    f = build_features(obs, lab, "tst")
    rep = f.attrs["report"]
    assert rep["rows_in"] == 12 and rep["rows_out"] == 8
    assert rep["dropped_unlabelled"] == 1
    assert rep["dropped_nonfinite_feature"] == 3
    counts = rep["nonfinite_by_feature"]
    assert {k: counts[k] for k in FEATURE_NAMES} == {"el_deg": 0, "az_deg": 0, "cn0_dbhz": 1,
                                                     "residual_ls_m": 1, "rss_ls_m": 1}
    # the invariant columns inherit the bad values they are computed from, nothing more
    assert {k: counts[k] for k in INVARIANT_COLUMNS} == {
        "cn0_rel_dbhz": 1, "residual_z": 1, "rss_z": 1, "cn0_change_dbhz": 0,
        "residual_change_z": 1, "track_age_s": 0, "sats_in_view_frac": 0, "across_track": 0,
        "code_doppler_mps": 0}
    assert np.isfinite(f[[*FEATURE_NAMES, *INVARIANT_COLUMNS]].to_numpy()).all()


def test_truth_and_given_labels_carried():
    obs = _observations()
    obs["true_nlos"] = obs["sv_id"] == "G07"
    obs["true_pr_error_m"] = np.where(obs["true_nlos"], 25.0, 0.3)
    obs["nlos"] = np.where(obs["sv_id"] == "G01", 1, -1).astype(np.int8)
    lab = make_labels(obs, obs["true_pr_error_m"])
    f = build_features(obs, lab, "synthetic_dense")
    assert {"true_nlos", "true_pr_error_m", "nlos_given"} <= set(f.columns)
    g01 = f[f.sv_id == "G01"]
    assert (g01["label_rule"] == "dataset").all() and g01["is_nlos"].all()
    g07 = f[f.sv_id == "G07"]
    assert (g07["label_rule"] == "synthetic_truth").all() and g07["is_nlos"].all()
    assert (f["nlos_given"].to_numpy() == np.where(f.sv_id == "G01", 1, -1)).all()
    s = feature_summary(f)
    assert s["epochs"] == 4 and s["sat_epochs"] == 12 and s["satellites"] == 3
    assert s["nlos_fraction"] == pytest.approx(8 / 12)
    assert s["true_nlos_fraction"] == pytest.approx(4 / 12)
    assert s["by_rule"] == {"dataset": 4, "synthetic_truth": 8}
    assert s["error"]["per_gnss"]["C"]["n"] == 4
    assert s["error"]["fraction_abs_error_gt_10m"] == pytest.approx(4 / 12)


def test_requires_residual_columns_and_valid_tables():
    obs = _observations().drop(columns=["rss_ls_m"])
    lab = make_labels(obs, np.ones(len(obs)))
    with pytest.raises(ValueError, match="rss_ls_m"):
        build_features(obs, lab, "x")
    obs = _observations()
    bad = make_labels(obs, np.ones(len(obs))).drop(columns=["label_rule"])
    with pytest.raises(SchemaError, match="labels.*label_rule"):
        build_features(obs, bad, "x")


def test_empty_input_gives_empty_valid_table():
    obs = _observations().iloc[:0]
    lab = make_labels(obs, np.array([]))
    f = build_features(obs, lab, "x")
    assert len(f) == 0 and set(FEATURES.required) <= set(f.columns)
