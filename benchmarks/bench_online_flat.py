"""Online localizer cost over a long drive: ms per epoch per 5-minute block must stay flat
(the graph the online solver re-solves does not grow with the drive).

Usage: python benchmarks/bench_online_flat.py [--duration 3600] [--variant cauchy_95]
       [--solver window|fixed_lag]

The drive is a generated suburban drive of ``--duration`` seconds at 1 Hz, declared in a
catalog of its own, and run as a user runs it: ``gnss_outliers.localize(DATASET, VARIANT)``
(``gnss-outliers localize --catalog FILE --dataset NAME --variant VARIANT``).
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

import gnss_outliers as go

CATALOG = """datasets:
  long_suburban:
    reader: synthetic
    description: a long generated suburban drive
    constellations: [G, E, C]
    options: {{preset: synthetic_suburban, settings: {{duration_s: {d}, rate_hz: 1, seed: 21}}}}
    sequences: {{all: [0.0, {d}]}}
"""


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=3600.0, help="drive length, s (1 Hz)")
    ap.add_argument("--variant", default="cauchy_95")
    ap.add_argument("--solver", default="window", choices=("window", "fixed_lag"))
    ap.add_argument("--block", type=float, default=300.0, help="report block, s")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as ws:
        cat = Path(ws) / "catalog.yaml"
        cat.write_text(CATALOG.format(d=a.duration))
        ds = go.load_dataset("long_suburban", catalog=cat, workspace=ws)
        obs = ds.observations
        print(f"drive: {obs['time_gps_s'].nunique()} epochs, {len(obs)} pseudoranges")
        t0 = time.perf_counter()
        res = go.localize(ds, a.variant, settings={"online_solver": a.solver})
        wall = time.perf_counter() - t0
    tr = res.trajectory
    tr = tr[tr["mode"] == "online"]
    t = tr["time_gps_s"].to_numpy() - tr["time_gps_s"].min()
    blk = (t // a.block).astype(int)
    print(f"{a.variant}, online solver {a.solver}: {wall:.1f} s wall")
    print(f"{'block':>12}{'ms/epoch':>10}{'p95 ms':>8}{'2-D mean m':>12}")
    ms_all = tr["solve_ms"].to_numpy()
    for b in np.unique(blk):
        sel = blk == b
        ms = ms_all[sel]
        print(f"{b * a.block:6.0f}-{(b + 1) * a.block:<5.0f}{ms.mean():10.2f}"
              f"{np.percentile(ms, 95):8.2f}{np.nanmean(tr['err2d_m'].to_numpy()[sel]):12.2f}")
    first, last = ms_all[blk == blk.min()].mean(), ms_all[blk == blk.max()].mean()
    print(f"last / first block: {last / first:.2f}")
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
