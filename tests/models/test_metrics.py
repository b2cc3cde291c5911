"""Metrics worked out by hand, threshold tuning and time-block splits."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from gnss_outliers.models.metrics import (classification_metrics, evaluate,
                                          regression_metrics, tune_threshold)


def test_classification_hand_worked():
    # 4 NLOS, 6 LOS; predicted: TP 3, FN 1, FP 2, TN 4
    y = np.array([1, 1, 1, 1, 0, 0, 0, 0, 0, 0], bool)
    yp = np.array([1, 1, 1, 0, 1, 1, 0, 0, 0, 0], bool)
    m = classification_metrics(y, yp)
    assert m["nlos_precision"] == pytest.approx(3 / 5)
    assert m["nlos_recall"] == pytest.approx(3 / 4)
    assert m["nlos_f1"] == pytest.approx(2 * 0.6 * 0.75 / 1.35)
    assert m["los_precision"] == pytest.approx(4 / 5)
    assert m["los_recall"] == pytest.approx(4 / 6)
    assert m["accuracy"] == pytest.approx(0.7)
    assert (m["n_los"], m["n_nlos"]) == (6, 4)


def test_never_predicting_nlos_gives_zero_not_nan():
    m = classification_metrics([True, False, False], [False, False, False])
    assert m["nlos_precision"] == 0.0 and m["nlos_recall"] == 0.0 and m["nlos_f1"] == 0.0
    assert m["los_recall"] == 1.0


def test_regression_and_bins_hand_worked():
    e = np.array([-40.0, -5.0, 0.0, 2.0, 50.0])
    ep = np.array([0.0, -5.0, 1.0, 2.0, 47.0])
    r = regression_metrics(e, ep, bins=(-np.inf, -30, 3, np.inf))
    assert r["rmse_m"] == pytest.approx(np.sqrt((1600 + 0 + 1 + 0 + 9) / 5))
    assert r["mae_m"] == pytest.approx(44 / 5)
    assert r["rmse_bin_-inf_-30"] == pytest.approx(40.0)  # the large negative error missed
    assert r["n_bin_-30_3"] == 3
    assert r["rmse_bin_-30_3"] == pytest.approx(np.sqrt(1 / 3))
    assert r["rmse_bin_3_inf"] == pytest.approx(3.0)
    r2 = regression_metrics(e, ep, bins=(-np.inf, -100, np.inf))
    assert np.isnan(r2["rmse_bin_-inf_-100"]) and r2["n_bin_-inf_-100"] == 0


def test_tune_threshold_separates_and_beats_default():
    rng = np.random.default_rng(0)
    y = rng.random(2000) < 0.2
    p = np.where(y, rng.uniform(0.2, 0.4, 2000), rng.uniform(0.0, 0.19, 2000))
    thr, f1 = tune_threshold(y, p)
    assert 0.19 <= thr <= 0.2 + 1e-9 and f1 == pytest.approx(1.0)
    assert classification_metrics(y, p >= 0.5)["nlos_f1"] == 0.0
    thr2, acc = tune_threshold(y, p, metric="accuracy")
    assert acc == pytest.approx(1.0)
    assert evaluate(y, p, np.zeros(2000), np.zeros(2000), thr)["nlos_f1"] == pytest.approx(1.0)
