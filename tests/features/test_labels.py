"""Label rules, agreement statistics and error statistics, on hand-worked cases."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from gnss_outliers.features.errors import SchemaError
from gnss_outliers.features.labels import (DEFAULT_THRESHOLD_M, LabelSettings, error_statistics,
                                           label_agreement, make_labels, threshold_labels)
from gnss_outliers.features.sequences import assign_sequences, normalise_windows


def _obs(n=6, **extra):
    df = pd.DataFrame({"time_gps_s": 1000.0 + np.arange(n) // 2,
                       "sv_id": ["G01", "C02"] * (n // 2)})
    for k, v in extra.items():
        df[k] = v
    return df


def test_threshold_rule_is_strict_and_symmetric():
    err = np.array([0.0, 10.0, 10.001, -10.001, -3.0, 250.0])
    lab = make_labels(_obs(), err, LabelSettings(threshold_m=10.0))
    assert lab["is_nlos"].tolist() == [False, False, True, True, False, True]
    assert set(lab["label_rule"]) == {"threshold_10m"}
    assert lab.attrs["report"]["by_rule"] == {"threshold_10m": 6}
    assert lab.attrs["report"]["nlos_fraction"] == pytest.approx(0.5)
    assert lab["pr_error_m"].tolist() == err.tolist()


def test_threshold_name_carries_value():
    lab = make_labels(_obs(2), [29.0, 31.0], LabelSettings(threshold_m=30.0))
    assert lab["label_rule"].tolist() == ["threshold_30m"] * 2
    assert lab["is_nlos"].tolist() == [False, True]
    lab = make_labels(_obs(2), [2.4, 2.6], LabelSettings(threshold_m=2.5))
    assert lab["label_rule"].iloc[0] == "threshold_2.5m"


def test_dataset_labels_win_and_unknown_falls_through():
    nlos = np.array([1, 0, -1, -1, 1, 0], dtype=np.int8)
    # errors disagree with the given labels on purpose: the given label must win
    err = np.array([0.0, 50.0, 50.0, 1.0, np.nan, np.nan])
    lab = make_labels(_obs(nlos=nlos), err, LabelSettings(threshold_m=10.0))
    assert lab["label_rule"].tolist() == ["dataset", "dataset", "threshold_10m",
                                          "threshold_10m", "dataset", "dataset"]
    assert lab["is_nlos"].tolist() == [True, False, True, False, True, False]
    # a given label keeps its row even without an error value
    assert np.isnan(lab["pr_error_m"].iloc[4])


def test_synthetic_truth_between_dataset_and_threshold():
    obs = _obs(4, true_nlos=[True, False, False, True], nlos=np.array([0, -1, -1, -1], np.int8))
    lab = make_labels(obs, [0.0, 99.0, 0.0, 0.0])
    assert lab["label_rule"].tolist() == ["dataset", "synthetic_truth", "synthetic_truth",
                                          "synthetic_truth"]
    assert lab["is_nlos"].tolist() == [False, False, False, True]


def test_source_threshold_ignores_given_labels():
    obs = _obs(2, true_nlos=[True, True], nlos=np.array([1, 1], np.int8))
    lab = make_labels(obs, [0.0, 20.0], LabelSettings(source="threshold"))
    assert lab["is_nlos"].tolist() == [False, True]
    assert set(lab["label_rule"]) == {"threshold_15m"}


def test_undecidable_rows_dropped_and_counted():
    lab = make_labels(_obs(4), [1.0, np.nan, np.inf, 20.0], LabelSettings(threshold_m=10.0))
    # inf is a (bad) number but not a usable error: it is not finite, so it is dropped too
    assert lab["sv_id"].tolist() == ["G01", "C02"]
    assert lab["time_gps_s"].tolist() == [1000.0, 1001.0]
    assert lab.attrs["report"]["rows_undecided"] == 2


def test_pr_error_from_column_and_length_check():
    obs = _obs(2, pr_error_m=[3.0, 30.0])  # default threshold 15 m
    assert make_labels(obs, None)["is_nlos"].tolist() == [False, True]
    with pytest.raises(ValueError, match="3 values for 2"):
        make_labels(obs, [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="no 'pr_error_m'"):
        make_labels(_obs(2), None)


def test_duplicate_keys_rejected():
    obs = pd.DataFrame({"time_gps_s": [1.0, 1.0], "sv_id": ["G01", "G01"]})
    with pytest.raises(SchemaError, match="labels.*duplicate key"):
        make_labels(obs, [1.0, 2.0])


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan")])
def test_settings_reject_bad_threshold(bad):
    with pytest.raises(ValueError):
        LabelSettings(threshold_m=bad)
    with pytest.raises(ValueError):
        LabelSettings(source="magic")


def test_default_threshold():
    assert DEFAULT_THRESHOLD_M == 15.0
    assert LabelSettings().threshold_rule == "threshold_15m"
    assert threshold_labels([np.nan, 14.9, 15.1]).tolist() == [False, False, True]


def test_label_agreement_hand_worked():
    a = [1, 1, 1, 0, 0, 0, 0, 0, 1, 0]
    b = [1, 1, 0, 0, 0, 0, 0, 1, 1, 1]
    r = label_agreement(a, b)
    assert (r["tp"], r["fp"], r["fn"], r["tn"]) == (3, 1, 2, 4)
    assert r["agreement"] == pytest.approx(0.7)
    # pe = (4*5 + 6*5) / 100 = 0.5 -> kappa = (0.7 - 0.5) / 0.5
    assert r["kappa"] == pytest.approx(0.4)
    assert r["precision"] == pytest.approx(0.75)
    assert r["recall"] == pytest.approx(0.6)
    assert r["f1"] == pytest.approx(2 * 3 / (2 * 3 + 1 + 2))


def test_label_agreement_degenerate():
    r = label_agreement([0, 0, 0], [0, 0, 0])
    assert r["agreement"] == 1.0
    assert math.isnan(r["kappa"]) and math.isnan(r["f1"]) and math.isnan(r["precision"])
    r = label_agreement([1, 0], [0, 1])
    assert r["kappa"] == pytest.approx(-1.0)
    with pytest.raises(ValueError):
        label_agreement([1, 0], [1])


def test_error_statistics_overall_and_per_gnss():
    err = np.array([1.0, -2.0, 20.0, -40.0, 5.0, np.nan, 100.0, 0.5])
    gnss = np.array(["G", "G", "G", "G", "C", "C", "C", "C"], dtype=object)
    s = error_statistics(err, gnss)
    assert s["n"] == 7 and s["n_nan"] == 1
    assert s["fraction_abs_error_gt_10m"] == pytest.approx(3 / 7)
    assert s["fraction_abs_error_gt_30m"] == pytest.approx(2 / 7)
    assert s["nlos_fraction"] == pytest.approx(3 / 7)
    assert s["pr_error_abs_p50_m"] == pytest.approx(5.0)
    assert set(s["per_gnss"]) == {"C", "G"}
    g = s["per_gnss"]["G"]
    assert g["n"] == 4
    assert g["pr_error_abs_p50_m"] == pytest.approx(11.0)  # median of 1, 2, 20, 40
    assert g["pr_error_abs_p95_m"] == pytest.approx(np.percentile([1, 2, 20, 40], 95))
    assert s["per_gnss"]["C"]["n"] == 3
    assert s["per_gnss"]["C"]["fraction_abs_error_gt_30m"] == pytest.approx(1 / 3)
    s2 = error_statistics(err, gnss, is_nlos=np.zeros(8, bool))
    assert s2["nlos_fraction"] == 0.0


def test_assign_sequences_windows():
    t = np.array([0.0, 9.99, 10.0, 15.0, 20.0, 25.0, 31.0])
    seq = assign_sequences(t, {"a": (0, 10), "b": (10, 20)}, default="rest")
    assert seq.tolist() == ["a", "a", "b", "b", "rest", "rest", "rest"]
    seq = assign_sequences(t + 100.0, [("late", 25, 40)], relative_to=100.0)
    assert seq.tolist() == ["all"] * 5 + ["late", "late"]
    seq = assign_sequences(t, [{"name": "x", "t0_s": 9, "t1_s": 16}])
    assert seq.tolist() == ["all", "x", "x", "x", "all", "all", "all"]
    assert assign_sequences(t, None).tolist() == ["all"] * 7


def test_sequences_reject_overlap_and_empty():
    with pytest.raises(ValueError, match="overlap"):
        normalise_windows({"a": (0, 10), "b": (5, 20)})
    with pytest.raises(ValueError, match="empty"):
        normalise_windows({"a": (10, 10)})
    with pytest.raises(ValueError, match="repeat"):
        normalise_windows([("a", 0, 1), ("a", 2, 3)])
