"""Calibration: Platt and isotonic maps, their ONNX form, ECE and the reliability curve by
hand, and calibrated models whose probabilities mean what they say on held-out rows."""

from __future__ import annotations

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper

from gnss_outliers.models.base import build_model
from gnss_outliers.models.calibration import (Calibrator, calibrated_graph, fit_calibrator,
                                              fit_isotonic, fit_platt)
from gnss_outliers.models.metrics import expected_calibration_error, reliability_curve


def _overconfident(n=20000, seed=0):
    """Labels drawn with probability q, reported as p = q^(1/3) (too high everywhere)."""
    rng = np.random.default_rng(seed)
    q = rng.random(n)
    y = rng.random(n) < q
    return y, q ** (1 / 3)


def test_ece_and_reliability_by_hand():
    y = np.array([0, 0, 1, 1, 1, 0, 0, 0], bool)
    p = np.array([0.05, 0.15, 0.95, 0.85, 0.55, 0.45, 0.55, 0.05])
    r = reliability_curve(y, p, n_bins=2)          # bins [0, .5) and [.5, 1]
    assert r["count"].tolist() == [4, 4]
    np.testing.assert_allclose(r["mean_p"], [0.175, 0.725])
    np.testing.assert_allclose(r["frac_nlos"], [0.0, 0.75])
    assert expected_calibration_error(y, p, n_bins=2) == pytest.approx(
        0.5 * 0.175 + 0.5 * abs(0.75 - 0.725))
    assert expected_calibration_error(np.array([1, 0], bool), np.array([1.0, 0.0])) == 0.0
    assert np.isnan(expected_calibration_error([], []))
    assert np.isnan(reliability_curve([True], [0.9], n_bins=4)["mean_p"][0])


@pytest.mark.parametrize("method", ["platt", "isotonic"])
def test_calibration_removes_overconfidence_and_keeps_the_ranking(method):
    y, p = _overconfident()
    yv, pv = _overconfident(seed=1)                 # fitted on other rows
    cal = fit_calibrator(method, yv, pv)
    before, after = expected_calibration_error(y, p), expected_calibration_error(y, cal.apply(p))
    assert before > 0.15 and after < 0.03, (before, after)
    # monotone: the order of the probabilities is kept (ties only where isotonic is flat)
    order = np.argsort(p)
    assert np.all(np.diff(cal.apply(p)[order]) >= -1e-12)


def test_isotonic_matches_pool_adjacent_violators_by_hand():
    y = np.array([0, 1, 0, 1, 1], bool)
    p = np.array([0.1, 0.2, 0.3, 0.4, 0.5])
    c = fit_isotonic(y, p)
    # (0.2: 1) and (0.3: 0) violate the order and pool into 0.5 over [0.2, 0.3]
    assert c.params["x"] == [0.1, 0.2, 0.3, 0.4, 0.5]
    assert c.params["y"] == [0.0, 0.5, 0.5, 1.0, 1.0]
    np.testing.assert_allclose(c.apply([0.0, 0.25, 0.45, 0.9]), [0.0, 0.5, 1.0, 1.0])
    many = fit_isotonic(*_overconfident(5000))
    assert len(many.params["x"]) <= 64


def test_platt_recovers_a_logistic_map():
    rng = np.random.default_rng(3)
    z = rng.normal(0, 2, 50000)
    y = rng.random(len(z)) < 1 / (1 + np.exp(-(0.5 * z - 1.0)))
    c = fit_platt(y, 1 / (1 + np.exp(-z)))
    assert c.params["a"] == pytest.approx(0.5, abs=0.03)
    assert c.params["b"] == pytest.approx(-1.0, abs=0.05)


def test_degenerate_validation_gives_the_identity():
    assert fit_calibrator("platt", np.zeros(5, bool), np.full(5, 0.3)).method == "none"
    assert fit_calibrator("isotonic", [], []).method == "none"
    with pytest.raises(ValueError, match="unknown calibration 'beta'"):
        fit_calibrator("beta", [True, False], [0.1, 0.2])
    assert Calibrator.from_state(None).apply([0.2])[0] == 0.2


def _identity_graph(shape):
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, shape)
    out = helper.make_tensor_value_info("p_nlos", TensorProto.FLOAT, shape)
    node = helper.make_node("Identity", ["x"], ["p_nlos"])
    m = helper.make_model(helper.make_graph([node], "g", [x], [out]),
                          opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    return m


@pytest.mark.parametrize("method", ["platt", "isotonic"])
@pytest.mark.parametrize("shape", [[40], [5, 8]])
def test_the_onnx_graph_applies_the_same_map(method, shape):
    y, p = _overconfident(4000)
    cal = fit_calibrator(method, y, p)
    g = calibrated_graph(_identity_graph(["A"] if len(shape) == 1 else ["A", "B"]), cal)
    onnx.checker.check_model(g)
    x = np.random.default_rng(5).random(shape).astype(np.float32)
    x.flat[:3] = [0.0, 1.0, 0.5]
    sess = ort.InferenceSession(g.SerializeToString(), providers=["CPUExecutionProvider"])
    got = sess.run(["p_nlos"], {"x": x})[0]
    assert got.shape == tuple(shape) and got.dtype == np.float32
    np.testing.assert_allclose(got, cal.apply(x.astype(np.float64)), atol=1e-6)


def test_a_calibrated_model_is_better_calibrated_on_held_out_rows(synth_frames):
    train, val, test = synth_frames
    y = test["is_nlos"].to_numpy(bool)
    ece = {}
    for method in ("none", "platt", "isotonic"):
        m = build_model("lstm", {"num_threads": 1, "max_epochs": 3, "hidden": 16,
                                 "window_length": 5, "batch_size": 64,
                                 "calibration": method}).fit(train, val)
        ece[method] = expected_calibration_error(y, m.predict_p_nlos(test))
        assert m.calibrator_.method == ("none" if method == "none" else method)
    # pos_weight makes the raw network over-state NLOS; calibration on the validation block
    # brings the test block's probabilities close to the observed frequencies
    assert ece["platt"] < ece["none"] and ece["isotonic"] < ece["none"], ece
