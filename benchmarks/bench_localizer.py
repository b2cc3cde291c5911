"""Localizer on the real drives: batch and online 2-D error and ms per epoch, through the
command a user runs.

Usage: python benchmarks/bench_localizer.py [DATA_DIR] [VARIANT ...]  (default: gaussian,
cauchy_95, gm_90, lcauchy_80, lcauchy_50; any registered variant).
Every row is ``gnss_outliers.localize(DATASET, VARIANT, batch=True)`` -- what ``gnss-outliers
localize --dataset DATASET --variant VARIANT --batch`` runs -- on the catalog's TST 2019
(``urbannav_hk_tst``), Berlin (``smartloc_berlin``) and Berlin RTKLIB
(``smartloc_berlin_rtklib``) drives, in a fresh workspace, scored by the localize stage
(online: the estimate each epoch had in real time). Online cost is printed as wall ms per
epoch and as this thread's CPU ms per epoch (the latter is free of other processes' load on
a shared machine).
"""

from __future__ import annotations

import os
import resource
import sys
import tempfile
from pathlib import Path

import gnss_outliers as go
from gnss_outliers.pipelines.reports import markdown_header, markdown_row

#: the localizer benchmarks' drive names -> catalog datasets (``bench_window.py`` too)
DRIVES = {"TST": "urbannav_hk_tst", "Berlin": "smartloc_berlin",
          "Berlin RTKLIB": "smartloc_berlin_rtklib"}


def main(argv):
    data_dir = Path(argv[1] if len(argv) > 1 else os.environ.get("GNSS_OUTLIERS_DATA", "."))
    variants = argv[2:] or ["gaussian", "cauchy_95", "gm_90", "lcauchy_80", "lcauchy_50"]
    rows = []
    with tempfile.TemporaryDirectory() as workspace:
        for name, dataset in DRIVES.items():
            ds = go.load_dataset(dataset, data_dir=data_dir, workspace=workspace)
            for v in variants:
                s = go.localize(ds, v, batch=True).summary
                o, r = s["sequences"]["overall"], s["row"]
                rows.append((name, v, o, r, s["cpu_ms_per_epoch"]))
                print(f"{name} {v}: batch {o['err2d_mean_m']:.2f} m mean / "
                      f"{o['err2d_p95_m']:.2f} p95; online {r['err2d_mean_m']:.2f} / "
                      f"{r['err2d_p95_m']:.2f} p95, delayed "
                      f"{o['online_smoothed_err2d_mean_m']:.2f}; wall {r['solve_ms_mean']:.2f}"
                      f" ms/epoch, CPU {s['cpu_ms_per_epoch']:.2f} ms/epoch; availability "
                      f"{r['availability']:.3f}, diverged {r['diverged_epochs']}",
                      flush=True)
    print("\n" + markdown_header(["dataset", "variant", "batch mean", "batch p95",
                                  "online mean", "online p95", "online wall ms/epoch",
                                  "online CPU ms/epoch"]))
    for name, v, o, r, cpu in rows:
        print(markdown_row([name, v, o["err2d_mean_m"], o["err2d_p95_m"], r["err2d_mean_m"],
                            r["err2d_p95_m"], r["solve_ms_mean"], cpu]))
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main(sys.argv)
