"""Crash safety: a real writer process is SIGKILLed in the middle of a large write.

After the kill the final name holds either nothing or the previous complete version (never a
half-written Parquet), a partitioned dataset without its manifest is refused, and the rerun
finishes with content byte-identical to an uninterrupted run.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from gnss_outliers.features.errors import SchemaError
from gnss_outliers.features.schemas import LABELS
from gnss_outliers.features.tables import (MANIFEST_NAME, read_manifest, read_partitioned,
                                           read_table, sha256_file)

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="needs POSIX signals")

# The child builds a deterministic labels table of N rows (seed S) and writes it to OUT, either
# as one table or (MODE=parts) as a partitioned dataset of CHUNKS chunks.
_CHILD = textwrap.dedent("""
    import sys
    import numpy as np
    import pandas as pd
    from gnss_outliers.features.schemas import LABELS
    from gnss_outliers.features.tables import PartitionedWriter, write_table

    mode, out, n, seed, chunks = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), \\
        int(sys.argv[5])
    rng = np.random.default_rng(seed)
    sv = np.array([f"G{i:02d}" for i in range(1, 33)], dtype=object)
    df = pd.DataFrame({
        "time_gps_s": 1.3e9 + (np.arange(n) // 32) * 0.1,
        "sv_id": sv[np.arange(n) % 32],
        "pr_error_m": rng.standard_cauchy(n),
        "is_nlos": rng.random(n) < 0.3,
        "label_rule": np.where(rng.random(n) < 0.5, "threshold_10m", "synthetic_truth"),
    })
    print("ready", flush=True)
    if mode == "table":
        write_table(df, out, LABELS, {"seed": seed})
    else:
        with PartitionedWriter(out, LABELS, ["label_rule"], {"seed": seed}) as w:
            for part in np.array_split(np.arange(n), chunks):
                w.write(df.iloc[part])
    print("done", flush=True)
""")

N_ROWS = 500_000


def _spawn(tmp_path: Path, *args) -> subprocess.Popen:
    script = tmp_path / "child.py"
    script.write_text(_CHILD)
    return subprocess.Popen([sys.executable, str(script), *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _run(tmp_path: Path, *args) -> None:
    p = _spawn(tmp_path, *args)
    out, err = p.communicate(timeout=240)
    assert p.returncode == 0, err


def _kill_when(proc: subprocess.Popen, cond, timeout_s=120.0) -> None:
    """SIGKILL ``proc`` as soon as ``cond()`` holds; fail if it exits first."""
    t0 = time.monotonic()
    while not cond():
        if proc.poll() is not None:
            pytest.fail(f"writer finished before the kill point (rc {proc.returncode}): "
                        f"{proc.stderr.read()[-2000:]}")
        if time.monotonic() - t0 > timeout_s:
            proc.kill()
            pytest.fail("kill point never reached")
        time.sleep(0.002)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL


def _tmp_files(folder: Path) -> list[Path]:
    return [p for p in folder.rglob(".*.tmp-*")] if folder.exists() else []


def test_sigkill_during_write_table(tmp_path):
    clean = tmp_path / "clean"
    clean.mkdir()
    _run(tmp_path, "table", clean / "labels.parquet", N_ROWS, 2, 0)
    _run(tmp_path, "table", clean / "v1.parquet", N_ROWS, 1, 0)
    want_v2 = sha256_file(clean / "labels.parquet")
    want_v1 = sha256_file(clean / "v1.parquet")
    assert want_v1 != want_v2

    work = tmp_path / "work"
    work.mkdir()
    target = work / "labels.parquet"

    # 1. killed during the very first write: nothing under the final name
    p = _spawn(tmp_path, "table", target, N_ROWS, 1, 0)
    _kill_when(p, lambda: any(f.stat().st_size > 0 for f in _tmp_files(work)))
    assert _tmp_files(work), "the kill must land while the temporary file exists"
    assert not target.exists()
    with pytest.raises(FileNotFoundError):
        read_table(target, LABELS)

    # 2. the rerun completes, clears the dead writer's temporary file, equals a clean run
    _run(tmp_path, "table", target, N_ROWS, 1, 0)
    assert sha256_file(target) == want_v1
    assert not _tmp_files(work)

    # 3. killed while replacing version 1 by version 2: version 1 is still there, intact
    p = _spawn(tmp_path, "table", target, N_ROWS, 2, 0)
    _kill_when(p, lambda: any(f.stat().st_size > 0 for f in _tmp_files(work)))
    assert _tmp_files(work)
    assert sha256_file(target) == want_v1
    assert len(read_table(target, LABELS)) == N_ROWS

    _run(tmp_path, "table", target, N_ROWS, 2, 0)
    assert sha256_file(target) == want_v2
    assert read_table(target, LABELS).attrs["provenance"]["seed"] == 2


def test_sigkill_during_partitioned_write(tmp_path):
    n, chunks = 300_000, 8
    clean = tmp_path / "clean"
    _run(tmp_path, "parts", clean, n, 3, chunks)
    want = read_manifest(clean, LABELS)
    assert want["rows"] == n

    root = tmp_path / "work"
    # an old complete dataset (another seed) under the same root
    _run(tmp_path, "parts", root, n, 4, chunks)
    assert len(read_partitioned(root, LABELS)) == n

    p = _spawn(tmp_path, "parts", root, n, 3, chunks)
    # kill after a few chunks have been written by the new run
    _kill_when(p, lambda: (root / "label_rule=threshold_10m" / "part-00003.parquet").exists()
               and not (root / MANIFEST_NAME).exists())
    assert not (root / MANIFEST_NAME).exists()
    with pytest.raises(SchemaError, match="incomplete"):
        read_partitioned(root, LABELS)

    _run(tmp_path, "parts", root, n, 3, chunks)
    got = read_manifest(root, LABELS)
    assert [(q["path"], q["sha256"], q["rows"]) for q in got["parts"]] == \
        [(q["path"], q["sha256"], q["rows"]) for q in want["parts"]]
    assert sorted(f.relative_to(root).as_posix() for f in root.rglob("*") if f.is_file()) == \
        sorted([MANIFEST_NAME] + [q["path"] for q in want["parts"]])
    assert len(read_partitioned(root, LABELS)) == n
