"""A new SQLite store starts from the empty, migrated template: it works as MLflow's own, its
default experiment keeps its artifacts beside the database, an existing store is never
written over, and without a writable cache MLflow creates the store itself."""

from __future__ import annotations

import sqlite3
from contextlib import closing

import mlflow
from mlflow.tracking import MlflowClient

from gnss_outliers.pipelines import tracking


def _default_artifacts(db) -> str:
    with closing(sqlite3.connect(db)) as con:
        return con.execute("SELECT artifact_location FROM experiments "
                           "WHERE experiment_id = 0").fetchone()[0]


def test_a_new_store_is_a_copy_of_the_template_and_works(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    ws = tmp_path / "ws"
    ws.mkdir()
    uri = f"sqlite:///{ws / 'mlflow.db'}"
    tracking.prepare_store(uri)
    template = tracking.empty_store_template()
    assert template.parent == tmp_path / "cache" / "gnss-outliers"
    assert (ws / "mlflow.db").is_file()
    assert _default_artifacts(ws / "mlflow.db") == (ws / "mlartifacts" / "0").as_uri()
    # the template itself keeps its own location: every copy is fixed, not the original
    assert _default_artifacts(template) != _default_artifacts(ws / "mlflow.db")
    exp = tracking.ensure_experiment("t", uri, ws)
    with mlflow.start_run(experiment_id=exp) as run:
        mlflow.log_metric("m", 1.5)
    client = MlflowClient(tracking_uri=uri)
    assert client.get_run(run.info.run_id).data.metrics == {"m": 1.5}
    client.create_registered_model("reg")
    assert client.get_registered_model("reg").name == "reg"
    assert not list(ws.glob(".mlflow.db.tmp-*"))


def test_an_existing_store_is_never_replaced(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    db = tmp_path / "mlflow.db"
    db.write_bytes(b"someone else's store")
    tracking.prepare_store(f"sqlite:///{db}")
    assert db.read_bytes() == b"someone else's store"


def test_without_a_writable_cache_mlflow_makes_the_store(tmp_path, monkeypatch):
    blocked = tmp_path / "cache"
    blocked.write_text("a file where the cache folder would go")
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocked))
    ws = tmp_path / "ws"
    ws.mkdir()
    uri = f"sqlite:///{ws / 'mlflow.db'}"
    tracking.prepare_store(uri)
    assert not (ws / "mlflow.db").exists()
    exp = tracking.ensure_experiment("t", uri, ws)
    assert MlflowClient(tracking_uri=uri).get_experiment(exp).name == "t"
