"""Parquet tables: atomic writes, provenance, schema errors, partitioned datasets."""

from __future__ import annotations

import json
import os

import numpy as np
import pandas as pd
import pytest

from gnss_outliers.features.errors import SchemaError
from gnss_outliers.features.schemas import GROUND_TRUTH, LABELS, WLS
from gnss_outliers.features.tables import (MANIFEST_NAME, PartitionedWriter, atomic_write_bytes,
                                           atomic_write_json, read_manifest, read_metadata,
                                           read_partitioned, read_table, sha256_file,
                                           write_partitioned, write_table)


def _labels(n=10, seed=0):
    rng = np.random.default_rng(seed)
    return pd.DataFrame({"time_gps_s": 100.0 + np.arange(n) // 2,
                         "sv_id": ["G01", "C02"] * (n // 2),
                         "pr_error_m": rng.normal(0, 10, n),
                         "is_nlos": rng.random(n) > 0.5,
                         "label_rule": ["threshold_10m"] * n})


def test_roundtrip_with_provenance(tmp_path):
    df = _labels()
    p = tmp_path / "sub" / "labels.parquet"
    digest = write_table(df, p, LABELS, {"dataset": "tst", "config_hash": "abc"})
    assert digest == sha256_file(p) and len(digest) == 64
    meta = read_metadata(p)
    assert meta == {"table": "labels", "schema_version": LABELS.version, "dataset": "tst",
                    "config_hash": "abc"}
    back = read_table(p, LABELS)
    pd.testing.assert_frame_equal(back, LABELS.validate(df), check_dtype=False)
    assert back.attrs["provenance"]["dataset"] == "tst"
    # no temporary files left beside it
    assert [f.name for f in p.parent.iterdir()] == ["labels.parquet"]


def test_same_content_same_hash(tmp_path):
    a = write_table(_labels(), tmp_path / "a.parquet", LABELS, {"k": 1})
    b = write_table(_labels(), tmp_path / "b.parquet", LABELS, {"k": 1})
    c = write_table(_labels(seed=1), tmp_path / "c.parquet", LABELS, {"k": 1})
    assert a == b != c


def test_schema_violation_names_table_and_column(tmp_path):
    df = _labels()
    df["pr_error_m"] = ["x"] * len(df)
    p = tmp_path / "labels.parquet"
    with pytest.raises(SchemaError, match=r"table 'labels'.*column 'pr_error_m'"):
        write_table(df, p, LABELS)
    assert not p.exists() and not list(tmp_path.iterdir())
    with pytest.raises(SchemaError, match=r"table 'labels'.*missing.*is_nlos"):
        write_table(_labels().drop(columns=["is_nlos"]), p, LABELS)
    bad = _labels()
    bad["is_nlos"] = [None] + [True] * (len(bad) - 1)
    with pytest.raises(SchemaError, match="column 'is_nlos'"):
        write_table(bad, p, LABELS)


def test_failed_write_keeps_old_file(tmp_path):
    p = tmp_path / "labels.parquet"
    write_table(_labels(), p, LABELS)
    before = sha256_file(p)
    bad = _labels()
    bad["time_gps_s"] = "noon"
    with pytest.raises(SchemaError):
        write_table(bad, p, LABELS)
    assert sha256_file(p) == before


def test_read_refuses_wrong_table_version_and_garbage(tmp_path):
    gt = pd.DataFrame({"time_gps_s": [1.0, 2.0], "x_m": [1.0, 2.0], "y_m": [0.0, 0.0],
                       "z_m": [0.0, 0.0]})
    p = tmp_path / "gt.parquet"
    write_table(gt, p, GROUND_TRUTH)
    with pytest.raises(SchemaError, match="holds table 'ground_truth', expected 'wls'"):
        read_table(p, WLS)
    q = tmp_path / "garbage.parquet"
    q.write_bytes(b"PAR1 not really")
    with pytest.raises(SchemaError, match=r"table 'labels'.*garbage.parquet.*not a readable"):
        read_table(q, LABELS)
    half = tmp_path / "half.parquet"
    half.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2])
    with pytest.raises(SchemaError, match="not a readable"):
        read_table(half, GROUND_TRUTH)
    with pytest.raises(FileNotFoundError, match="ground_truth"):
        read_table(tmp_path / "nope.parquet", GROUND_TRUTH)
    import pyarrow as pa
    import pyarrow.parquet as pq
    t = pa.Table.from_pandas(gt).replace_schema_metadata(
        {b"gnss_outliers": json.dumps({"table": "ground_truth", "schema_version": 99}).encode()})
    pq.write_table(t, tmp_path / "v99.parquet")
    with pytest.raises(SchemaError, match="schema version 99"):
        read_table(tmp_path / "v99.parquet", GROUND_TRUTH)


def test_stale_tmp_of_dead_writer_removed(tmp_path):
    p = tmp_path / "labels.parquet"
    # a pid that cannot be alive (above the kernel's pid limit)
    dead = tmp_path / ".labels.parquet.tmp-99999999"
    dead.write_bytes(b"half")
    alive = tmp_path / f".labels.parquet.tmp-{os.getppid()}"
    alive.write_bytes(b"someone else writing")
    write_table(_labels(), p, LABELS)
    assert not dead.exists() and alive.exists()


def test_atomic_bytes_and_json(tmp_path):
    p = tmp_path / "x" / "m.json"
    atomic_write_json(p, {"b": 1, "a": [1, 2]})
    assert json.loads(p.read_text()) == {"a": [1, 2], "b": 1}
    atomic_write_bytes(p, b"xyz")
    assert p.read_bytes() == b"xyz"
    assert sorted(f.name for f in p.parent.iterdir()) == ["m.json"]


def test_partitioned_roundtrip_and_filter(tmp_path):
    df = _labels(40)
    df["label_rule"] = np.where(np.arange(40) < 12, "dataset", "threshold_10m")
    root = tmp_path / "ds"
    m = write_partitioned(df, root, ["label_rule"], LABELS, {"run": 7})
    assert m["rows"] == 40 and len(m["parts"]) == 2
    assert (root / MANIFEST_NAME).is_file()
    assert (root / "label_rule=dataset" / "part-00000.parquet").is_file()
    back = read_partitioned(root, LABELS)
    assert len(back) == 40 and back.attrs["provenance"] == {"run": 7}
    key = ["time_gps_s", "sv_id"]
    pd.testing.assert_frame_equal(
        back.sort_values(key).reset_index(drop=True),
        LABELS.validate(df).sort_values(key).reset_index(drop=True), check_dtype=False)
    only = read_partitioned(root, LABELS, partitions={"label_rule": "dataset"})
    assert len(only) == 12 and set(only["label_rule"]) == {"dataset"}


def test_partitioned_refuses_incomplete_or_tampered(tmp_path):
    root = tmp_path / "ds"
    w = PartitionedWriter(root, LABELS, ["label_rule"])
    w.write(_labels(10))
    w.write(_labels(10).assign(time_gps_s=lambda d: d.time_gps_s + 50))
    # parts are on disk but the writer never finished
    with pytest.raises(SchemaError, match="no _MANIFEST.json"):
        read_partitioned(root, LABELS)
    w.close()
    assert len(read_partitioned(root, LABELS)) == 20
    part = root / "label_rule=threshold_10m" / "part-00001.parquet"
    part.write_bytes(part.read_bytes()[:-20])
    with pytest.raises(SchemaError, match="part-00001.parquet does not match its checksum"):
        read_partitioned(root, LABELS)
    part.unlink()
    with pytest.raises(SchemaError, match="missing"):
        read_partitioned(root, LABELS)
    (root / MANIFEST_NAME).write_text("{not json")
    with pytest.raises(SchemaError, match="unreadable manifest"):
        read_manifest(root)
    with pytest.raises(SchemaError, match="partition column"):
        PartitionedWriter(tmp_path / "x", LABELS, ["no_such_column"])


def test_partitioned_rewrite_invalidates_then_replaces(tmp_path):
    root = tmp_path / "ds"
    write_partitioned(_labels(20), root, [], LABELS)
    with pytest.raises(RuntimeError):
        with PartitionedWriter(root, LABELS) as w:
            # opening the writer retires the old manifest at once
            assert not (root / MANIFEST_NAME).exists()
            w.write(_labels(4))
            raise RuntimeError("killed half-way")
    with pytest.raises(SchemaError, match="incomplete"):
        read_partitioned(root, LABELS)
    m1 = write_partitioned(_labels(6), root, [], LABELS)
    assert len(read_partitioned(root, LABELS)) == 6
    m2 = write_partitioned(_labels(6), root, [], LABELS)
    assert [p["sha256"] for p in m1["parts"]] == [p["sha256"] for p in m2["parts"]]
    assert sorted(p.name for p in root.rglob("*") if p.is_file()) == [MANIFEST_NAME,
                                                                       "part-00000.parquet"]


def test_partitioned_wrong_schema_and_empty(tmp_path):
    root = tmp_path / "ds"
    write_partitioned(_labels(4), root, [], LABELS)
    with pytest.raises(SchemaError, match="holds table 'labels', expected 'wls'"):
        read_partitioned(root, WLS)
    empty = write_partitioned(_labels(4).iloc[:0], tmp_path / "e", [], LABELS)
    assert empty["rows"] == 0
    assert len(read_partitioned(tmp_path / "e", LABELS)) == 0


@pytest.mark.parametrize("values", [
    ["G01", "C12", "E5", "", "R"],                       # ASCII: the code-point path
    ["a", "ü", "€uro", "𝄞", "", "plain"],               # UTF-8 of 2, 3 and 4 bytes
    ["a\x00b", "tab\there", "\x7f", "  "],               # NUL and controls inside a string
    [],
])
def test_string_columns_are_arrows_strings(values):
    import pyarrow as pa

    from gnss_outliers.features.tables import arrow_array

    u = np.array(values, dtype=str) if values else np.zeros(0, dtype="U3")
    assert arrow_array(u).equals(pa.array(list(values), type=pa.string()))
    if len(u) > 2:   # a strided view, and strings with missing values (object, None)
        assert arrow_array(u[::2]).equals(pa.array(list(values)[::2], type=pa.string()))
        obj = np.array([None if k == 1 else v for k, v in enumerate(values)], dtype=object)
        assert arrow_array(obj).equals(pa.array(list(obj), type=pa.string()))


def test_statistics_only_for_the_key_columns(tmp_path):
    """min / max are stored for the schema's keys, not the measurements; the decoded table
    is the same."""
    import pyarrow.parquet as pq
    df = _labels()
    p = tmp_path / "labels.parquet"
    write_table(df, p, LABELS)
    rg = pq.read_metadata(p).row_group(0)
    stats = {rg.column(i).path_in_schema: rg.column(i).is_stats_set
             for i in range(rg.num_columns)}
    assert stats == {"time_gps_s": True, "sv_id": True, "pr_error_m": False, "is_nlos": False,
                     "label_rule": False}
    pd.testing.assert_frame_equal(read_table(p, LABELS), LABELS.validate(df), check_dtype=False)
