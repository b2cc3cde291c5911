"""Interrupts: ``gnss-outliers compare`` stops promptly and cleanly on SIGINT and SIGTERM.

The command runs in a process group of its own on a generated drive (six batch localizer runs on two
spawned workers). Once the first run has finished, it gets SIGINT sent to its whole process
group, twice (a terminal's Ctrl-C, pressed again while it shuts down), or SIGTERM sent to the
main process only (``kill``, systemd). Each time: gone within 10 s with exit code 130 / 143,
no process of its group left, no traceback, one line saying what finished; every run folder
either has a manifest whose checksums hold or none; a rerun completes and reuses exactly the
runs that finished (the "reused from the cache" count), leaving their manifests untouched.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from gnss_outliers.features.tables import sha256_file

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(sys.platform == "win32", reason="needs POSIX signals")]

EXPERIMENT = "interrupt"
#: the built-in open-sky drive cut to 80 s (a run takes seconds; six of them on two workers
#: still leave runs unstarted when the first has finished)
DATASET = "short_open"
CATALOG = f"""datasets:
  {DATASET}:
    reader: synthetic
    description: a short generated open-sky drive
    constellations: [G, E, C]
    options: {{preset: synthetic_open, settings: {{duration_s: 80, rate_hz: 1, seed: 3}}}}
    sequences: {{all: [0.0, 80.0]}}
"""
VARIANTS = ["gaussian", "cauchy_95", "huber_95", "gm_90", "welsch_90", "fair_95"]
LIMIT_S = 10.0
#: the second SIGINT, while the command shuts down
SECOND_AFTER_S = 0.05


def _config(root: Path) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    (root / "catalog.yaml").write_text(CATALOG)
    cfg = root / "compare.yaml"
    cfg.write_text(json.dumps({  # JSON is YAML
        "experiment": EXPERIMENT, "datasets": [DATASET], "workspace": str(root / "art"),
        "stages": {"localize": {"datasets": [DATASET], "variants": VARIANTS,
                                "online": False, "odometry": True}},
        "parallel": {"backend": "processes", "n_jobs": 2, "progress_s": 1.0}}))
    return cfg


def _env() -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_")}
    env.update(OMP_NUM_THREADS="1", PYTHONHASHSEED="0")
    return env


def _cli(root: Path, command: str, *args) -> list[str]:
    return [sys.executable, "-m", "gnss_outliers.pipelines.cli", command,
            "--catalog", str(root / "catalog.yaml"), *args]


def _runs(root: Path) -> Path:
    return root / "art" / EXPERIMENT / DATASET / "localize"


def _finished(root: Path) -> dict[str, bytes]:
    """Run folder -> its manifest's bytes, for the runs that finished; checks every manifest's
    checksums and that an unfinished folder has none."""
    out = {}
    for d in sorted(_runs(root).iterdir()) if _runs(root).is_dir() else []:
        man = d / "manifest.json"
        if man.exists():
            for rel, digest in json.loads(man.read_text())["outputs"].items():
                assert sha256_file(d / rel) == digest, f"{d.name}/{rel}: checksum fails"
            out[d.name] = man.read_bytes()
    return out


def _group(pgid: int) -> list[psutil.Process]:
    out = []
    for p in psutil.process_iter():
        try:
            if os.getpgid(p.pid) == pgid and p.status() != psutil.STATUS_ZOMBIE:
                out.append(p)
        except (ProcessLookupError, psutil.Error):
            continue
    return out


@pytest.fixture(scope="module")
def ingested(tmp_path_factory) -> Path:
    """A root whose drive is ingested already (the runs start within seconds)."""
    root = tmp_path_factory.mktemp("ingested")
    cfg = _config(root)
    p = subprocess.run(_cli(root, "ingest", "--dataset", DATASET, "--config", str(cfg)),
                       cwd=root, env=_env(), capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    return root


def _workdir(ingested: Path, tmp_path: Path) -> Path:
    root = tmp_path / "work"
    shutil.copytree(ingested / "art", root / "art")
    _config(root)
    return root


def _interrupt(root: Path, sig: int, whole_group: bool, twice: bool):
    """Start compare, signal it once the first run finished; (rc, stderr, seconds from the
    signal to the exit, the pids of its descendants at the signal, its process group)."""
    p = subprocess.Popen(_cli(root, "compare", str(root / "compare.yaml")), cwd=root,
                         env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    t0 = time.monotonic()
    while not _finished(root):
        if p.poll() is not None:
            pytest.fail(f"compare ended before the signal (rc {p.returncode}): "
                        f"{p.stderr.read()[-2000:]}")
        if time.monotonic() - t0 > 300:
            p.kill()
            pytest.fail("no run finished within 300 s")
        time.sleep(0.05)
    time.sleep(0.3)
    if len(_finished(root)) == len(VARIANTS):
        p.kill()
        pytest.fail("every run finished before the signal: the drive is too short")
    pids = {q.pid for q in psutil.Process(p.pid).children(recursive=True)}
    t_sig = time.monotonic()
    (os.killpg if whole_group else os.kill)(p.pid, sig)
    again = twice
    while p.poll() is None:
        if again and time.monotonic() - t_sig > SECOND_AFTER_S:
            again = False
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:  # gone already: the second press came too late
                pass
        if time.monotonic() - t_sig > 60:
            os.killpg(p.pid, signal.SIGKILL)
            pytest.fail("the command did not stop within 60 s")
        time.sleep(0.005)
    latency_s = time.monotonic() - t_sig
    _, err = p.communicate(timeout=30)
    return p.returncode, err, latency_s, pids, p.pid


def _check_stopped(root: Path, stopped: tuple, sig: int) -> dict[str, bytes]:
    rc, err, latency_s, pids, pgid = stopped
    name = signal.Signals(sig).name
    assert rc == 128 + sig, err[-3000:]
    assert latency_s < LIMIT_S, f"{name} took {latency_s:.1f} s to stop the command"
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err[-3000:]
    ours = [line for line in err.splitlines() if line.startswith("gnss-outliers:")]
    assert len(ours) == 1 and ours[0] == err.rstrip("\n").splitlines()[-1], err[-3000:]
    m = re.fullmatch(rf"gnss-outliers: interrupted by {name}: compare: (\d+) of 6 runs "
                     rf"finished and cached \((\d+) reused from an earlier run\), (\d+) not "
                     rf"started or cancelled", ours[0])
    assert m, ours[0]
    done, reused, rest = map(int, m.groups())
    assert done + rest == len(VARIANTS) and reused == 0 and rest > 0
    assert pids, "the command had no worker processes"
    # the workers are in the command's process group, with anything else it started (the
    # resource tracker ends by itself once its parent is gone)
    deadline = time.monotonic() + 5.0
    left = _group(pgid)
    while left and time.monotonic() < deadline:
        time.sleep(0.05)
        left = _group(pgid)
    assert not left, f"processes left behind: {left}"
    finished = _finished(root)
    # a worker may have written a run's manifest just before it was ended, unreported
    assert done <= len(finished) <= done + 2, (done, sorted(finished))
    print(f"\n{name}: exit {rc} {latency_s:.2f} s after the signal; {len(finished)} of "
          f"{len(VARIANTS)} runs finished")
    return finished


def _rerun_reuses(root: Path, finished: dict[str, bytes]) -> None:
    p = subprocess.run(_cli(root, "compare", str(root / "compare.yaml")), cwd=root,
                       env=_env(), capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    last = [line for line in p.stderr.splitlines() if "runs done" in line][-1]
    assert f"compare: 6 runs done ({len(finished)} reused from the cache)" in last, last
    after = _finished(root)
    assert set(after) == set(VARIANTS)
    assert all(after[k] == v for k, v in finished.items()), "a finished run was redone"
    assert "gaussian" in p.stdout and "noise models" in p.stdout


def test_sigint_to_the_process_group_twice(ingested, tmp_path):
    root = _workdir(ingested, tmp_path)
    stopped = _interrupt(root, signal.SIGINT, whole_group=True, twice=True)
    finished = _check_stopped(root, stopped, signal.SIGINT)
    _rerun_reuses(root, finished)


def test_sigterm_to_the_main_process(ingested, tmp_path):
    root = _workdir(ingested, tmp_path)
    stopped = _interrupt(root, signal.SIGTERM, whole_group=False, twice=False)
    finished = _check_stopped(root, stopped, signal.SIGTERM)
    _rerun_reuses(root, finished)
