"""The leaderboard: seen / unseen cells by drive, the rules beside each model, strict JSON, the
command line's bad input, the peers' scoring, and the HTML page in a real headless browser."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from gnss_outliers.features import model_ref
from gnss_outliers.features.errors import ArtifactError
from gnss_outliers.pipelines import cli, peers
from gnss_outliers.pipelines import leaderboard as L
from gnss_outliers.pipelines.context import make_context
from gnss_outliers.pipelines.training import train_model

from browser import Chromium, find_chromium
from required_tools import require_program

DRIVES = {"lb_dense": ("synthetic_dense", 21, "lb_drive_a"),
          # the same car as lb_dense: a sibling receiver, one drive
          "lb_dense_sibling": ("synthetic_dense", 22, "lb_drive_a"),
          "lb_suburban": ("synthetic_suburban", 23, None)}
CONFIG = """experiment: lbtest
datasets: [lb_dense, lb_dense_sibling, lb_suburban]
stages:
  train:
    models: [xgboost]
    params:
      xgboost: {n_estimators: 20, max_depth: 3}
parallel: {backend: sequential, n_jobs: 1}
"""


def _catalog(duration_s: int = 150) -> str:
    out = ["datasets:"]
    for name, (preset, seed, drive) in DRIVES.items():
        out += [f"  {name}:", "    reader: synthetic", f"    description: generated {preset}",
                "    constellations: [G, E, C]", f"    receiver: rx_{name.split('_')[1]}",
                *([f"    drive: {drive}"] if drive else []),
                f"    options: {{preset: {preset}, settings: {{duration_s: {duration_s}, "
                f"rate_hz: 1, seed: {seed}}}}}",
                f"    sequences: {{all: [0.0, {float(duration_s)}]}}"]
    return "\n".join(out) + "\n"


@pytest.fixture(scope="module")
def board(tmp_path_factory):
    """A model trained on one drive (registered in the workspace's MLflow store), and the
    whole board on three generated datasets: two receivers of that drive and another drive."""
    root = tmp_path_factory.mktemp("lb")
    (root / "cat.yaml").write_text(_catalog())
    (root / "exp.yaml").write_text(CONFIG)
    ctx = make_context(root / "exp.yaml", catalogs=[root / "cat.yaml"],
                       workspace=root / "ws")
    trained = train_model(ctx, ["lb_dense"], "xgboost")
    out = root / "board"
    # the board of this workspace's registry alone (the package's pretrained models aside)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(model_ref, "pretrained_root", lambda: root / "no_pretrained_here")
        summary = L.leaderboard(ctx, out, datasets=list(DRIVES), variants=["gaussian"],
                                rnx2rtkp="no-such-rnx2rtkp-here")
    data = json.loads((out / L.JSON_FILE).read_text())
    return {"root": root, "ctx": ctx, "artifact": Path(trained["artifact"]), "out": out,
            "summary": summary, "data": data}


# --------------------------------------------------------------------------- seen by drive

def _model(datasets=(), drives=()):
    return L.BoardModel("m", "given", "/nowhere", "xgboost", "invariant", 0.5,
                        tuple(datasets), tuple(drives))


DRIVE_OF = {"tst_ublox": "tst", "tst_xiaomi": "tst", "wp_ublox": "wp", "berlin": "berlin"}.get


def test_a_sibling_receiver_of_a_training_drive_is_seen():
    cells = L.seen_cells(_model(["tst_ublox"]), ["tst_ublox", "tst_xiaomi", "wp_ublox",
                                                 "berlin"], lambda n: DRIVE_OF(n, n))
    assert cells == {"tst_ublox": "seen", "tst_xiaomi": "seen", "wp_ublox": "scored",
                     "berlin": "scored"}


def test_drives_named_only_in_the_manifest_count_and_unknown_training_scores_nothing():
    # trained on a dataset this catalog lacks, whose drive the manifest names
    cells = L.seen_cells(_model(["their_own_name"], ["wp"]), ["wp_ublox", "berlin"],
                         lambda n: DRIVE_OF(n, n))
    assert cells == {"wp_ublox": "seen", "berlin": "scored"}
    assert set(L.seen_cells(_model(), ["wp_ublox"], lambda n: DRIVE_OF(n, n)).values()) \
        == {L.UNKNOWN}


def test_the_board_scores_only_unseen_cells(board):
    cells = pd.DataFrame(board["data"]["predictor_board"]["cells"])
    model = [m for m in board["data"]["models"]]
    assert len(model) == 1 and model[0]["source"] == "registered"
    assert model[0]["train_datasets"] == ["lb_dense"]
    mine = cells[cells["kind"] == "model"].set_index("dataset")
    assert mine.loc["lb_dense", "status"] == "seen"
    assert mine.loc["lb_dense_sibling", "status"] == "seen"      # same drive, other receiver
    assert mine.loc["lb_suburban", "status"] == "scored"
    assert mine.loc["lb_suburban", "n_rows"] > 100
    assert 0 <= mine.loc["lb_suburban", "f1"] <= 1
    assert np.isfinite(mine.loc["lb_suburban", "f1_adaptive"])
    assert mine.loc[["lb_dense", "lb_dense_sibling"], "f1"].isna().all()
    # the rules beside the model: fitted on its training data, on its unseen cells only
    beside = cells[cells["fit_on"] == f"as {model[0]['model']}"]
    assert set(beside["predictor"]) == set(L.RULES)
    assert set(beside["dataset"]) == {"lb_suburban"}
    # the rules fitted on other drives: every cell, never the cell's own drive
    other = cells[cells["fit_on"] == L.OTHER_DRIVES]
    assert len(other) == 2 * len(DRIVES) and (other["status"] == "scored").all()
    oracle = cells[cells["kind"] == "oracle"]
    assert len(oracle) == len(DRIVES) and oracle["f1"].between(0, 1).all()


def test_rules_on_other_drives_never_see_the_cells_drive(board, monkeypatch):
    ctx = board["ctx"]
    fitted = []
    real = L.fit_rule

    def spy(ctx_, kind, frames):
        fitted.append((kind, sorted({str(d) for f in frames for d in f["dataset"].unique()})))
        return real(ctx_, kind, frames)

    monkeypatch.setattr(L, "fit_rule", spy)
    L.predictor_board(ctx, [], list(DRIVES))
    # the elevation rule is fitted only per cell on the other drives (the oracle is C/N0 only):
    # the two receivers of drive a on lb_suburban alone, lb_suburban on both of them
    elev = sorted(tuple(ds) for kind, ds in fitted if kind == "cn0_elevation_threshold")
    assert elev == [("lb_dense", "lb_dense_sibling"), ("lb_suburban",), ("lb_suburban",)]
    # the oracle: each dataset on its own labels
    own = sorted(tuple(ds) for kind, ds in fitted if kind == "cn0_threshold" and len(ds) == 1
                 and ds != ["lb_suburban"])
    assert own == [("lb_dense",), ("lb_dense_sibling",)]


def test_the_summary_puts_the_oracle_on_the_same_cells(board):
    s = pd.DataFrame(board["data"]["predictor_board"]["summary"])
    oracle = pd.DataFrame(board["data"]["predictor_board"]["cells"])
    oracle = oracle[oracle["kind"] == "oracle"].set_index("dataset")["f1"]
    row = s[s["kind"] == "model"].iloc[0]
    assert row["cells_scored"] == 1 and row["cells_seen"] == 2
    assert row["oracle_f1_same_cells"] == pytest.approx(oracle["lb_suburban"])
    assert row["f1_minus_oracle"] == pytest.approx(row["f1"] - oracle["lb_suburban"])


# --------------------------------------------------------------------------- localizer board

def test_the_localizer_board_runs_variants_and_the_unseen_closed_loop(board):
    rows = pd.DataFrame(board["data"]["localizer_board"]["rows"])
    var = rows[rows["kind"] == "variant"]
    assert set(var["dataset"]) == set(DRIVES) and set(var["variant"]) == {"gaussian"}
    assert (var["err2d_mean_m"] > 0).all() and (var["ms_per_epoch"] > 0).all()
    loop = rows[rows["kind"] == "closed loop"].set_index("dataset")
    assert loop.loc["lb_suburban", "status"] == "scored"
    assert np.isfinite(loop.loc["lb_suburban", "err2d_mean_m"])
    assert set(loop.loc[["lb_dense", "lb_dense_sibling"], "status"]) == {"seen"}
    assert loop["variant"].str.contains(":inflate/gaussian").all()
    # the base was chosen on the model's own training drive, not on the test drive
    base = next(iter(board["data"]["closed_loop_bases"].values()))
    assert base["base"] == "gaussian" and "training drives" in base["chosen"]
    # its cost per epoch carries the model's online predictions
    assert 0 < loop.loc["lb_suburban", "predict_ms_per_epoch"] < loop.loc["lb_suburban",
                                                                          "ms_per_epoch"]
    # rows on different datasets compare through gaussian and the base on the same datasets
    summ = pd.DataFrame(board["data"]["localizer_board"]["summary"]).set_index("kind")
    g = var.set_index("dataset")["err2d_mean_m"]
    assert summ.loc["closed loop", "datasets"] == 1
    assert summ.loc["closed loop", "base_same_datasets_m"] == pytest.approx(g["lb_suburban"])
    assert summ.loc["closed loop", "gaussian_same_datasets_m"] == pytest.approx(
        g["lb_suburban"])
    assert summ.loc["variant", "gaussian_same_datasets_m"] == pytest.approx(g.mean())
    # an absent peer is skipped with a line saying so
    assert any("RTKLIB skipped" in n for n in board["data"]["notes"])
    assert any("libRSF skipped" in n for n in board["data"]["notes"]) or \
        peers.find_peers().librsf_run


# --------------------------------------------------------------------------- outputs

def _no_constants(name):
    raise ValueError(f"non-strict JSON constant {name}")


def test_outputs_are_strict_json_with_a_manifest_and_an_mlflow_run(board):
    out = board["out"]
    text = (out / L.JSON_FILE).read_text()
    data = json.loads(text, parse_constant=_no_constants)
    assert data["format"] == L.FORMAT and data["predictor_board"]["cells"]
    man = json.loads((out / "manifest.json").read_text())
    assert set(man["outputs"]) >= {L.JSON_FILE, L.MD_FILE, L.HTML_FILE}
    md = (out / L.MD_FILE).read_text()
    assert "| predictor |" in md and "seen" in md and "lb_suburban" in md
    import mlflow
    run = mlflow.MlflowClient(board["ctx"].tracking_uri()).get_run(
        board["summary"]["mlflow_run_id"])
    assert any(k.startswith("predictors.") for k in run.data.metrics)
    arts = {a.path for a in mlflow.MlflowClient(board["ctx"].tracking_uri()).list_artifacts(
        run.info.run_id, "leaderboard")}
    assert arts == {f"leaderboard/{f}" for f in (L.JSON_FILE, L.MD_FILE, L.HTML_FILE)}


def test_the_html_page_is_self_contained(board):
    page = (board["out"] / L.HTML_FILE).read_text()
    for needle in ("http://", "https://", "<link", "src="):
        assert needle not in page.replace('xmlns="http://www.w3.org/2000/svg"', ""), needle
    assert page.count("<svg") >= 2 and page.count("<table") >= 5


def test_pretrained_models_are_listed_from_package_data(board, tmp_path, monkeypatch):
    root = tmp_path / "pretrained"
    shutil.copytree(board["artifact"], root / "tiny")
    (root / "no_manifest").mkdir()
    monkeypatch.setattr(model_ref, "pretrained_root", lambda: root)
    assert L.pretrained_models() == ["pretrained:tiny"]
    assert L.resolve_reference(board["ctx"], "pretrained:tiny") == root / "tiny"
    with pytest.raises(ArtifactError, match="pretrained:nope.*available: tiny"):
        L.resolve_reference(board["ctx"], "pretrained:nope")
    models = L.board_models(board["ctx"])
    assert [m.source for m in models] == ["pretrained", "registered"]
    # the index beside the folders names the entry pretrained:default resolves to
    with pytest.raises(ArtifactError, match="pretrained:default"):
        L.resolve_reference(board["ctx"], "pretrained:default")
    (root / "index.json").write_text(json.dumps({"default": "tiny"}))
    assert L.resolve_reference(board["ctx"], "pretrained:default") == root / "tiny"
    assert L.board_models(board["ctx"])[0].source == "pretrained (pretrained:default)"
    assert models[0].label == "pretrained:tiny" and models[0].train_datasets == ("lb_dense",)
    monkeypatch.setattr(model_ref, "pretrained_root", lambda: tmp_path / "absent")
    assert L.pretrained_models() == []


# --------------------------------------------------------------------------- command line

def _bad(argv, capsys, *needles):
    rc = cli.main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert len(lines) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in lines[0], lines[0]


@pytest.mark.parametrize("extra, needles", [
    (["--datasets", "no_such_dataset"], ("no_such_dataset",)),
    (["--datasets", "lb_dense", "--variants", "gaussian,nope"], ("nope",)),
    (["--datasets", "lb_dense", "--boards", "predictor,podium"], ("podium",)),
    (["--datasets", "lb_dense", "--models", "pretrained:nope"], ("pretrained:nope",)),
    (["--datasets", "lb_dense", "--models", "/no/such/artifact"], ("/no/such/artifact",)),
    (["--datasets", ","], ("--datasets",)),
])
def test_bad_input_ends_in_one_line_and_exit_2(board, capsys, tmp_path, extra, needles):
    root = board["root"]
    _bad(["leaderboard", "--catalog", str(root / "cat.yaml"), "--config",
          str(root / "exp.yaml"), "--workspace", str(root / "ws"), "--out",
          str(tmp_path / "o"), "--no-mlflow", *extra], capsys, *needles)
    assert not (tmp_path / "o" / L.JSON_FILE).exists()


def test_out_must_be_a_folder_in_a_real_process(board, tmp_path):
    afile = tmp_path / "f"
    afile.write_text("x")
    root = board["root"]
    r = subprocess.run([sys.executable, "-m", "gnss_outliers.pipelines.cli", "leaderboard",
                        "--catalog", str(root / "cat.yaml"), "--workspace", str(root / "ws"),
                        "--out", str(afile)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().count("\n") == 0 and str(afile) in r.stderr


def test_the_command_writes_the_three_files(board, capsys, tmp_path):
    root = board["root"]
    rc = cli.main(["leaderboard", "--catalog", str(root / "cat.yaml"), "--config",
                   str(root / "exp.yaml"), "--workspace", str(root / "ws"), "--datasets",
                   "lb_suburban,lb_dense", "--boards", "predictor", "--models",
                   str(board["artifact"]), "--no-mlflow", "--out", str(tmp_path / "o")])
    out = capsys.readouterr().out
    assert rc == 0
    s = json.loads(out)
    assert sorted(s["files"]) == sorted([L.HTML_FILE, L.JSON_FILE, L.MD_FILE])
    data = json.loads((tmp_path / "o" / L.JSON_FILE).read_text())
    assert data["models"][0]["source"] == "given"
    assert data["localizer_board"]["rows"] == []


# --------------------------------------------------------------------------- peers

def test_a_peer_is_scored_by_our_own_error_code():
    t = 1.3e9 + np.arange(10.0)
    truth = pd.DataFrame({"time_gps_s": t, "x_m": -2.4e6 + 0 * t, "y_m": 5.4e6 + 0 * t,
                          "z_m": 2.4e6 + 0 * t})
    # solved at 8 of the 10 truth epochs, 3 m off to the east-ish at every one
    sol = truth.iloc[:8].assign(x_m=lambda d: d["x_m"] + 3.0)
    s = peers.score_peer(sol, t, truth)
    assert s["availability"] == pytest.approx(0.8) and s["scored_epochs"] == 8
    assert 2.0 < s["err2d_mean_m"] <= 3.0 and s["err2d_p95_m"] == pytest.approx(
        s["err2d_mean_m"])


def test_the_peers_location_comes_from_options_or_the_environment(tmp_path, monkeypatch):
    kit = tmp_path / "kit"
    (kit / "librsf").mkdir(parents=True)
    run = kit / "librsf" / "run"
    run.write_text("#!/bin/sh\nexit 0\n")
    run.chmod(0o755)
    monkeypatch.delenv(peers.PEERS_ENV, raising=False)
    assert peers.find_peers(None, "no-such-rnx").librsf_run is None
    assert peers.find_peers(kit, "no-such-rnx").librsf_run == str(run)
    monkeypatch.setenv(peers.PEERS_ENV, str(kit))
    k = peers.find_peers(None, "no-such-rnx")
    assert k.librsf_run == str(run) and k.rnx2rtkp is None
    assert any("no-such-rnx" in n for n in k.notes)


@pytest.mark.real_data
def test_rtklib_on_the_tst_rinex_drive(data_dir, tmp_path):
    require_program(shutil.which("rnx2rtkp"), "rnx2rtkp not on the PATH (apt-get install rtklib)")
    ctx = make_context("default", data_dir=data_dir, workspace=tmp_path / "ws")
    kit = peers.find_peers(None, None)
    assert ("rtklib", "urbannav_hk_tst") in peers.peer_jobs(ctx, ["urbannav_hk_tst"], kit)
    r = peers.run_peer(ctx, "rtklib", "urbannav_hk_tst", kit)
    assert r["status"] == "ok", r
    # RTKLIB 2.4.3's defaults solve about 44 % of the 485 truth epochs at about 8 m
    assert 480 <= r["truth_epochs"] <= 485 and 0.2 < r["availability"] < 0.8
    assert 3.0 < r["err2d_mean_m"] < 20.0


# --------------------------------------------------------------------------- a real browser

def test_the_page_in_a_headless_browser_sorts_on_a_header_click(board, tmp_path):
    exe = require_program(find_chromium(), "chromium is not installed (apt-get install -y chromium)")
    page = board["out"] / L.HTML_FILE
    with Chromium(exe, tmp_path / "profile") as browser:
        browser.open(page.as_uri())
        tables = browser.eval("Array.from(document.querySelectorAll('table.board')).map("
                              "t => [t.id, t.tBodies[0].rows.length])")
        ids = dict(tables)
        assert ids["predictor-cells"] > 5 and ids["localizer-rows"] >= 4
        figs = browser.eval("Array.from(document.querySelectorAll('figure svg')).map("
                            "s => [s.querySelectorAll('rect.bar').length, "
                            "s.getBoundingClientRect().width])")
        assert len(figs) == 2 and all(n >= 1 and w > 100 for n, w in figs)
        col = "Array.from(document.querySelectorAll('#predictor-cells thead th')).findIndex(" \
              "h => h.textContent.trim() === 'NLOS F1')"
        idx = browser.eval(col)
        values = ("Array.from(document.querySelectorAll('#predictor-cells tbody tr')).map("
                  f"r => r.cells[{idx}].textContent.trim())")
        before = browser.eval(values)
        browser.click(f"#predictor-cells thead th:nth-child({idx + 1})")
        after = browser.eval(values)
        nums = [float(v) for v in after if _is_number(v)]
        assert sorted(before) == sorted(after) and nums == sorted(nums) and len(nums) >= 3
        # the cells not scored ("seen") sort after the numbers
        assert all(not _is_number(v) for v in after[len(nums):])
        browser.click(f"#predictor-cells thead th:nth-child({idx + 1})")
        again = [float(v) for v in browser.eval(values) if _is_number(v)]
        assert again == sorted(nums, reverse=True)
        assert browser.eval(f"document.querySelectorAll('#predictor-cells thead th')[{idx}]"
                            ".getAttribute('aria-sort')") == "descending"


def _is_number(v: str) -> bool:
    try:
        float(v)
        return True
    except ValueError:
        return False


def test_a_failing_localizer_run_is_a_row_not_the_end_of_the_board(board, monkeypatch):
    from gnss_outliers.pipelines import localize

    def boom(dctx, job):
        raise RuntimeError("IndeterminantSystemException near variable x12")

    monkeypatch.setattr(localize, "localize", boom)
    got = L.run_localize(board["ctx"], [localize.LocalizeJob("lb_suburban", "cauchy_95")],
                         "test")
    assert got[0]["failed"].startswith("RuntimeError: IndeterminantSystemException")
    summary = L.localizer_summary(pd.DataFrame([{
        "dataset": "lb_suburban", "variant": "cauchy_95", "kind": "variant",
        "status": L.FAILED, "err2d_mean_m": None, "err2d_p95_m": None, "availability": None,
        "ms_per_epoch": None}]))
    assert summary.empty   # a failed run is no figure


def test_a_pretrained_model_that_saw_every_drive_shows_its_protocol_cells(board):
    """Seen everywhere, a pretrained model's board row is its card's cell folds: the same
    configuration trained without the dataset's receiver and drive."""
    cells = {"lb_suburban": {"nlos_f1": 0.61, "nlos_f1_adaptive": 0.63, "pr_auc": 0.7,
                             "ece": 0.05, "seeds": 3, "train_datasets": "lb_dense"}}
    m = L.BoardModel("pretrained:tiny", "pretrained", str(board["artifact"]), "xgboost",
                     "invariant", 0.5, tuple(DRIVES), (), cells)
    table, _ = L.predictor_board(board["ctx"], [m], list(DRIVES))
    mine = table[table["predictor"] == "pretrained:tiny"]
    assert set(mine["status"]) == {L.SEEN}
    proto = table[table["predictor"] == f"pretrained:tiny {L.PROTOCOL_SUFFIX}"]
    assert list(proto["dataset"]) == ["lb_suburban"] and list(proto["status"]) == [L.SCORED]
    assert proto["f1"].iloc[0] == 0.61 and proto["fit_on"].iloc[0] == L.PROTOCOL_FIT
    summary = L.predictor_summary(table).set_index("predictor")
    assert summary.loc[f"pretrained:tiny {L.PROTOCOL_SUFFIX}", "cells_scored"] == 1
