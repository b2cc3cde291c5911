"""Wall time of the whole cross-evaluation (configs/crosseval.yaml) on 2 worker processes.

Usage: python benchmarks/bench_crosseval.py [CONFIG] [--backend B] [--n-jobs N]
The feature tables come from the experiment's cached stages (computed on first use; real
datasets need GNSS_OUTLIERS_DATA). The evaluation itself is forced to recompute; its outputs
and MLflow run go to a temporary folder. Prints the wall time, the jobs' time, every job's
training time and the peak memory of this process and of its workers.
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

import torch

from gnss_outliers.pipelines.config import CONFIG_DIR, Tracking, load_experiment, resolve_data_dir
from gnss_outliers.pipelines.crosseval import evaluate, job_specs
from gnss_outliers.pipelines.training import load_feature_tables


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("config", nargs="?", default=str(CONFIG_DIR / "crosseval.yaml"))
    ap.add_argument("--backend", default="processes")
    ap.add_argument("--n-jobs", type=int, default=2)
    ap.add_argument("--out", default=None, help="keep the outputs here (default: discarded)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    cfg = load_experiment(args.config)
    specs = job_specs(cfg)
    names = sorted({n for s in specs for n in (*s.train_set, *s.test_sets)})
    t0 = time.perf_counter()
    tables, _ = load_feature_tables(cfg, names, resolve_data_dir())
    load_s = time.perf_counter() - t0
    rows = {n: len(t) for n, t in tables.items()}
    with tempfile.TemporaryDirectory() as td:
        cfg = cfg.model_copy(update={"tracking": Tracking(uri=f"sqlite:///{Path(td) / 'm.db'}")})
        t0 = time.perf_counter()
        out = Path(args.out) if args.out else Path(td) / "evaluate"
        s = evaluate(cfg, out_dir=out, tables=tables, force=True,
                     backend=args.backend, n_jobs=args.n_jobs)
        wall = time.perf_counter() - t0
    self_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    kids_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(f"config {args.config}: {len(specs)} jobs (train set x model), backend "
          f"{args.backend}, {args.n_jobs} workers")
    print(f"feature rows: {rows} (loaded in {load_s:.1f} s)")
    print(f"evaluation wall {wall:.1f} s, of which jobs {s['jobs_wall_s']:.1f} s; "
          f"matrix rows {s['matrix_rows']}")
    for k, v in sorted(s["train_s"].items(), key=lambda kv: -kv[1]):
        print(f"  train {k:45s} {v:8.2f} s")
    print(f"peak RSS: main {self_mb:.0f} MB, largest worker {kids_mb:.0f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
