"""The train stage: summary, artifact, predictions, MLflow run and registry, read back."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import yaml
from feature_frames import context, synthetic_features

from gnss_outliers.features.errors import MissingDataError
from gnss_outliers.features.schemas import PREDICTIONS
from gnss_outliers.models.base import load_model
from gnss_outliers.features.artifact import open_artifact
from gnss_outliers.pipelines import model_registry, training
from gnss_outliers.pipelines.config import ExperimentConfig
from gnss_outliers.pipelines.errors import ConfigError
from gnss_outliers.pipelines.runner import load_output
from gnss_outliers.pipelines.tracking import MAX_METRIC_NAME, flatten_metrics, metric_name

SMALL = {"xgboost": {"n_estimators": 20, "max_depth": 3},
         "svm": {"n_components": 30, "max_iter": 10},
         "lstm": {"window_length": 3, "hidden": 4, "max_epochs": 1, "batch_size": 512}}


def _cfg(tmp_path, **train) -> ExperimentConfig:
    return ExperimentConfig.model_validate({
        "experiment": "t", "datasets": ["synthetic_dense"], "workspace": str(tmp_path / "a"),
        "tracking": {"uri": f"sqlite:///{tmp_path / 'a' / 'mlflow.db'}"},
        "stages": {"train": {"params": SMALL, **train}}})


@pytest.fixture(scope="module")
def tables():
    return {"synthetic_dense": synthetic_features("synthetic_dense", n_epochs=160, n_sats=8,
                                                  seed=3)}


def test_train_writes_summary_artifact_predictions_and_mlflow(tmp_path, tables):
    from mlflow.tracking import MlflowClient

    cfg = _cfg(tmp_path)
    s = training.train_model(context(cfg), ["synthetic_dense"], "xgboost", tables=tables)
    out = tmp_path / "a" / "t" / "synthetic_dense" / "train" / "xgboost"
    assert s["out_dir"] == str(out) and not s["cached"]

    # summary.json: per-class metrics, regression, timing, balance, baselines
    disk = json.loads((out / "summary.json").read_text())
    for k in ("los_precision", "los_recall", "los_f1", "nlos_precision", "nlos_recall",
              "nlos_f1", "accuracy", "rmse_m", "mae_m"):
        assert 0 <= disk["test"][k] < np.inf, k
    assert disk["train_s"] > 0
    bal = disk["class_balance"]
    # every row is in a block or in a guard gap between two (20 s before each cut)
    assert sum(bal[b]["rows"] for b in ("train", "val", "test")) + disk["guard_rows"] == 160 * 8
    assert disk["guard_rows"] == 2 * 20 * 8
    assert bal["test"]["n_nlos"] + bal["test"]["n_los"] == bal["test"]["rows"]
    base = disk["baselines"]["cn0_threshold"]
    assert 0 < base["nlos_f1"] <= 1 and np.isfinite(base["feature_threshold"])
    assert "elevation_threshold" in disk["baselines"]

    # the artifact: checksums valid, run id recorded, model reloads and predicts the same
    manifest = open_artifact(out / "model").manifest
    run_id = disk["mlflow"]["run_id"]
    assert manifest["mlflow_run_id"] == run_id and manifest["model_kind"] == "xgboost"
    preds = load_output(out, "predictions", PREDICTIONS)
    assert len(preds) == 160 * 8 and preds["p_nlos"].between(0, 1).all()
    model = load_model(out / "model")
    df = tables["synthetic_dense"]
    merged = df.merge(preds, on=["time_gps_s", "sv_id"])
    np.testing.assert_allclose(model.predict_p_nlos(merged), merged["p_nlos"], rtol=1e-6)
    # blocks follow time over the whole drive (not per sequence): train < val < test, each
    # gap at least the 20-s guard
    t = {b: merged.loc[merged["block"] == b, "time_gps_s"] for b in ("train", "val", "test")}
    assert t["val"].min() - t["train"].max() > 20 - 1e-6
    assert t["test"].min() - t["val"].max() > 20 - 1e-6
    assert set(merged["block"]) == {"train", "val", "test", "guard"}
    # the test metrics are those of the test block's predictions
    test = merged[merged["block"] == "test"]
    yp = test["p_nlos"] >= disk["decision_threshold"]
    tp = int((yp & test["is_nlos"]).sum())
    prec = tp / max(int(yp.sum()), 1)
    assert disk["test"]["nlos_precision"] == pytest.approx(prec)

    # gnssFGO csv: tow within the week, isLOS the negation of the decision
    csv = pd.read_csv(out / "nlos_gnssfgo.csv")
    assert list(csv.columns) == ["tow", "prn", "isLOS"]
    assert csv["tow"].between(0, 604800).all()
    j = csv.merge(preds.assign(tow=np.round(np.mod(preds["time_gps_s"], 604800), 3)),
                  left_on=["tow", "prn"], right_on=["tow", "sv_id"])
    assert len(j) == len(csv)
    assert ((j["isLOS"] == 1) == ~j["is_nlos_pred"]).all()

    # MLflow read back: metrics, params, tags, artifacts, registered version
    client = MlflowClient(tracking_uri=cfg.tracking.uri)
    run = client.get_run(run_id)
    assert run.data.metrics["test.nlos_f1"] == pytest.approx(disk["test"]["nlos_f1"])
    assert run.data.metrics["baseline.cn0_threshold.nlos_f1"] == pytest.approx(base["nlos_f1"])
    assert run.data.params["model_kind"] == "xgboost"
    assert run.data.tags["git_revision"] and run.data.tags["data_sha256.synthetic_dense"]
    arts = {a.path for a in client.list_artifacts(run_id, "model")}
    assert {"model/MLmodel", "model/pyfunc_model.py", "model/artifacts"} <= arts
    assert {a.path for a in client.list_artifacts(run_id, "config")} == {
        "config/resolved_config.json"}
    # registered per experiment, model and training set, with the champion alias at once
    name = "t-xgboost-synthetic_dense"
    assert disk["mlflow"]["registered_model"] == name
    versions = client.search_model_versions(f"name='{name}'")
    assert [v.run_id for v in versions] == [run_id]
    assert disk["mlflow"]["version"] == str(versions[0].version)
    uri = cfg.tracking.uri
    assert model_registry.get_alias_version(name, "champion", uri) == str(versions[0].version)
    assert model_registry.get_alias_version(name, "challenger", uri) is None

    # the registered version is an MLflow pyfunc model that predicts on a features table
    import mlflow
    mlflow.set_tracking_uri(uri)
    pyfunc = mlflow.pyfunc.load_model(f"models:/{name}@champion")
    out_pf = pyfunc.predict(df.iloc[:50])
    np.testing.assert_allclose(out_pf["p_nlos"], model.predict_p_nlos(df.iloc[:50]), rtol=1e-5)
    assert out_pf["is_nlos_pred"].dtype == bool
    # and resolves to a local verified artifact folder with the same files
    # the manifest is parsed once per resolution (downloaded, then from the cache), and the
    # verified artifact goes on to the predictor without another read
    from gnss_outliers.estimation.predictor import ArtifactPredictor
    from gnss_outliers.features import artifact as A
    parsed = []
    real = A.read_artifact_manifest
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(A, "read_artifact_manifest", lambda p: parsed.append(p) or real(p))
        for expect in (1, 2):
            local = model_registry.resolve_model_uri(f"models:/{name}@champion", uri,
                                                     cache_dir=tmp_path / "cache")
            ArtifactPredictor(local)
            assert len(parsed) == expect
    assert open_artifact(local).manifest["files"] == manifest["files"]
    assert manifest["training"]["datasets"] == ["synthetic_dense"]
    assert set(manifest["training"]["seen_drive_spans_gps_s"]) == {"synthetic_dense"}  # its drive
    with pytest.raises(MissingDataError, match="not in the model registry"):
        model_registry.resolve_model_uri(f"models:/{name}@nope", uri,
                                         cache_dir=tmp_path / "cache")

    # unchanged inputs: the stage is reused and no second run is logged
    s2 = training.train_model(context(cfg), ["synthetic_dense"], "xgboost", tables=tables)
    assert s2["cached"]
    exp = client.get_experiment_by_name("t")
    assert len(client.search_runs([exp.experiment_id])) == 1


def test_deep_model_and_baseline_train(tmp_path, tables):
    cfg = _cfg(tmp_path, register_models=False)
    s = training.train_model(context(cfg), ["synthetic_dense"], "lstm", tables=tables)
    assert s["model_kind"] == "lstm" and "version" not in s["mlflow"]
    manifest = open_artifact(s["artifact"]).manifest
    assert manifest["input"]["layout"] == "track_window"
    b = training.train_model(context(cfg), ["synthetic_dense"], "cn0_threshold", tables=tables)
    # the baseline does not repeat itself among its baselines
    assert set(b["baselines"]) == {"elevation_threshold"}


def test_bad_inputs_are_named(tmp_path, tables):
    cfg = _cfg(tmp_path)
    with pytest.raises(MissingDataError, match="no feature table"):
        training.train_model(context(cfg), ["smartloc_berlin"], "svm", tables=tables)
    one_class = {"synthetic_dense": tables["synthetic_dense"].assign(is_nlos=False)}
    with pytest.raises(MissingDataError, match="one class"):
        training.train_model(context(cfg), ["synthetic_dense"], "svm", tables=one_class)
    bad = ExperimentConfig.model_validate({**cfg.model_dump(), "stages": {
        "train": {"params": {"svm": {"n_componentz": 3}}}}})
    with pytest.raises(ConfigError, match="n_componentz"):
        training.train_model(context(bad), ["synthetic_dense"], "svm", tables=tables)
    assert training.train_set("a+b").datasets == ("a", "b")
    with pytest.raises(ConfigError, match="empty train set"):
        training.train_model(context(cfg), "+", "svm", tables=tables)


def test_cli_train_prints_summary(tmp_path, tables, monkeypatch, capsys):
    from gnss_outliers.pipelines import cli

    cfg_path = tmp_path / "c.yaml"
    cfg_path.write_text(yaml.safe_dump(_cfg(tmp_path, register_models=False)
                                       .model_dump(mode="json")))
    monkeypatch.setattr(training, "load_feature_tables",
                        lambda ctx, names, force=(): (
                            {n: tables[n] for n in names}, {n: "x" for n in names}))
    # the drive's epochs are those of the frames standing in for the features stage
    monkeypatch.setattr(training.stages, "drive_epochs", lambda ctx, names: {
        n: tables[n]["time_gps_s"].to_numpy() for n in names})
    rc = cli.main(["train", "--dataset", "synthetic_dense", "--model", "svm", "--config",
                   str(cfg_path), "--out", str(tmp_path / "out")])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["model_kind"] == "svm" and out["out_dir"] == str(tmp_path / "out")
    assert (tmp_path / "out" / "model" / "manifest.json").is_file()


def test_two_receivers_on_one_vehicle_pool_into_one_training_table():
    # the same satellites at the same times, seen by two receivers (UrbanNav 2021 carries a
    # u-blox, a phone and a NovAtel on one car): one pooled table, keyed by its dataset too
    a = synthetic_features("receiver_a", n_epochs=200, n_sats=6, seed=1)
    b = synthetic_features("receiver_b", n_epochs=200, n_sats=6, seed=2, cn0_offset_db=-6)
    assert a[["time_gps_s", "sv_id"]].equals(b[["time_gps_s", "sv_id"]])
    fit = training.fit_on_blocks(pd.concat([a, b], ignore_index=True), "xgboost",
                                 {"n_estimators": 20}, (0.6, 0.2, 0.2))
    assert set(fit.blocks["test"]["dataset"]) == {"receiver_a", "receiver_b"}
    assert len(fit.frame) == len(a) + len(b)


def test_metric_names_are_valid_mlflow_names_of_bounded_length():
    assert metric_name("test.nlos_f1") == "test.nlos_f1"
    assert metric_name("svm@a+b.nlos_f1") == "svm_at_a_plus_b.nlos_f1"
    assert metric_name("xgboost [invariant]@receiver=novatel.f1") == \
        "xgboost _invariant__at_receiver_novatel.f1"
    assert metric_name("d.OOD.none.te_lstm:inflate/lcauchy_80.m") == \
        "d.OOD.none.te_lstm_inflate_lcauchy_80.m"
    pool = "+".join(f"urbannav_hk2021_{p}_{r}" for p in ("tst", "wp", "mk")
                    for r in ("ublox", "xiaomi", "novatel"))
    long_a, long_b = metric_name(f"svm@{pool}.nlos_f1"), metric_name(f"svm@{pool}.nlos_f1_id")
    assert len(long_a) <= MAX_METRIC_NAME and len(long_b) <= MAX_METRIC_NAME
    assert long_a != long_b and long_a == metric_name(f"svm@{pool}.nlos_f1")
    assert flatten_metrics({"a@b": {"x": 1, "nan": float("nan"), "flag": True}}) == {
        "a_at_b.x": 1.0}
