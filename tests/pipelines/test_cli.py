"""The command line as a user meets it: user catalogs, the workspace, datasets, pooled
training, predict, help texts, and faults that end in one line with exit code 2."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from gnss_outliers.features import schemas as S
from gnss_outliers.features.tables import read_table
from gnss_outliers.models.base import build_model
from gnss_outliers.pipelines import cli

from feature_frames import synthetic_features, two_drive_catalog

SHORT = two_drive_catalog("short", 120, (11, 12))
CONFIG = """experiment: clitest
datasets: [short_dense, short_suburban]
stages:
  train:
    models: [xgboost]
    params:
      xgboost: {n_estimators: 20, max_depth: 3}
parallel: {backend: sequential, n_jobs: 1}
"""


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    (root / "cat.yaml").write_text(SHORT)
    (root / "exp.yaml").write_text(CONFIG)
    return root


def _main(argv, capsys):
    rc = cli.main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _ok(argv, capsys):
    rc, out, err = _main(argv, capsys)
    assert rc == 0, err
    return json.loads(out)


def _common(root):
    return ["--catalog", str(root / "cat.yaml"), "--workspace", str(root / "ws"),
            "--config", str(root / "exp.yaml")]


def _bad(argv, capsys, *needles):
    rc, out, err = _main(argv, capsys)
    assert rc == cli.EXIT_BAD_INPUT == 2, (out, err)
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert len(lines) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def test_help_texts_have_examples_and_the_data_dir_fallback(capsys):
    with pytest.raises(SystemExit):
        cli.main(["features", "--help"])
    text = capsys.readouterr().out
    assert "example:" in text and "gnss-outliers features --dataset" in text
    assert "$GNSS_OUTLIERS_DATA" in text and "--catalog" in text and "--workspace" in text


def test_datasets_lists_the_merged_catalog(setup, capsys, tmp_path):
    rc, out, err = _main(["datasets", "--catalog", str(setup / "cat.yaml"),
                          "--data-dir", str(tmp_path)], capsys)
    assert rc == 0, err
    lines = {ln.split()[0]: ln for ln in out.splitlines()[1:]}
    assert "ready" in lines["short_dense"] and str(setup / "cat.yaml") in lines["short_dense"]
    assert "0/4" in lines["urbannav_hk_tst"]  # its four files are not under tmp_path
    rows = _ok(["datasets", "--json", "--catalog", str(setup / "cat.yaml")], capsys)
    assert {r["name"] for r in rows} >= {"short_dense", "short_suburban", "smartloc_berlin"}


@pytest.mark.slow  # two generated drives: reference, features, training, prediction (~10 s)
def test_pooled_train_then_predict_on_an_unseen_dataset(setup, capsys):
    s = _ok(["train", "--dataset", "short_dense,short_suburban", "--model", "xgboost", *_common(setup)],
            capsys)
    assert s["datasets"] == ["short_dense", "short_suburban"] and not s["cached"]
    assert s["mlflow"]["registered_model"] == "clitest-xgboost-short_dense+short_suburban"
    man = json.loads((setup / "ws" / "clitest" / "short_dense+short_suburban" / "train" / "xgboost" /
                      "model" / "manifest.json").read_text())
    assert man["training"]["datasets"] == ["short_dense", "short_suburban"]
    # every output lands in the workspace, the MLflow store included
    assert (setup / "ws" / "mlflow.db").is_file()
    assert not (setup / "artifacts").exists()

    out = setup / "pred"
    p = _ok(["predict", "--dataset", "short_suburban", "--model",
             "models:/clitest-xgboost-short_dense+short_suburban@champion", "--out", str(out),
             *_common(setup)], capsys)
    preds = read_table(out / "predictions.parquet", S.PREDICTIONS)
    assert {"time_gps_s", "sv_id", "p_nlos", "is_nlos_pred", "pr_error_pred_m"} <= set(preds)
    assert p["n_rows"] == len(preds) and 0 <= p["nlos_f1"] <= 1
    assert p["label_rules"] == {"synthetic_truth": len(preds)}
    assert np.isfinite(p["error_rmse_m"]) and (out / "manifest.json").is_file()
    assert ((preds["p_nlos"] >= p["decision_threshold"]) == preds["is_nlos_pred"]).all()


def test_a_typo_in_any_model_section_names_file_and_field(setup, capsys, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(CONFIG.replace("xgboost: {n_estimators: 20", "xgboost: {n_estimators: lots"))
    _bad(["train", "--dataset", "short_dense", "--model", "xgboost", "--catalog",
          str(setup / "cat.yaml"), "--workspace", str(tmp_path / "ws"), "--config", str(bad)],
         capsys, str(bad), "'stages.train.params.xgboost.n_estimators'", "lots")
    # a model this run does not train is checked too
    bad.write_text(CONFIG.replace("      xgboost: {", "      svm: {n_componentz: 3}\n"
                                                 "      xgboost: {"))
    _bad(["train", "--dataset", "short_dense", "--model", "xgboost", "--catalog",
          str(setup / "cat.yaml"), "--workspace", str(tmp_path / "ws"), "--config", str(bad)],
         capsys, str(bad), "'stages.train.params.svm.n_componentz'")


def test_unusable_out_is_one_line(setup, capsys, tmp_path):
    afile = tmp_path / "a_file"
    afile.write_text("x")
    _bad(["features", "--dataset", "short_dense", "--out", str(afile), *_common(setup)], capsys,
         str(afile), "not a folder")
    # a folder that cannot be created, whoever runs the test (root included): sysfs refuses
    _bad(["features", "--dataset", "short_dense", "--out", "/sys/gnss_outliers_out",
          *_common(setup)], capsys, "/sys/gnss_outliers_out", "cannot create")


def test_predictions_that_are_no_parquet_and_a_tampered_artifact(setup, capsys, tmp_path):
    junk = tmp_path / "preds.parquet"
    junk.write_text("time,sv\n1,G01\n")
    _bad(["localize", "--dataset", "short_dense", "--variant", "gaussian", "--predictions",
          str(junk), *_common(setup)], capsys, str(junk), "not a readable Parquet table")
    _bad(["localize", "--dataset", "short_dense", "--variant", "gaussian", "--predictions",
          str(tmp_path / "absent.parquet"), *_common(setup)], capsys, "absent.parquet")

    feats = synthetic_features("short_dense", n_epochs=60, n_sats=6, seed=2)
    art = build_model("cn0_threshold").fit(feats).save(tmp_path / "art")
    onnx = art / "model.onnx"
    onnx.write_bytes(onnx.read_bytes()[:-1] + b"\0")
    _bad(["localize", "--dataset", "short_dense", "--variant", "gaussian", "--model", str(art),
          *_common(setup)], capsys, str(art), "model.onnx", "sha256")


def test_a_damaged_cached_table_is_logged_and_rebuilt(setup, capsys, caplog):
    import logging
    argv = ["ingest", "--dataset", "short_dense", *_common(setup)]
    first = _ok(argv, capsys)
    obs = setup / "ws" / "clitest" / "short_dense" / "ingest" / "observations.parquet"
    assert obs.is_file()
    data = bytearray(obs.read_bytes())
    data[len(data) // 2] ^= 0xFF
    obs.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING, logger="gnss_outliers"):
        again = _ok(argv, capsys)
    assert not again["cached"] and again["sat_epochs"] == first["sat_epochs"]
    assert any("does not match its checksum" in r.getMessage() and "observations.parquet"
               in r.getMessage() for r in caplog.records)


def test_no_traceback_in_a_real_process(setup, tmp_path):
    """The same fault in a subprocess: stderr holds one line and no traceback."""
    afile = tmp_path / "f"
    afile.write_text("x")
    r = subprocess.run([sys.executable, "-m", "gnss_outliers.pipelines.cli", "features",
                        "--dataset", "short_dense", "--out", str(afile), *_common(setup)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().count("\n") == 0 and str(afile) in r.stderr


MYDRIVE = """datasets:
  mydrive:
    reader: rinex
    description: my own drive (the TST files under other names)
    files:
      obs: mine/drive.obs
      nav: [mine/gps.nav, mine/bds.nav]
      ground_truth: mine/truth.csv
    constellations: [G, C]
    time_span_gps_s: [1240490674.0, 1240492433.0]
"""


@pytest.mark.real_data
@pytest.mark.slow  # two reference solutions of TST (~15 s)
def test_a_users_own_rinex_drive_through_a_catalog(data_dir, tmp_path, capsys):
    tst = data_dir / "urbannav_hk_tst_20190428"
    mine = tmp_path / "D" / "mine"
    mine.mkdir(parents=True)
    for src, dst in (("COM3_190428_124409.obs", "drive.obs"), ("hksc1180.19n", "gps.nav"),
                     ("hksc1180.19b", "bds.nav"), ("groundTruth_TST.csv", "truth.csv")):
        (mine / dst).write_bytes((tst / src).read_bytes())
    (tmp_path / "my.yaml").write_text(MYDRIVE)
    ws = ["--workspace", str(tmp_path / "ws")]
    own = _ok(["features", "--catalog", str(tmp_path / "my.yaml"), "--dataset", "mydrive",
               "--data-dir", str(tmp_path / "D"), "--out", str(tmp_path / "out"), *ws], capsys)
    ref = _ok(["features", "--dataset", "urbannav_hk_tst", "--data-dir", str(data_dir), *ws],
              capsys)
    a = read_table(tmp_path / "out" / "features.parquet", S.FEATURES)
    b = read_table(ref["out_dir"] + "/features.parquet", S.FEATURES)
    assert own["sat_epochs"] == ref["sat_epochs"] == len(a) == len(b) == 7386
    cols = ["time_gps_s", "sv_id", "el_deg", "cn0_dbhz", "residual_ls_m", "pr_error_m"]
    pd.testing.assert_frame_equal(a[cols].reset_index(drop=True), b[cols].reset_index(drop=True))


@pytest.mark.real_data
def test_navigation_of_another_day_names_both_spans_and_caches_nothing(data_dir, tmp_path,
                                                                         capsys):
    tst = data_dir / "urbannav_hk_tst_20190428"
    berlin = data_dir / "smartloc_berlin_potsdamer_platz" / "rinex"
    mine = tmp_path / "D"
    mine.mkdir()
    (mine / "drive.obs").write_bytes((tst / "COM3_190428_124409.obs").read_bytes())
    (mine / "other_day.nav").write_bytes((berlin / "brdc1580.16n").read_bytes())
    (tmp_path / "my.yaml").write_text(
        "datasets:\n  wrongnav:\n    reader: rinex\n    files: {obs: drive.obs, "
        "nav: [other_day.nav]}\n    constellations: [G]\n")
    argv = ["ingest", "--catalog", str(tmp_path / "my.yaml"), "--dataset", "wrongnav",
            "--data-dir", str(mine), "--workspace", str(tmp_path / "ws")]
    line = _bad(argv, capsys, "other_day.nav", "does not cover", "2016-06-06", "2019-04-28")
    assert "ephemerides" in line and "observations" in line
    assert not list((tmp_path / "ws").rglob("manifest.json"))  # nothing cached as a success
