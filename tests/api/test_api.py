"""The top-level Python API, used as a user's script would: nothing but ``gnss_outliers``."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

import gnss_outliers as go

SHORT_DRIVE = """datasets:
  short_dense:
    reader: synthetic
    description: a short generated dense drive
    constellations: [G, E, C]
    options: {preset: synthetic_dense, settings: {duration_s: 240, rate_hz: 1, seed: 4}}
    sequences:
      first: [0.0, 120.0]
      second: [120.0, 240.0]
"""


@pytest.fixture()
def catalog(tmp_path, monkeypatch):
    monkeypatch.setenv("GNSS_OUTLIERS_WORKSPACE", str(tmp_path / "ws"))
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'ws' / 'mlflow.db'}")
    p = tmp_path / "mine.yaml"
    p.write_text(SHORT_DRIVE)
    return p


def test_import_is_light_and_names_the_api():
    assert {"load_dataset", "build_features", "train", "export", "localize"} <= set(go.__all__)
    with pytest.raises(AttributeError):
        go.no_such_function  # noqa: B018
    code = ("import sys, gnss_outliers; "
            "print(sorted(m for m in ('pandas', 'torch', 'gtsam', 'mlflow') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


@pytest.mark.slow  # generates a drive, solves the reference, trains and localizes (~20 s)
def test_synthetic_drive_to_closed_loop_through_the_api(catalog, tmp_path, monkeypatch):
    ds = go.load_dataset("short_dense", catalog=catalog)
    assert isinstance(ds.observations, pd.DataFrame) and len(ds.observations) > 1000
    assert ds.ground_truth is not None and ds.missing_files == []
    feats = go.build_features(ds)
    assert {"el_deg", "cn0_dbhz", "residual_ls_m", "is_nlos", "label_rule"} <= set(feats)
    assert set(feats["label_rule"]) == {"synthetic_truth"}

    model = go.train(feats, model="xgboost", params={"n_estimators": 30, "max_depth": 3})
    assert 0.0 < model.metrics_["test"]["nlos_f1"] <= 1.0
    art = go.export(model, tmp_path / "xgb")
    assert (art / "manifest.json").is_file() and (art / "model.onnx").is_file()
    again = go.load_model(art)
    np.testing.assert_allclose(again.predict_p_nlos(feats.head(50)),
                               model.predict_p_nlos(feats.head(50)), rtol=1e-6)

    res = go.localize(ds, variant="cauchy_95", model=art, strategy="exclude")
    assert np.isfinite(res.summary["err2d_mean_m"]) and res.summary["err2d_mean_m"] < 30
    assert res.summary["strategy"] == "exclude" and res.summary["excluded_rows"] > 0
    assert len(res.trajectory) == ds.observations["time_gps_s"].nunique()
    assert {"lat_deg", "lon_deg", "height_m"} <= set(res.trajectory)
    # the stage folder holds the map and CSV exports, all strict JSON
    geo = json.loads((res.out_dir / "trajectory.geojson").read_text())
    assert geo["features"][0]["geometry"]["type"] == "LineString"
    assert (res.out_dir / "trajectory.csv").is_file()
    # a fitted model object works as well, and the same run is reused from the workspace
    res2 = go.localize(ds, variant="cauchy_95", model=model, strategy="exclude")
    assert res2.summary["err2d_mean_m"] == pytest.approx(res.summary["err2d_mean_m"])
    # predictions of the model on the dataset, scored against its labels
    preds = go.predict(ds, art)
    assert len(preds) == len(feats) and "is_nlos_pred" in preds
    assert 0 < preds.attrs["summary"]["nlos_f1"] <= 1
    # the same artifact shipped as package data: pretrained:NAME everywhere a model goes
    from gnss_outliers.features import model_ref
    monkeypatch.setattr(model_ref, "pretrained_root", lambda: tmp_path)
    pre = go.predict(ds, "pretrained:xgb")
    np.testing.assert_allclose(pre["p_nlos"], preds["p_nlos"])
    assert go.load_model("pretrained:xgb").params == model.params
    res3 = go.localize(ds, variant="cauchy_95", model="pretrained:xgb", strategy="exclude")
    assert res3.summary["err2d_mean_m"] == pytest.approx(res.summary["err2d_mean_m"])
    assert res3.summary["model"] == "pretrained:xgb"
    # a plain robust run without a model
    base = go.localize(ds, variant="gaussian")
    assert base.summary["strategy"] is None and np.isfinite(base.summary["err2d_mean_m"])


def test_build_features_settings_are_routed_and_checked(catalog):
    ds = go.load_dataset("short_dense", catalog=catalog)
    with pytest.raises(go.ConfigError, match="unknown setting 'elevation_mask'"):
        go.build_features(ds, elevation_mask=15)


def test_unknown_dataset_lists_the_catalog(catalog):
    with pytest.raises(go.ConfigError, match="unknown dataset 'atlantis'.*short_dense"):
        go.load_dataset("atlantis", catalog=catalog)


def test_list_datasets_reports_files(catalog, tmp_path):
    df = go.list_datasets(catalog, data_dir=tmp_path / "empty")
    row = df.set_index("name").loc["urbannav_hk_tst"]
    assert not row["ready"] and row["files_present"] == 0 and row["catalog"] == "built-in"
    mine = df.set_index("name").loc["short_dense"]
    assert mine["ready"] and mine["catalog"] == str(catalog)


def test_every_name_is_checked_before_any_work(catalog, monkeypatch):
    """Dataset, model kind, feature set, variant, strategy and model reference: a bad one is
    a ConfigError / ArtifactError naming it and the known ones, before any stage runs."""
    from gnss_outliers.pipelines import localize, prediction, runner, stages, training

    def no_work(*a, **k):
        raise AssertionError("work ran before the names were checked")
    for module in (runner, stages, localize, prediction, training):
        monkeypatch.setattr(module, "run_stage", no_work)
    monkeypatch.setattr(training, "fit_on_blocks", no_work)
    ds = go.load_dataset("short_dense", catalog=catalog)
    with pytest.raises(go.ConfigError, match="unknown variant 'cauchy_99'.*gaussian"):
        go.localize(ds, variant="cauchy_99")
    with pytest.raises(go.ConfigError, match="unknown strategy 'ignore'.*exclude"):
        go.localize(ds, variant="gaussian", model="some/folder", strategy="ignore")
    with pytest.raises(go.ArtifactError, match="pretrained:nope': no such pretrained model"):
        go.localize(ds, model="pretrained:nope")
    with pytest.raises(go.ArtifactError, match="models:/NAME/VERSION"):
        go.predict(ds, "models:/only-a-name")
    feats = pd.DataFrame()
    with pytest.raises(go.ConfigError, match="unknown model kind 'forest'.*xgboost"):
        go.train(feats, model="forest")
    with pytest.raises(go.ConfigError, match="unknown feature set 'raw'"):
        go.train(feats, params={"feature_set": "raw"})
    with pytest.raises(go.ConfigError, match="n_trees"):
        go.train(feats, params={"n_trees": 3})


def test_the_command_line_and_the_api_read_one_default_each():
    import inspect

    from gnss_outliers.estimation.registry import DEFAULT_VARIANT
    from gnss_outliers.models.registry import DEFAULT_MODEL
    from gnss_outliers.pipelines.cli import build_parser
    p = build_parser()
    assert p.parse_args(["train", "--dataset", "a"]).model == DEFAULT_MODEL
    assert p.parse_args(["localize", "--dataset", "a"]).variant == DEFAULT_VARIANT
    assert inspect.signature(go.train).parameters["model"].default == DEFAULT_MODEL
    assert inspect.signature(go.localize).parameters["variant"].default == DEFAULT_VARIANT
