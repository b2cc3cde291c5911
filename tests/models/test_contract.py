"""One conformance test over every registered model, plus the contract's refusals."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from _synth_features import FAST_PARAMS, make_features

from gnss_outliers.features.feature_sets import DEFAULT_FEATURE_SET, feature_set
from gnss_outliers.models.base import COMMON_DEFAULTS, build_model, load_model
from gnss_outliers.models.registry import MODEL_KINDS, model_class
from gnss_outliers.features.errors import ArtifactError
from gnss_outliers.features.artifact import read_artifact_manifest


def test_every_kind_has_test_settings():
    assert set(FAST_PARAMS) == set(MODEL_KINDS)


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_conformance(kind, synth_frames, fitted_models, tmp_path):
    train, val, test = synth_frames
    fresh = build_model(kind, FAST_PARAMS[kind])
    assert not [a for a in vars(fresh) if a.endswith("_")], "constructor must not learn"
    # learned models read the default set, the rules the paper's raw columns
    set_name = model_class(kind).default_feature_set
    assert set_name == ("paper" if kind.endswith("_threshold") else DEFAULT_FEATURE_SET)
    names = feature_set(set_name).columns
    assert fresh.params["feature_names"] == names and fresh.params["feature_set"] == set_name
    m = fitted_models[kind]
    assert m.feature_names_ == names
    p, e = m.predict_outputs(test)
    assert p.shape == e.shape == (len(test),)
    assert np.all((p >= 0) & (p <= 1)) and np.all(np.isfinite(e))
    np.testing.assert_array_equal(m.predict_p_nlos(test), p)
    np.testing.assert_array_equal(m.predict_error(test), e)
    # scikit-learn's meanings: predict -> labels, predict_proba -> (N, 2) over classes_
    proba = m.predict_proba(test)
    assert proba.shape == (len(test), 2) and list(m.classes_) == [False, True]
    np.testing.assert_allclose(proba.sum(axis=1), 1.0)
    np.testing.assert_array_equal(proba[:, 1], p)
    labels = m.predict(test)
    assert labels.dtype == bool and labels.shape == (len(test),)
    np.testing.assert_array_equal(labels, p >= m.threshold_)
    # informative on the synthetic set: NLOS rows score higher on average
    # (elevation is only a weak cue there, so its baseline is exempt)
    y = test["is_nlos"].to_numpy()
    if kind != "elevation_threshold":
        assert p[y].mean() > p[~y].mean() + 0.05
    # rows shuffled -> the same predictions, shuffled (windows follow the keys, not the order)
    perm = np.random.default_rng(0).permutation(len(test))
    p_s, e_s = m.predict_outputs(test.iloc[perm])
    np.testing.assert_allclose(p_s, p[perm], atol=1e-6)
    np.testing.assert_allclose(e_s, e[perm], atol=1e-4)
    # two receivers on one vehicle (same times and satellites) predicted together -> each as
    # on its own (the leave-one-out folds pool held-out datasets from their own predictions)
    twin = test.assign(dataset="twin_receiver")
    p_both = m.predict_p_nlos(pd.concat([test, twin], ignore_index=True))
    np.testing.assert_allclose(p_both[:len(test)], p, atol=1e-6)
    np.testing.assert_allclose(p_both[len(test):], p, atol=1e-6)
    out = m.save(tmp_path / kind)
    man = read_artifact_manifest(out)
    assert man["model_kind"] == kind and man["feature_names"] == list(names)
    assert man["feature_set"] == set_name
    assert man["calibration"]["method"] == m.params["calibration"]
    assert man["calibration"]["fitted_on"] == "validation block"
    assert man["training_data_sha256"] == m.training_data_sha256_
    assert "model.onnx" in man["files"] and "state.json" in man["files"]
    assert not any(f.endswith((".pkl", ".pickle", ".joblib")) for f in man["files"])
    for loaded in (load_model(out), model_class(kind).load(out)):
        assert type(loaded) is type(m) and loaded.threshold_ == m.threshold_
        p2, e2 = loaded.predict_outputs(test)
        np.testing.assert_allclose(p2, p, rtol=0, atol=1e-9)
        np.testing.assert_allclose(e2, e, rtol=0, atol=1e-9)


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_scikit_learn_parameters_and_clone(kind, synth_frames, fitted_models):
    """Keyword hyper-parameters, get_params / set_params, and sklearn.base.clone: an unfitted
    copy with the same parameters that fits to the same predictions."""
    from sklearn.base import clone
    cls = model_class(kind)
    m = cls(**FAST_PARAMS[kind])
    params = m.get_params()
    assert set(params) == set(cls.defaults())
    assert all(params[k] is v for k, v in FAST_PARAMS[kind].items())
    assert params["feature_set"] is None and params["feature_names"] == ()
    assert cls(**params).params == m.params
    fitted = fitted_models[kind]
    c = clone(fitted)
    assert type(c) is cls and c is not fitted
    assert c.get_params() == fitted.get_params()
    assert not [a for a in vars(c) if a.endswith("_") and not a.startswith("_")], \
        "clone must be unfitted"
    train, val, test = synth_frames
    if kind in ("cn0_threshold", "elevation_threshold", "cn0_elevation_threshold", "xgboost"):
        # deterministic fits: the clone refits to the very same predictions
        np.testing.assert_allclose(c.fit(train, val).predict_p_nlos(test),
                                   fitted.predict_p_nlos(test), atol=1e-9)
    # set_params changes and re-validates, like the constructor
    assert m.set_params(calibration="isotonic") is m
    assert m.params["calibration"] == m.get_params()["calibration"] == "isotonic"
    with pytest.raises(ValueError, match="calibration"):
        m.set_params(calibration="beta")
    with pytest.raises(ValueError, match="no_such_parameter"):
        m.set_params(no_such_parameter=1)
    assert kind in repr(cls(seed=3)) or cls.__name__ in repr(cls(seed=3))
    assert "seed=3" in repr(cls(seed=3))


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_feature_schema_mismatch_refused(kind, synth_frames, fitted_models):
    test = synth_frames[2]
    m = fitted_models[kind]
    first, last = m.feature_names_[1], m.feature_names_[-1]
    with pytest.raises(ValueError, match=first):
        m.predict(test.drop(columns=[first]))
    bad = test.copy()
    bad.loc[bad.index[3], last] = np.nan
    with pytest.raises(ValueError, match=last):
        m.predict_p_nlos(bad)
    bad = test.copy()
    bad["el_deg"] = bad["el_deg"].astype(str)
    with pytest.raises(ValueError, match="el_deg"):
        m.predict_error(bad)


def test_feature_set_and_names_resolve_and_must_agree():
    m = build_model("xgboost", {"feature_set": "paper"})
    assert m.params["feature_names"] == feature_set("paper").columns
    named = build_model("xgboost", {"feature_names": list(feature_set("paper").columns)})
    assert named.params["feature_set"] == "paper"
    custom = build_model("xgboost", {"feature_names": ["el_deg", "cn0_rel_dbhz"]})
    assert custom.params["feature_set"] == "custom"
    assert build_model("xgboost").params["feature_set"] == DEFAULT_FEATURE_SET
    assert COMMON_DEFAULTS["feature_set"] is None  # "the class's default", resolved above
    with pytest.raises(ValueError, match="differ from feature set 'paper'"):
        build_model("xgboost", {"feature_set": "paper", "feature_names": ["el_deg"]})
    with pytest.raises(ValueError, match="feature_set.*unknown feature set 'raw'"):
        build_model("lstm", {"feature_set": "raw"})
    with pytest.raises(ValueError, match="calibration"):
        build_model("xgboost", {"calibration": "beta"})
    with pytest.raises(ValueError, match="cn0_dbhz"):
        build_model("cn0_threshold", {"feature_set": "invariant"})


def test_model_trained_on_fewer_features_needs_only_those(synth_frames):
    train, val, test = synth_frames
    names = ("el_deg", "az_deg", "cn0_dbhz")
    m = build_model("xgboost", {"n_estimators": 10, "feature_names": names}).fit(train, val)
    assert m.feature_names_ == names
    p = m.predict_p_nlos(test.drop(columns=["residual_ls_m", "rss_ls_m", "residual_z"]))
    assert p.shape == (len(test),)


def test_unknown_kind_and_parameter_named():
    with pytest.raises(ValueError, match="'random_forest'"):
        build_model("random_forest")
    with pytest.raises(ValueError, match="n_trees"):
        build_model("xgboost", {"n_trees": 3})
    with pytest.raises(ValueError, match="max_depth"):
        build_model("xgboost", {"max_depth": "deep"})
    with pytest.raises(ValueError, match="heads"):
        build_model("te_lstm", {"d_model": 30, "heads": 4})
    with pytest.raises(ValueError, match="pos_weight"):
        build_model("lstm", {"pos_weight": -1.0})


def test_fit_returns_self_and_load_checks_kind(synth_frames, fitted_models, tmp_path):
    train, val, _ = synth_frames
    m = build_model("cn0_threshold")
    assert m.fit(train, val) is m
    out = fitted_models["xgboost"].save(tmp_path / "x")
    with pytest.raises(ArtifactError, match="xgboost"):
        model_class("svm").load(out)
    with pytest.raises(FileExistsError):
        fitted_models["xgboost"].save(out, overwrite=False)


def test_cn0_threshold_hand_worked():
    # NLOS exactly when C/N0 <= 30 dB-Hz: the tuned threshold separates the two sets
    cn0 = np.array([20.0, 25.0, 30.0, 34.0, 40.0, 45.0])
    df = pd.DataFrame({"time_gps_s": np.arange(6.0), "sv_id": "G01", "el_deg": 30.0,
                       "az_deg": 0.0, "cn0_dbhz": cn0, "residual_ls_m": 0.0, "rss_ls_m": 0.0,
                       "is_nlos": cn0 <= 30, "pr_error_m": np.where(cn0 <= 30, 25.0, 1.0),
                       "dataset": "d", "sequence": "s"})
    m = build_model("cn0_threshold").fit(df)
    assert 30.0 <= m.feature_threshold_ < 34.0
    p, e = m.predict_outputs(df)
    np.testing.assert_array_equal(p >= 0.5, cn0 <= 30)
    np.testing.assert_array_equal(e, np.where(cn0 <= 30, 25.0, 1.0))


def test_balanced_svm_recovers_nlos_recall_on_imbalanced_data():
    # the paper's SVM vs SVM*: on an LOS-heavy set the plain SVM at p >= 0.5 misses NLOS
    df = make_features(n_epochs=300, n_sats=10, seed=3, nlos_rate=0.06)
    df["is_nlos"] = df["pr_error_m"].abs() > 10
    df = df.assign(residual_ls_m=0.0, rss_ls_m=0.0)  # harder: no residual cue
    from _synth_features import split_frames
    train, _, test = split_frames(df)
    rec = {}
    for kind in ("svm", "svm_balanced"):
        m = build_model(kind, {"n_components": 60, "tune_threshold": False,
                               "feature_set": "paper"}).fit(train)
        yp = m.predict_p_nlos(test) >= 0.5
        y = test["is_nlos"].to_numpy()
        rec[kind] = (yp & y).sum() / y.sum()
    assert rec["svm_balanced"] > rec["svm"] + 0.2, rec


def test_cn0_elevation_threshold_hand_worked():
    # NLOS exactly when C/N0 <= 20 + 0.3 el: no single C/N0 threshold separates the sets,
    # the rule with a slope does
    rng = np.random.default_rng(2)
    el = rng.uniform(10, 85, 400)
    cn0 = 20 + 0.3 * el + rng.choice([-1.0, 1.0], 400) * rng.uniform(0.5, 1.5, 400)
    nlos = cn0 <= 20 + 0.3 * el
    df = pd.DataFrame({"time_gps_s": np.arange(400.0), "sv_id": "G01", "el_deg": el,
                       "az_deg": 0.0, "cn0_dbhz": cn0, "residual_ls_m": 0.0, "rss_ls_m": 0.0,
                       "is_nlos": nlos, "pr_error_m": np.where(nlos, 25.0, 1.0),
                       "dataset": "d", "sequence": "s"})
    m = build_model("cn0_elevation_threshold").fit(df)
    assert m.elevation_slope_ == pytest.approx(0.3, abs=0.03)
    # (the threshold is tuned on a grid of quantiles: it may miss the gap by a row)
    assert np.mean((m.predict_p_nlos(df) >= 0.5) == nlos) >= 0.99
    flat = build_model("cn0_threshold").fit(df)
    assert np.mean((flat.predict_p_nlos(df) >= 0.5) == nlos) < 0.95
