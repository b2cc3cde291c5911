"""Crash safety of whole pipeline stages: the command line is SIGKILLed inside a stage.

``features`` of a 200-s generated dense drive (ingest -> reference -> features) is killed once inside
each stage, at a seeded random delay after the stage began; after every kill each stage folder
either has no manifest (and is refused) or a manifest whose checksums all hold. A final rerun
completes, reuses the finished stages and gives the same tables as an uninterrupted run in
another folder. ``train --model xgboost`` is killed while fitting and again once the model
artifact exists (during export, MLflow logging or registration); a half-written artifact is
refused, and the rerun gives the same model files and predictions.

Figures of the two tiers differ by design: the Parquet bytes of ingest tables are identical
to the clean run's; later stages' tables are equal in content and provenance except the
cache key, which hashes the upstream ``summary.json`` and thereby its wall time.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from gnss_outliers.features import schemas as S
from gnss_outliers.features.errors import SchemaError
from gnss_outliers.features.tables import read_table, sha256_file

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(sys.platform == "win32", reason="needs POSIX signals")]

DATASET = "kill_dense"
#: the built-in dense drive cut to 200 s (every stage still takes long enough to be killed in)
CATALOG = f"""datasets:
  {DATASET}:
    reader: synthetic
    description: a short generated dense drive
    constellations: [G, E, C]
    options: {{preset: synthetic_dense, settings: {{duration_s: 200, rate_hz: 1, seed: 7}}}}
    sequences: {{all: [0.0, 200.0]}}
"""
EXPERIMENT = "killtest"
SEED = 20240611
STAGE_TABLES = {"ingest": {"observations": S.OBSERVATIONS, "ground_truth": S.GROUND_TRUTH,
                           "odometry": S.ODOMETRY, "wls": S.WLS},
                "reference": {"reference": S.REFERENCE, "labels": S.LABELS},
                "features": {"features": S.FEATURES}}
# few trees: the test is about crash safety, not model quality
XGB_PARAMS = {"n_estimators": 40, "max_depth": 4}


def _config(root: Path) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    (root / "catalog.yaml").write_text(CATALOG)
    cfg = root / "config.yaml"
    cfg.write_text(json.dumps({   # JSON is YAML
        "experiment": EXPERIMENT, "datasets": [DATASET], "workspace": str(root / "art"),
        "seed": 0, "stages": {"train": {"params": {"xgboost": XGB_PARAMS}}}}))
    return cfg


def _tree(root: Path) -> Path:
    return root / "art" / EXPERIMENT / DATASET


def _cmd(root: Path, *args) -> list[str]:
    return [sys.executable, "-m", "gnss_outliers.pipelines.cli", *args, "--dataset", DATASET,
            "--catalog", str(root / "catalog.yaml"),
            "--config", str(root / "config.yaml")]


def _env() -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_")}
    env.update(OMP_NUM_THREADS="1", PYTHONHASHSEED="0")
    return env


def _spawn(root: Path, *args) -> subprocess.Popen:
    return subprocess.Popen(_cmd(root, *args), cwd=root, env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _run(root: Path, *args) -> dict:
    p = subprocess.run(_cmd(root, *args), cwd=root, env=_env(), capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout)


def _kill_when(proc: subprocess.Popen, cond, delay_s: float, what: str,
               timeout_s: float = 240.0) -> None:
    """SIGKILL ``proc`` ``delay_s`` after ``cond()`` first holds; fail if it exits before."""
    t0 = time.monotonic()
    while not cond():
        if proc.poll() is not None:
            pytest.fail(f"{what}: the command finished before the kill point "
                        f"(rc {proc.returncode}): {proc.stderr.read()[-2000:]}")
        if time.monotonic() - t0 > timeout_s:
            proc.kill()
            pytest.fail(f"{what}: kill point never reached")
        time.sleep(0.002)
    time.sleep(delay_s)
    if proc.poll() is not None:
        pytest.fail(f"{what}: the command finished within the {delay_s:.3f} s kill delay")
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGKILL


def _in_progress(stage_dir: Path):
    return lambda: stage_dir.is_dir() and not (stage_dir / "manifest.json").exists()


def _check_stage_folders(tree: Path) -> dict[str, bool]:
    """Every stage folder under ``tree``: a manifest whose checksums hold, or no manifest and
    its tables refused. Returns folder -> finished."""
    from gnss_outliers.pipelines.runner import load_output

    state = {}
    for rel in (*STAGE_TABLES, "train/xgboost"):
        mpath = tree / rel
        if not mpath.is_dir():
            continue
        man = mpath / "manifest.json"
        if man.exists():
            outputs = json.loads(man.read_text())["outputs"]
            for f, digest in outputs.items():
                assert sha256_file(mpath / f) == digest, f"{rel}/{f}: checksum fails"
            state[rel] = True
        else:
            for p in mpath.glob("*.parquet"):
                with pytest.raises(SchemaError, match="did not finish"):
                    load_output(mpath, p.stem, S.LABELS)
            state[rel] = False
    return state


def _same_tables(clean: Path, work: Path, stages=STAGE_TABLES) -> None:
    for stage, tables in stages.items():
        for name, schema in tables.items():
            a = read_table(clean / stage / f"{name}.parquet", schema)
            b = read_table(work / stage / f"{name}.parquet", schema)
            pd.testing.assert_frame_equal(a, b, check_exact=True, obj=f"{stage}/{name}")
            pa_, pb = (json.loads(pq.read_schema(d / stage / f"{name}.parquet")
                                  .metadata[b"gnss_outliers"]) for d in (clean, work))
            # the cache key (config_hash) of stages after ingest hashes the upstream summary,
            # which holds its wall time; everything else in the provenance must agree
            pa_.pop("config_hash"), pb.pop("config_hash")
            assert pa_ == pb, f"{stage}/{name}: provenance differs"
    for name in STAGE_TABLES["ingest"]:
        f = f"ingest/{name}.parquet"
        assert sha256_file(clean / f) == sha256_file(work / f), f"{f}: bytes differ"


def _no_temporaries(tree: Path) -> None:
    left = [p.relative_to(tree).as_posix() for p in tree.rglob(".*.tmp-*")]
    assert not left, f"temporary files left behind: {left}"


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory) -> Path:
    """An uninterrupted ``features`` run; returns its artifact root."""
    root = tmp_path_factory.mktemp("clean")
    _config(root)
    out = _run(root, "features")
    assert out["stage"] == "features" and not out["cached"]
    return root


def test_sigkill_inside_each_pipeline_stage(clean_run, tmp_path):
    rng = np.random.default_rng(SEED)
    root = tmp_path / "work"
    _config(root)
    tree = _tree(root)
    # kill at a random point of the first half of each stage's computation, scaled by how
    # long that stage took in the uninterrupted run (stage speeds change with the code)
    for stage in STAGE_TABLES:
        wall = json.loads((_tree(clean_run) / stage / "summary.json").read_text())["stage_wall_s"]
        p = _spawn(root, "features")
        _kill_when(p, _in_progress(tree / stage), float(rng.uniform(0.0, 0.5 * wall)),
                   f"kill in {stage}")
        state = _check_stage_folders(tree)
        assert stage in state, f"no {stage} folder after the kill"
        upstream = list(STAGE_TABLES)[:list(STAGE_TABLES).index(stage)]
        assert all(state[u] for u in upstream), f"finished upstream stages lost: {state}"

    out = _run(root, "features")
    assert out["stage"] == "features"
    state = _check_stage_folders(tree)
    assert state == {s: True for s in STAGE_TABLES}, state
    _no_temporaries(tree)
    _same_tables(_tree(clean_run), tree)
    # a second rerun finds everything finished and recomputes nothing
    again = _run(root, "features")
    assert again["cached"] and again["stage_wall_s"] == out["stage_wall_s"]


def _train_dir(root: Path) -> Path:
    return _tree(root) / "train" / "xgboost"


def _predictions(root: Path) -> pd.DataFrame:
    # model_id names the registry version, which counts registrations made by killed runs
    return read_table(_train_dir(root) / "predictions.parquet", S.PREDICTIONS).drop(
        columns="model_id")


def _model_files(root: Path) -> dict:
    from gnss_outliers.features.artifact import open_artifact
    manifest = open_artifact(_train_dir(root) / "model").manifest
    return manifest["files"]


def _with_features(clean_run: Path, root: Path) -> Path:
    _config(root)
    shutil.copytree(_tree(clean_run), _tree(root))   # the finished feature stages
    return root


@pytest.fixture(scope="module")
def clean_train(clean_run, tmp_path_factory) -> Path:
    """An uninterrupted ``train --model xgboost`` run on the clean features."""
    root = _with_features(clean_run, tmp_path_factory.mktemp("clean_train"))
    _run(root, "train", "--model", "xgboost")
    return root


def test_sigkill_during_training_and_export(clean_run, clean_train, tmp_path):
    from gnss_outliers.estimation.predictor import ArtifactPredictor
    from gnss_outliers.features.errors import ArtifactError

    rng = np.random.default_rng(SEED + 1)
    clean = clean_train
    work = _with_features(clean_run, tmp_path / "work")
    tdir = _train_dir(work)

    # 1. inside the fit (the stage folder exists, no model yet)
    p = _spawn(work, "train", "--model", "xgboost")
    _kill_when(p, lambda: _in_progress(tdir)() and not (tdir / "model").exists(),
               float(rng.uniform(0.0, 0.5)), "kill while fitting")
    assert not (tdir / "manifest.json").exists()

    # 2. as soon as the artifact is being written or is in place, before the stage finishes:
    #    export, MLflow artifact logging and registration come after
    p = _spawn(work, "train", "--model", "xgboost")
    _kill_when(p, lambda: (any(tdir.glob(".model.tmp-*")) or (tdir / "model").exists())
               and not (tdir / "manifest.json").exists(), 0.0, "kill during export")
    assert not (tdir / "manifest.json").exists()
    for half in tdir.glob(".model.tmp-*"):
        # a half-written artifact folder is never read as valid: it is refused unless the
        # kill came after its last file (the manifest, written last) and before the rename
        try:
            ArtifactPredictor(half)
        except ArtifactError:
            continue
        listed = json.loads((half / "manifest.json").read_text())["files"]
        assert all((half / f).is_file() for f in listed), f"{half} loaded while incomplete"
    if (tdir / "model").exists():
        # the rename is the commit: what sits under the final name is complete
        ArtifactPredictor(tdir / "model")
    _check_stage_folders(_tree(work))

    out = _run(work, "train", "--model", "xgboost")
    assert not out["cached"]
    state = _check_stage_folders(_tree(work))
    assert state["train/xgboost"] and all(state.values()), state
    # no temporary folder of the killed exporter stays behind, and none is taken for the artifact
    left = list(_tree(work).rglob(".*.tmp-*"))
    assert not left, left
    assert _model_files(work) == _model_files(clean)
    pd.testing.assert_frame_equal(_predictions(clean), _predictions(work), check_exact=True)
    ArtifactPredictor(tdir / "model")


def test_export_clears_dead_writers_temporary_folder(clean_train, tmp_path):
    from gnss_outliers.models.base import load_model

    model = load_model(_train_dir(clean_train) / "model")
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    target = tmp_path / "model"
    stale = tmp_path / f".model.tmp-{dead.pid}-0badc0de"
    stale.mkdir()
    (stale / "model.onnx").write_bytes(b"half")
    model.save(target)
    assert (target / "manifest.json").is_file()
    assert not stale.exists(), "the dead exporter's temporary folder is still there"
