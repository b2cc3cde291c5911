"""A whole experiment through ``gnss-outliers run`` on two short generated drives: every stage,
every folder with its manifest, every JSON strict, a champion for every model, and the
README's closed-loop command against that champion."""

from __future__ import annotations

import json
from pathlib import Path

import mlflow
import pytest

from gnss_outliers.features import schemas as S
from gnss_outliers.features.tables import read_table
from gnss_outliers.pipelines import cli
from gnss_outliers.pipelines.experiment import closed_loop_metrics

from feature_frames import two_drive_catalog

DURATION_S = 60
CATALOG = two_drive_catalog("mini", DURATION_S, (21, 22))
CONFIG = """experiment: mini
datasets: [mini_dense, mini_suburban]
stages:
  train:
    models: [cn0_threshold, xgboost]
    params: {xgboost: {n_estimators: 20, max_depth: 3}}
  evaluate:
    train_sets: [mini_dense, mini_suburban]
    models: [xgboost]
    importance_repeats: 1
    importance_rows: 500
    scatter_points: 200
  localize:
    datasets: [mini_dense, mini_suburban]
    variants: [gaussian, cauchy_95]
    strategies: [exclude]
    strategy_base: cauchy_95
parallel: {backend: sequential, n_jobs: 1}
"""


def _strict(path: Path):
    def refuse(c):
        raise ValueError(f"{path}: non-standard JSON constant {c}")
    return json.loads(path.read_text(), parse_constant=refuse)


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    root = tmp_path_factory.mktemp("exp")
    (root / "cat.yaml").write_text(CATALOG)
    (root / "exp.yaml").write_text(CONFIG)
    ws = root / "ws"
    rc = cli.main(["run", str(root / "exp.yaml"), "--catalog", str(root / "cat.yaml"),
                   "--workspace", str(ws)])
    assert rc == 0
    return root, ws


@pytest.mark.slow  # a whole experiment: 2 drives, 4 models, cross-evaluation, 8 closed-loop runs
def test_every_folder_has_a_manifest_and_every_json_is_strict(experiment):
    root, ws = experiment
    jsons = list(ws.rglob("*.json"))
    assert len(jsons) > 20
    for f in jsons:
        _strict(f)
    for summary in ws.rglob("summary.json"):
        if "mlartifacts" in summary.parts:  # MLflow's own copies of logged outputs
            continue
        assert (summary.parent / "manifest.json").is_file(), summary.parent
    assert (ws / "mini" / "closed_loop" / "manifest.json").is_file()
    assert (ws / "mini" / "evaluate" / "manifest.json").is_file()
    assert (ws / "mlflow.db").is_file() and not (root / "artifacts").exists()


@pytest.mark.slow
def test_the_champion_serves_the_closed_loop_and_mlflow(experiment, capsys, monkeypatch):
    root, ws = experiment
    uri = f"sqlite:///{ws / 'mlflow.db'}"
    name = "mini-xgboost-mini_dense"
    out = root / "loc"
    rc = cli.main(["localize", "--dataset", "mini_dense", "--variant", "cauchy_95", "--model",
                   f"models:/{name}@champion", "--strategy", "exclude", "--catalog",
                   str(root / "cat.yaml"), "--workspace", str(ws), "--out", str(out)])
    summary = json.loads(capsys.readouterr().out)
    assert rc == 0 and summary["strategy"] == "exclude" and summary["excluded_rows"] > 0
    traj = read_table(out / "trajectory.parquet", S.TRAJECTORY)
    assert len(traj) == DURATION_S and traj["lat_deg"].notna().all()
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    mlflow.set_tracking_uri(uri)
    model = mlflow.pyfunc.load_model(f"models:/{name}@champion")
    feats = read_table(ws / "mini" / "mini_dense" / "features" / "features.parquet", S.FEATURES)
    pred = model.predict(feats)
    assert len(pred) == len(feats) and pred["p_nlos"].between(0, 1).all()


@pytest.mark.slow
def test_a_second_run_reuses_everything_and_retrain_keeps_the_champion(experiment, capsys):
    root, ws = experiment
    args = ["--catalog", str(root / "cat.yaml"), "--workspace", str(ws)]
    assert cli.main(["retrain", str(root / "exp.yaml"), *args]) == 0
    text = capsys.readouterr().out
    assert text.count(": unchanged") == 4, text  # 2 models x 2 train sets, champions already set
    summary = _strict(ws / "mini" / "retrain_summary.json")
    assert {d["champion_before"] for d in summary["decisions"]} == {"1"}


def test_closed_loop_metrics_name_a_pooled_train_set_by_its_short_name():
    pool = "+".join(f"urbannav_hk2021_{p}_{r}" for p in ("tst", "wp", "mk")
                    for r in ("ublox", "xiaomi", "novatel"))
    rows = [{"dataset": "smartloc_berlin_full", "group": "OOD", "train_set": pool,
             "variant": "te_lstm:inflate/lcauchy_80", "err2d_mean_m": 9.45, "availability": 1.0},
            {"dataset": "smartloc_berlin_full", "group": "OOD", "train_set": "",
             "variant": "gaussian", "err2d_mean_m": 11.14}]
    m = closed_loop_metrics(rows)
    assert max(map(len, m)) < 250
    assert m["smartloc_berlin_full.OOD.none.gaussian.err2d_mean_m"] == 11.14
    short = [k for k in m if ".pool9-" in k]
    assert len(short) == 2 and all("te_lstm_inflate_lcauchy_80" in k for k in short)
