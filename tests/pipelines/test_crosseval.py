"""Cross-evaluation: matrix contents, determinism, backends, labels and the report."""

from __future__ import annotations


import numpy as np
import pandas as pd
import pytest
from feature_frames import context, two_dataset_tables

from gnss_outliers.features.feature_sets import DEFAULT_FEATURE_SET, feature_set
from gnss_outliers.features.splits import TimeSplit
from gnss_outliers.pipelines import crosseval, matrix_report
from gnss_outliers.pipelines.config import ExperimentConfig, Parallel
from gnss_outliers.pipelines.errors import ConfigError

SMALL = {"xgboost": {"n_estimators": 15, "max_depth": 3},
         "svm": {"n_components": 20, "max_iter": 5}}
SETS = ("synthetic_dense", "smartloc_berlin")


def _cfg(tmp_path, **parallel) -> ExperimentConfig:
    return ExperimentConfig.model_validate({
        "experiment": "ce", "datasets": list(SETS), "workspace": str(tmp_path / "a"),
        "tracking": {"uri": f"sqlite:///{tmp_path / 'a' / 'mlflow.db'}"},
        "parallel": {"backend": "sequential", "n_jobs": 2, **parallel},
        "stages": {"train": {"models": ["svm", "xgboost"], "params": SMALL},
                   "evaluate": {"train_sets": list(SETS), "test_sets": list(SETS),
                                "importance_repeats": 2, "importance_rows": 400,
                                "scatter_points": 200}}})


@pytest.fixture(scope="module")
def tables():
    return two_dataset_tables()


@pytest.fixture(scope="module")
def first_run(tmp_path_factory, tables):
    tmp = tmp_path_factory.mktemp("ce1")
    cfg = _cfg(tmp)
    return cfg, crosseval.evaluate(context(cfg), tables=tables, out_dir=tmp / "out")


def test_matrix_covers_models_sets_labels_and_classes(first_run, tables):
    cfg, s = first_run
    out = s["out_dir"]
    m = pd.read_csv(f"{out}/matrix.csv")
    models = {"svm", "xgboost", "cn0_threshold", "elevation_threshold"}
    assert set(m["model"]) == models and s["jobs"] == 8
    # label sources: every test set has label + threshold; synthetic truth on both frames;
    # the dataset's own labels only where nlos_given >= 0
    src = m.groupby("test_set")["label_source"].unique().map(set).to_dict()
    assert src["synthetic_dense"] == {"label", "threshold", "synthetic_truth"}
    assert src["smartloc_berlin"] == {"label", "threshold", "synthetic_truth", "dataset",
                                      "threshold_given_rows"}
    # train dense: dense ID (3 sources) + berlin OOD (5); train berlin: its test block lies
    # after the labelled excerpt (3) + dense OOD (3); two classes each
    assert len(m) == len(models) * ((3 + 5) + (3 + 3)) * 2
    assert set(m["class"]) == {"LOS", "NLOS"}
    kind = m.set_index(["train_set", "test_set"])["test_kind"]
    assert (kind.loc[("synthetic_dense", "synthetic_dense")] == "ID").all()
    assert (kind.loc[("synthetic_dense", "smartloc_berlin")] == "OOD").all()
    for col in ("precision", "recall", "f1", "accuracy"):
        assert m[col].between(0, 1).all()
    # supports of the two classes add up to the rows scored; OOD scores the whole table
    sup = m.groupby(["model", "train_set", "test_set", "label_source"])
    assert (sup["support"].sum() == sup["n_rows"].first()).all()
    ood = m[(m["test_kind"] == "OOD") & (m["label_source"] == "label")]
    assert (ood["n_rows"] == ood["test_set"].map({k: len(v) for k, v in tables.items()})).all()
    nd = m[m["label_source"] == "dataset"]
    assert (nd["n_rows"] <= (tables["smartloc_berlin"]["nlos_given"] >= 0).sum()).all()
    # error-binned RMSE columns, including the large negative errors
    assert {"rmse_m", "mae_m", "rmse_bin_-inf_-30", "n_bin_-inf_-30"} <= set(m.columns)


def test_importance_report_figures_and_mlflow(first_run):
    from mlflow.tracking import MlflowClient

    cfg, s = first_run
    out = s["out_dir"]
    imp = pd.read_csv(f"{out}/importance.csv")
    assert set(imp["model"]) == {"svm", "xgboost"}  # baselines read one feature only
    assert set(imp["test_kind"]) == {"ID", "OOD"}
    n_features = len(feature_set(DEFAULT_FEATURE_SET).columns)
    assert imp.groupby(["model", "train_set", "test_set"]).size().eq(n_features).all()
    report = open(f"{out}/report.md").read()
    for fig in ("nlos_f1_heatmap.png", "confusion_synthetic_dense.png",
                "error_scatter_svm.png", "importance_xgboost.png"):
        assert f"figures/{fig}" in report
        with open(f"{out}/figures/{fig}", "rb") as f:
            assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    assert "normalised per receiver" in report or "Nothing is normalised per receiver" in report
    assert "threshold vs dataset" in report
    client = MlflowClient(tracking_uri=cfg.tracking.uri)
    run = client.get_run(s["mlflow"]["run_id"])
    arts = {a.path for a in client.list_artifacts(run.info.run_id, "evaluate")}
    assert {"evaluate/matrix.csv", "evaluate/report.md", "evaluate/figures"} <= arts
    key = "svm_at_synthetic_dense.nlos_f1_id"  # MLflow metric names allow no "@"
    assert run.data.metrics[key] == pytest.approx(s["headline"]["svm@synthetic_dense"][
        "nlos_f1_id"])


def test_same_seed_same_numbers_and_backends_agree(first_run, tables, tmp_path):
    cfg, s = first_run
    again = crosseval.evaluate(context(_cfg(tmp_path, backend="threads")), tables=tables,
                               out_dir=tmp_path / "again")
    for f in ("matrix.csv", "importance.csv"):
        with open(f"{s['out_dir']}/{f}", "rb") as a, open(f"{again['out_dir']}/{f}", "rb") as b:
            assert a.read() == b.read(), f
    # the process pool (spawned workers) gives the same job results
    specs = [sp for sp in crosseval.job_specs(context(cfg), TimeSplit.from_frames(tables.values()))
             if sp.kind in ("xgboost", "cn0_threshold")]
    seq = crosseval.run_jobs(specs, tables, Parallel(backend="sequential"))
    proc = crosseval.run_jobs(specs, tables, Parallel(backend="processes", n_jobs=2))
    for a, b in zip(seq, proc):
        assert (a["kind"], a["train_set"]) == (b["kind"], b["train_set"])
        pd.testing.assert_frame_equal(pd.DataFrame(a["rows"]), pd.DataFrame(b["rows"]))
        pd.testing.assert_frame_equal(a["importance"], b["importance"])


def test_label_sets_and_disagreement_by_hand():
    df = pd.DataFrame({"is_nlos": [True, False, True, False],
                       "pr_error_m": [20.0, -30.0, 5.0, 1.0],
                       "true_nlos": [True, True, False, False],
                       "nlos_given": np.array([1, -1, 0, 0], np.int8)})
    sets = crosseval.label_sets(df, threshold_m=10.0)
    assert sets["threshold"][1].tolist() == [True, True, False, False]
    assert sets["dataset"][0].tolist() == [True, False, True, True]
    assert sets["dataset"][1][sets["dataset"][0]].tolist() == [True, False, False]
    assert sets["threshold_given_rows"][0].tolist() == [True, False, True, True]
    ag = crosseval.label_disagreement({"d": df}, {"d": 10.0})["d"]
    # threshold [T, T, F, F] vs truth [T, T, F, F]: full agreement
    assert ag["threshold_vs_synthetic_truth"]["agreement"] == 1.0
    # on the three rows with a given label: threshold [T, F, F] vs given [T, F, F]
    assert ag["threshold_vs_dataset"]["n"] == 3 and ag["threshold_vs_dataset"]["tp"] == 1


def test_findings_read_the_numbers():
    rows = []
    for model, tk, ts, f1 in (("xgboost", "ID", "a", 0.8), ("xgboost", "OOD", "b", 0.4),
                              ("cn0_threshold", "ID", "a", 0.6), ("cn0_threshold", "OOD", "b",
                                                                    0.5)):
        rows.append({"model": model, "train_set": "a", "test_set": ts, "test_kind": tk,
                     "label_source": "label", "class": "NLOS", "f1": f1, "rmse_m": 5.0,
                     "rmse_bin_-inf_-30": 40.0, "n_bin_-inf_-30": 4})
    m = pd.DataFrame(rows)
    text = " ".join(matrix_report.findings(m, matrix_report.headline_numbers(m)))
    assert "0.80 in distribution and 0.40 out of distribution" in text
    assert "(C/N0 baseline: 0.60 and 0.50)" in text
    assert "beats the C/N0 rule of its train set in 1/1 ID and 0/1 OOD cells" in text
    assert "xgboost a→b 0.40 (ID 0.80)" in text
    assert "below -30 m 40.0 m; 5.0 m over all rows" in text
    assert "worst predicted are the errors below -30 m" in text


def test_subsample_keeps_whole_epochs(tables):
    df = tables["synthetic_dense"]
    sub = crosseval.subsample_epochs(df, 200)
    assert len(sub) <= 200 + 6 * 10
    counts = sub.groupby("time_gps_s").size()
    assert (counts == 6).all()  # every satellite of a chosen epoch is kept
    assert crosseval.subsample_epochs(df, 10 ** 6) is df


def test_config_errors(tmp_path, tables):
    cfg = ExperimentConfig.model_validate({"experiment": "x", "datasets": ["synthetic_dense"]})
    with pytest.raises(ConfigError, match="neither train_sets nor leave_one_out"):
        crosseval.evaluate(context(cfg), tables=tables)


def test_a_sibling_receiver_is_in_distribution_on_its_test_block(tables):
    # a second receiver on the car of synthetic_dense: the same epochs and satellites
    dense = tables["synthetic_dense"].assign(drive="car")
    sibling = dense.assign(dataset="urbannav_hk2021_tst_xiaomi",
                           cn0_dbhz=dense["cn0_dbhz"] - 5.0)
    both = {"synthetic_dense": dense, "urbannav_hk2021_tst_xiaomi": sibling,
            "smartloc_berlin": tables["smartloc_berlin"]}
    split = TimeSplit.from_frames(both.values())
    spec = crosseval.JobSpec(kind="xgboost", params={"n_estimators": 10}, split=split,
                             train_set=("synthetic_dense",),
                             test_sets=("urbannav_hk2021_tst_xiaomi", "smartloc_berlin"),
                             importance_repeats=1, importance_rows=200, scatter_points=100)
    rows = pd.DataFrame(crosseval.run_job(spec, both)["rows"])
    kind = rows.groupby("test_set")["test_kind"].first().to_dict()
    assert kind == {"synthetic_dense": "ID", "urbannav_hk2021_tst_xiaomi": "ID",
                    "smartloc_berlin": "OOD"}
    n = rows[rows["label_source"] == "label"].groupby("test_set")["n_rows"].first()
    assert n["urbannav_hk2021_tst_xiaomi"] == len(split.test_rows(sibling)) < len(sibling)
    assert n["smartloc_berlin"] == len(both["smartloc_berlin"])
