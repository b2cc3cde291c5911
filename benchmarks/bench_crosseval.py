"""Wall time, peak memory and headline figures of the whole out-of-distribution protocol (the
folds and the matrix of a cross-evaluation) on 2 worker processes.

Usage: python benchmarks/bench_crosseval.py [CONFIG] [--backend B] [--n-jobs N] [--out DIR]
CONFIG defaults to ``real_labels`` (out of distribution by receiver / place / city / cell,
never training on a test drive, + the matrix);
``crosseval`` is the older matrix on threshold labels. The feature tables come from the
experiment's cached stages (computed on first use; real datasets need GNSS_OUTLIERS_DATA).
The evaluation itself is forced to recompute; its outputs and MLflow run go to a temporary
folder unless ``--out`` keeps them. Prints the wall time, the jobs' time, the slowest jobs'
training times, the pooled out-of-distribution NLOS F1 of every model per fold, the aims and
the peak memory of this process and of its workers.
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

import torch

from gnss_outliers.pipelines.config import Tracking
from gnss_outliers.pipelines.context import make_context
from gnss_outliers.pipelines.crosseval import evaluate


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("config", nargs="?", default="real_labels")
    ap.add_argument("--backend", default="processes")
    ap.add_argument("--n-jobs", type=int, default=2)
    ap.add_argument("--out", default=None, help="keep the outputs here (default: discarded)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as td:
        ctx = make_context(args.config)
        cfg = ctx.config.model_copy(update={"tracking": Tracking(
            uri=f"sqlite:///{Path(td) / 'm.db'}")})
        ctx = make_context(cfg)
        t0 = time.perf_counter()
        out = Path(args.out) if args.out else Path(td) / "evaluate"
        s = evaluate(ctx, out_dir=out, force=True, backend=args.backend, n_jobs=args.n_jobs)
        wall = time.perf_counter() - t0
    self_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    kids_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(f"config {args.config}: {s['jobs']} jobs, backend {args.backend}, "
          f"{args.n_jobs} workers (shared machine)")
    print(f"evaluation wall {wall:.1f} s (features included), of which jobs "
          f"{s['jobs_wall_s']:.1f} s")
    for k, v in sorted(s["train_s"].items(), key=lambda kv: -kv[1])[:12]:
        print(f"  train {k:60s} {v:8.2f} s")
    folds = s.get("folds")
    if folds:
        print(folds["statement"])
        rows = [r for r in folds["pooled"]]
        for r in sorted(rows, key=lambda r: (r["axis"], r["held_out"], r["model"],
                                             r["feature_set"])):
            print(f"  {r['axis']:8s} {r['held_out']:24s} {r['model']:24s} "
                  f"{r['feature_set']:10s} OOD F1 {r['f1']:.3f} (adaptive "
                  f"{r['f1_adaptive']:.3f}) ID {r['f1_id']:.3f} ECE {r['ece']:.3f}")
        for decision, a in folds["aims"].items():
            c = a.get("cells")
            if c:
                print(f"  [{decision}] {a['preregistered']} in the cells: mean F1 "
                      f"{c['mean_f1']:.3f} vs the oracle rule {c['mean_oracle_f1']:.3f} "
                      f"(mean margin {c['mean_margin']:+.3f}, least {c['min_margin']:+.3f})")
            for axis, d in a.get("axes", {}).items():
                print(f"  [{decision}] axis {axis}: " + ", ".join(
                    f"{k} {v:.3f}" for k, v in d.items() if k != "folds"))
            r = a.get("ood_over_id")
            if r:
                print(f"  [{decision}] OOD / ID: mean {r['mean_ratio']:.2f}, least "
                      f"{r['min_ratio']:.2f}")
            print(f"  [{decision}] leak probe above the oracle in "
                  f"{a['leak_probe']['folds_where_probe_beats_oracle'] or 'no fold'}")
    print(f"peak RSS: main {self_mb:.0f} MB, largest worker {kids_mb:.0f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
