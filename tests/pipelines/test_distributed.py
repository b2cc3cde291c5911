"""Dask distributed as a backend of the executor: a LocalCluster of worker processes gives
the same results as the sequential backend for cross-evaluation, the localizer comparison (the
closed loop runs through the same fan-out) and the retrain scores.

One cluster (two worker processes, one thread each) serves the tests through
``parallel.address``, as a remote scheduler would; one test lets the executor start and close
its own LocalCluster (no address).
"""

from __future__ import annotations

import distributed  # the 'distributed' extra, which make test installs
import numpy as np
import pandas as pd
import pytest
from feature_frames import cn0_rule_table, context, two_dataset_tables
from live_processes import live_descendants, wait_gone

from gnss_outliers.features import schemas as S
from gnss_outliers.features.tables import read_table
from gnss_outliers.features.splits import TimeSplit
from gnss_outliers.pipelines import crosseval, localize
from gnss_outliers.pipelines import model_registry as registry
from gnss_outliers.pipelines.config import ExperimentConfig, Parallel
from gnss_outliers.pipelines.retrain import Candidate, promote_all

pytestmark = pytest.mark.slow  # worker processes import the whole stack (~10-40 s a test)

SETS = ("synthetic_dense", "smartloc_berlin")


@pytest.fixture(scope="module")
def address():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        yield cluster.scheduler_address


@pytest.fixture(scope="module")
def tables():
    return two_dataset_tables()


def _ce_config(tmp_path, **parallel) -> ExperimentConfig:
    return ExperimentConfig.model_validate({
        "experiment": "ce", "datasets": list(SETS), "workspace": str(tmp_path / "a"),
        "tracking": {"uri": f"sqlite:///{tmp_path / 'a' / 'mlflow.db'}"},
        "parallel": parallel,
        "stages": {"train": {"models": ["svm", "xgboost"],
                             "params": {"xgboost": {"n_estimators": 15, "max_depth": 3},
                                        "svm": {"n_components": 20, "max_iter": 5}}},
                   "evaluate": {"train_sets": list(SETS), "test_sets": list(SETS),
                                "importance_repeats": 1, "importance_rows": 300,
                                "scatter_points": 200}}})


def _same_job_results(a: list[dict], b: list[dict]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert (x["kind"], x["train_set"]) == (y["kind"], y["train_set"])
        pd.testing.assert_frame_equal(pd.DataFrame(x["rows"]), pd.DataFrame(y["rows"]),
                                      check_exact=True)
        pd.testing.assert_frame_equal(x["importance"], y["importance"], check_exact=True)
        assert x["threshold"] == y["threshold"]
        for name in x["scatter"]:
            np.testing.assert_array_equal(x["scatter"][name][1], y["scatter"][name][1])


def test_crosseval_jobs_on_an_own_local_cluster_match_sequential(tmp_path, tables):
    specs = [s for s in crosseval.job_specs(context(_ce_config(tmp_path)),
                                           TimeSplit.from_frames(tables.values()))
             if s.kind in ("xgboost", "cn0_threshold")]
    seq = crosseval.run_jobs(specs, tables, Parallel(backend="sequential"))
    before = live_descendants()
    on_dask = crosseval.run_jobs(specs, tables, Parallel(backend="dask", n_jobs=2))
    _same_job_results(seq, on_dask)
    # the executor's own LocalCluster is closed with the fan-out
    assert not wait_gone(live_descendants() - before)


# Against the sequential backend: the process pool is held to it by test_crosseval.py and
# the interrupt tests, so a second pool of spawned workers here would only add start-up time.
def test_evaluate_stage_on_a_scheduler_address_matches_sequential(tmp_path, tables, address):
    local = crosseval.evaluate(context(_ce_config(tmp_path / "p", backend="sequential")),
                               tables=tables, out_dir=tmp_path / "p" / "out")
    remote = crosseval.evaluate(context(_ce_config(tmp_path / "d", backend="dask",
                                                   address=address)),
                                tables=tables, out_dir=tmp_path / "d" / "out")
    assert remote["backend"] == "dask" and local["backend"] == "sequential"
    for f in ("matrix.csv", "importance.csv"):
        assert (tmp_path / "p" / "out" / f).read_bytes() == (tmp_path / "d" / "out" / f
                                                             ).read_bytes(), f


#: the built-in open-sky drive cut to 80 s (the backends are compared, not the localizer)
SHORT_OPEN = """datasets:
  short_open:
    reader: synthetic
    description: a short generated open-sky drive
    constellations: [G, E, C]
    options: {preset: synthetic_open, settings: {duration_s: 80, rate_hz: 1, seed: 3}}
    sequences: {all: [0.0, 80.0]}
"""


def _compare_config(root, **parallel) -> ExperimentConfig:
    """Built in memory, never written to a file: the workers get the object itself."""
    return ExperimentConfig.model_validate({
        "experiment": "cmp", "datasets": ["short_open"], "workspace": str(root),
        "stages": {"localize": {"datasets": ["short_open"],
                                "variants": ["gaussian", "cauchy_95", "huber_90"],
                                "online": False, "odometry": True}},
        "parallel": parallel})


def test_compare_on_dask_matches_sequential(tmp_path, address):
    cat = tmp_path / "catalog.yaml"
    cat.write_text(SHORT_OPEN)
    local = localize.compare(context(_compare_config(tmp_path / "p", backend="sequential"),
                                     catalogs=[cat]))
    remote = localize.compare(context(_compare_config(tmp_path / "d", backend="dask",
                                                      address=address), catalogs=[cat]))
    a = pd.DataFrame(local["datasets"]["short_open"]["kernels"])
    b = pd.DataFrame(remote["datasets"]["short_open"]["kernels"])
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    assert local["best_mestimator_overall"] == remote["best_mestimator_overall"]
    for variant in ("gaussian", "cauchy_95", "huber_90"):
        folder = ("short_open", "localize", variant)
        ta = read_table(tmp_path.joinpath("p", "cmp", *folder, "trajectory.parquet"),
                        S.TRAJECTORY)
        tb = read_table(tmp_path.joinpath("d", "cmp", *folder, "trajectory.parquet"),
                        S.TRAJECTORY)
        assert set(ta["mode"]) == {"batch"}  # the in-memory setting reached the workers
        cols = ["time_gps_s", "x_m", "y_m", "z_m", "err2d_m", "status"]
        pd.testing.assert_frame_equal(ta[cols], tb[cols], check_exact=True)


def test_retrain_scores_and_decisions_on_dask_match_sequential(tmp_path, address):
    from gnss_outliers.models.base import build_model
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    tables = {"synthetic_dense": cn0_rule_table("synthetic_dense", 1000, 1),
              "synthetic_suburban": cn0_rule_table("synthetic_suburban", 1000, 2)}
    name = "retrain-dask-cn0_threshold"
    candidates = []
    for tag, flip in (("good", False), ("bad", True), ("better", False)):
        train = tables["synthetic_dense"].copy()
        if flip:  # a worse model: its rule points the wrong way
            train["is_nlos"] = ~train["is_nlos"]
        art = build_model("cn0_threshold", {"tune_threshold": False}).fit(train).save(
            tmp_path / tag)
        version = registry.register_artifact(name, str(art), run_id=None, uri=uri)
        candidates.append(Candidate(name, version, str(art), "synthetic_dense"))

    def round_on(parallel: dict):
        client = MlflowClient(tracking_uri=uri)
        for alias in ("champion", "challenger"):
            try:
                client.delete_registered_model_alias(name, alias)
            except Exception:  # noqa: BLE001 - the first round finds no alias to delete
                pass
        cfg = ExperimentConfig.model_validate({
            "experiment": "retrain_dask", "datasets": list(tables),
            "workspace": str(tmp_path / "artifacts"), "tracking": {"uri": uri},
            "promotion": {"min_improvement": 0.0},  # 'better' ties 'good': a tie promotes
            "parallel": parallel})
        decisions = promote_all(context(cfg), candidates, tables)
        return decisions, registry.get_alias_version(name, "champion", uri)

    seq, champ_seq = round_on({"backend": "sequential"})
    on_dask, champ_dask = round_on({"backend": "dask", "address": address})
    assert [d.action for d in seq] == ["first_champion", "refused", "promoted"]
    assert seq == on_dask and champ_seq == champ_dask == candidates[2].version
