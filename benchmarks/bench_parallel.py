"""The executor's backends, interrupt latency and DDP training, measured.

Parts (``--part``, default all):

- ``overhead``: no-op units through each backend (sequential, threads, processes and a
  Dask LocalCluster, 2 workers each): the wall of two units (starting and closing the
  workers) and the cost of each further unit's round trip;
- ``crosseval``: the demo's cross-evaluation (``configs/demo.yaml``: 2 train sets x XGBoost
  and the two threshold baselines = 6 jobs, feature tables from the demo's cached stages)
  forced to recompute on each backend; checks that matrix.csv is byte-identical;
- ``compare``: ``compare`` of six batch localizer variants on the generated open-sky drive
  (ingested once beforehand) on each backend; checks that the kernel tables agree;
- ``interrupt``: the same compare as a command in a process group of its own, SIGINT to its process
  group (and SIGTERM to it alone) once the first run finished: seconds from the signal to
  the exit, the exit code, whether any process of the group is left;
- ``ddp``: the LSTM on a seeded synthetic table, one process against DDP on two spawned
  processes (gloo): fit seconds, best validation loss, test NLOS F1 and error RMSE.

Backends are run interleaved ``--repeats`` times and the median is printed, because the
machine may be shared. Every figure comes from this run.

    python benchmarks/bench_parallel.py [--part overhead,crosseval,compare,interrupt,ddp]
                                        [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
import psutil

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "models"))
from _synth_features import make_features, split_frames  # noqa: E402

from gnss_outliers.pipelines.config import (CONFIG_DIR, ExperimentConfig, Parallel,  # noqa: E402
                                            Tracking, load_experiment, resolve_data_dir)

BACKENDS = (("sequential", {"backend": "sequential"}),
            ("threads (2)", {"backend": "threads", "n_jobs": 2}),
            ("processes (2)", {"backend": "processes", "n_jobs": 2}),
            ("dask LocalCluster (2)", {"backend": "dask", "n_jobs": 2}))
VARIANTS = ["gaussian", "cauchy_95", "huber_95", "gm_90", "welsch_90", "fair_95"]


def noop(x: int) -> int:
    return x


def _median_table(title: str, runs: dict[str, list[float]]) -> None:
    print(f"\n{title}")
    for name, vals in runs.items():
        print(f"  {name:24s} median {statistics.median(vals):7.2f} s   "
              f"(runs: {', '.join(f'{v:.2f}' for v in vals)})")


def part_overhead(repeats: int) -> None:
    from gnss_outliers.pipelines.executor import run_units
    one: dict[str, list[float]] = {name: [] for name, _ in BACKENDS}
    many: dict[str, list[float]] = {name: [] for name, _ in BACKENDS}
    for _ in range(repeats):
        for name, p in BACKENDS:
            for n, runs in ((2, one), (202, many)):
                t0 = time.perf_counter()
                out = run_units(noop, [(i,) for i in range(n)], Parallel(**p))
                runs[name].append(time.perf_counter() - t0)
                assert out == list(range(n))
    print("\nexecutor overhead: no-op units; two units = starting and closing the two "
          "workers (processes: spawn + imports; dask: a LocalCluster)")
    for name, _ in BACKENDS:
        t2, t202 = statistics.median(one[name]), statistics.median(many[name])
        print(f"  {name:24s} 2 units {t2:6.2f} s; 202 units {t202:6.2f} s; "
              f"{1e3 * max(t202 - t2, 0.0) / 200:6.2f} ms per further unit")


def part_crosseval(repeats: int) -> None:
    from gnss_outliers.pipelines.crosseval import evaluate, job_specs
    from gnss_outliers.pipelines.training import load_feature_tables
    cfg = load_experiment(CONFIG_DIR / "demo.yaml")
    specs = job_specs(cfg)
    names = sorted({n for s in specs for n in (*s.train_set, *s.test_sets)})
    tables, _ = load_feature_tables(cfg, names, resolve_data_dir())
    runs: dict[str, list[float]] = {}
    matrices: dict[str, bytes] = {}
    for _ in range(repeats):
        for name, p in BACKENDS:
            if p["backend"] == "threads":
                continue
            with tempfile.TemporaryDirectory() as td:
                c = cfg.model_copy(update={
                    "tracking": Tracking(uri=f"sqlite:///{Path(td) / 'm.db'}"),
                    "parallel": Parallel(**p)})
                t0 = time.perf_counter()
                s = evaluate(c, out_dir=Path(td) / "evaluate", tables=tables, force=True)
                runs.setdefault(name, []).append(time.perf_counter() - t0)
                runs.setdefault(f"{name}: jobs only", []).append(s["jobs_wall_s"])
                matrices[name] = (Path(td) / "evaluate" / "matrix.csv").read_bytes()
    print(f"\ncross-evaluation of configs/demo.yaml: {len(specs)} jobs, rows "
          f"{ {n: len(t) for n, t in tables.items()} }")
    _median_table("wall of the evaluate stage (incl. report, figures, MLflow) and of its jobs",
                  runs)
    same = len(set(matrices.values())) == 1
    print(f"  matrix.csv identical on every backend: {same}")


def _compare_cfg(root: Path, parallel: dict) -> ExperimentConfig:
    return ExperimentConfig.model_validate({
        "experiment": "bench_parallel", "datasets": ["synthetic_open"],
        "artifacts_dir": str(root),
        "stages": {"localize": {"datasets": ["synthetic_open"], "variants": VARIANTS,
                                "online": False, "odometry": True}},
        "parallel": {**parallel, "progress_s": 1.0}})


def _ingested(base: Path) -> Path:
    from gnss_outliers.pipelines.stages import dataset_context, ingest
    src = base / "ingested"
    cfg = _compare_cfg(src, {"backend": "sequential"})
    ingest(dataset_context(cfg, "synthetic_open", base))
    return src


def part_compare(repeats: int) -> None:
    from gnss_outliers.pipelines.localize import compare
    runs: dict[str, list[float]] = {}
    tables = {}
    with tempfile.TemporaryDirectory() as td:
        base = Path(td)
        src = _ingested(base)
        k = 0
        for _ in range(repeats):
            for name, p in BACKENDS:
                k += 1
                root = base / f"run{k}"
                shutil.copytree(src, root)
                t0 = time.perf_counter()
                out = compare(_compare_cfg(root, p), base)
                runs.setdefault(name, []).append(time.perf_counter() - t0)
                kt = pd.DataFrame(out["datasets"]["synthetic_open"]["kernels"])
                tables[name] = kt.to_csv(index=False)
    _median_table(f"compare: {len(VARIANTS)} batch localizer runs on synthetic_open "
                  f"(ingest cached)", runs)
    print(f"  kernel tables identical on every backend: {len(set(tables.values())) == 1}")


def _group_alive(pgid: int) -> list[int]:
    out = []
    for q in psutil.process_iter():
        try:
            if os.getpgid(q.pid) == pgid and q.status() != psutil.STATUS_ZOMBIE:
                out.append(q.pid)
        except (ProcessLookupError, psutil.Error):
            continue
    return out


def _signal_once(base: Path, src: Path, k: int, sig: int, group: bool) -> tuple:
    root = base / f"sig{k}"
    shutil.copytree(src, root)
    cfg_path = root / "compare.yaml"
    cfg_path.write_text(json.dumps(_compare_cfg(root, {"backend": "processes", "n_jobs": 2})
                                   .model_dump(mode="json")))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    p = subprocess.Popen([sys.executable, "-m", "gnss_outliers.pipelines.cli", "compare",
                          str(cfg_path)], cwd=root, env=env, stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, text=True, start_new_session=True)
    runs = root / "bench_parallel" / "synthetic_open" / "localize"
    while not list(runs.glob("*/manifest.json")):
        if p.poll() is not None:
            raise RuntimeError(f"compare ended first: {p.stderr.read()[-500:]}")
        time.sleep(0.02)
    t0 = time.monotonic()
    (os.killpg if group else os.kill)(p.pid, sig)
    while p.poll() is None:
        time.sleep(0.005)
    latency = time.monotonic() - t0
    err = p.stderr.read()
    time.sleep(1.0)
    return latency, p.returncode, _group_alive(p.pid), "Traceback" in err


def part_interrupt(repeats: int) -> None:
    rows = []
    with tempfile.TemporaryDirectory() as td:
        base = Path(td)
        src = _ingested(base)
        k = 0
        for _ in range(repeats):
            for sig, group in ((signal.SIGINT, True), (signal.SIGTERM, False)):
                k += 1
                rows.append((signal.Signals(sig).name, *_signal_once(base, src, k, sig, group)))
    print("\ninterrupt: compare (processes, 2 workers) signalled once the first run finished")
    for name in ("SIGINT", "SIGTERM"):
        got = [r for r in rows if r[0] == name]
        lat = [r[1] for r in got]
        print(f"  {name:7s} to {'its group' if name == 'SIGINT' else 'the main pid'}: "
              f"signal -> exit median {statistics.median(lat):.2f} s, max {max(lat):.2f} s; "
              f"exit codes {sorted({r[2] for r in got})}; processes left "
              f"{sum(len(r[3]) for r in got)}; tracebacks {sum(r[4] for r in got)}")


def part_ddp(repeats: int) -> None:
    import torch
    from gnss_outliers.models.base import build_model
    from gnss_outliers.models.metrics import evaluate
    torch.set_num_threads(1)
    train, val, test = split_frames(make_features(n_epochs=600, n_sats=12, seed=3,
                                                  n_sequences=2))
    params = {"hidden": 32, "max_epochs": 8, "window_length": 10, "batch_size": 256,
              "patience": 8}
    print(f"\nDDP: LSTM (hidden 32, window 10, 8 epochs, global batch 256) on {len(train)} "
          f"training rows")
    runs: dict[str, list] = {}
    for _ in range(repeats):
        for name, extra in (("1 process", {}), ("DDP, 2 processes (gloo)",
                                                {"strategy": "ddp", "devices": 2})):
            t0 = time.perf_counter()
            m = build_model("lstm", {**params, **extra}).fit(train, val)
            fit_s = time.perf_counter() - t0
            p, e = m.predict_outputs(test)
            met = evaluate(test["is_nlos"].to_numpy(bool), p,
                           test["pr_error_m"].to_numpy(np.float64), e, threshold=m.threshold_)
            runs.setdefault(name, []).append((fit_s, m.best_val_loss_, met["nlos_f1"],
                                              met["rmse_m"]))
    for name, vals in runs.items():
        fit = statistics.median(v[0] for v in vals)
        v = vals[0]  # seeded: every repeat gives the same numbers
        print(f"  {name:24s} fit median {fit:6.1f} s; best val loss {v[1]:.4f}, "
              f"NLOS F1 {v[2]:.4f}, error RMSE {v[3]:.2f} m")


PARTS = {"overhead": part_overhead, "crosseval": part_crosseval, "compare": part_compare,
         "interrupt": part_interrupt, "ddp": part_ddp}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", default=",".join(PARTS))
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at the start")
    for part in args.part.split(","):
        PARTS[part](args.repeats)
    print(f"\nload average {os.getloadavg()[0]:.2f} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
