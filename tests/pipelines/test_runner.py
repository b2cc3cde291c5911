"""The stage runner: cached when inputs are unchanged, recomputed when anything is off."""

import json

import numpy as np
import pandas as pd
import pytest

from gnss_outliers.features.errors import SchemaError
from gnss_outliers.features.schemas import GROUND_TRUTH
from gnss_outliers.pipelines.runner import StageOutput, load_output, run_stage


def _gt(n=5):
    t = np.arange(n, dtype=float)
    return pd.DataFrame({"time_gps_s": t, "x_m": t, "y_m": t * 2, "z_m": t * 3})


def test_cached_then_recomputed_on_key_change(tmp_path):
    calls = []

    def compute():
        calls.append(1)
        return StageOutput({"gt": (_gt(), GROUND_TRUTH)}, {"n": 5}, {"note.txt": b"hi"})

    r1 = run_stage("s", tmp_path, {"a": 1}, compute)
    r2 = run_stage("s", tmp_path, {"a": 1}, compute)
    assert not r1.skipped and r2.skipped and len(calls) == 1
    assert r2.summary["n"] == 5
    r3 = run_stage("s", tmp_path, {"a": 2}, compute)
    assert not r3.skipped and len(calls) == 2
    pd.testing.assert_frame_equal(r3.table("gt", GROUND_TRUTH), _gt())


def test_tampered_output_is_recomputed_and_refused(tmp_path):
    compute = lambda: StageOutput({"gt": (_gt(), GROUND_TRUTH)}, {})
    r1 = run_stage("s", tmp_path, {"a": 1}, compute)
    (tmp_path / "gt.parquet").write_bytes(b"garbage")
    with pytest.raises(SchemaError, match="checksum"):
        load_output(tmp_path, "gt", GROUND_TRUTH, r1.manifest)
    r2 = run_stage("s", tmp_path, {"a": 1}, compute)
    assert not r2.skipped
    assert len(r2.table("gt", GROUND_TRUTH)) == 5


def test_failed_stage_leaves_no_manifest(tmp_path):
    run_stage("s", tmp_path, {"a": 1}, lambda: StageOutput({"gt": (_gt(), GROUND_TRUTH)}, {}))

    def boom():
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError):
        run_stage("s", tmp_path, {"a": 2}, boom)
    assert not (tmp_path / "manifest.json").exists()
    with pytest.raises(SchemaError, match="did not finish"):
        load_output(tmp_path, "gt", GROUND_TRUTH)


def test_manifest_records_inputs_and_checksums(tmp_path):
    r = run_stage("s", tmp_path, {"input_hash": "abc"},
                  lambda: StageOutput({"gt": (_gt(), GROUND_TRUTH)}, {"x": 1}))
    m = json.loads((tmp_path / "manifest.json").read_text())
    assert m["inputs"]["input_hash"] == "abc"
    assert set(m["outputs"]) == {"gt.parquet", "summary.json"}
    assert r.manifest == m


def test_every_output_is_flushed_and_the_folder_once_after_the_manifest(tmp_path, monkeypatch):
    import os

    from gnss_outliers.features import tables
    from gnss_outliers.features.tables import sha256_file

    events = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(tables, "_fsync_dir", lambda folder: events.append(("dir", folder)))
    monkeypatch.setattr(os, "fsync", lambda fd: (events.append(("file", fd)), real_fsync(fd)))
    monkeypatch.setattr(os, "replace", lambda a, b: (events.append(("rename", b)),
                                                     real_replace(a, b)))
    compute = lambda: StageOutput({"gt": (_gt(), GROUND_TRUTH)}, {"n": 5},
                                  {"note.txt": b"hi"})
    r = run_stage("s", tmp_path, {"a": 1}, compute)
    kinds = [e[0] for e in events]
    # gt.parquet, note.txt, summary.json, manifest.json: each flushed before its rename,
    # the folder once, after the last rename (the manifest's)
    assert kinds == ["file", "rename"] * 4 + ["dir"] and events[-1][1] == tmp_path
    assert [str(e[1].name) for e in events if e[0] == "rename"][-1] == "manifest.json"
    for rel, digest in r.manifest["outputs"].items():
        assert sha256_file(tmp_path / rel) == digest
