"""Throughput of TST ingest: RINEX read + nav read + preprocess + WLS (sat-epochs/s, memory).

Usage: python benchmarks/bench_ingest.py DATA_DIR   (DATA_DIR holds urbannav_hk_tst_20190428/)
or set GNSS_OUTLIERS_DATA.
"""

from __future__ import annotations

import os
import resource
import sys
import time
import tracemalloc
from pathlib import Path

from gnss_outliers.features.preprocess import preprocess_rinex
from gnss_outliers.features.readers.rinex_nav import read_rinex_nav
from gnss_outliers.features.readers.rinex_obs import read_rinex_obs
from gnss_outliers.features.wls import solve_wls


def main() -> None:
    root = Path(sys.argv[1] if len(sys.argv) > 1 else os.environ["GNSS_OUTLIERS_DATA"])
    d = root / "urbannav_hk_tst_20190428"
    repeats = 5
    times = {"read_obs": [], "read_nav": [], "preprocess": [], "wls": []}
    for k in range(repeats):
        if k == repeats - 1:
            tracemalloc.start()
        t = time.perf_counter()
        raw = read_rinex_obs(d / "COM3_190428_124409.obs", ["G", "C"])
        times["read_obs"].append(time.perf_counter() - t)
        t = time.perf_counter()
        nav = read_rinex_nav([d / "hksc1180.19n", d / "hksc1180.19b"])
        times["read_nav"].append(time.perf_counter() - t)
        t = time.perf_counter()
        obs, _ = preprocess_rinex(raw, nav)
        times["preprocess"].append(time.perf_counter() - t)
        t = time.perf_counter()
        wls, obs = solve_wls(obs)
        times["wls"].append(time.perf_counter() - t)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    best = {k: min(v) for k, v in times.items()}
    total = sum(best.values())
    n = len(obs)
    print(f"TST GPS+BeiDou: {n} sat-epochs, {len(wls)} epochs (best of {repeats})")
    for k, v in best.items():
        print(f"  {k:<11s} {1e3 * v:8.1f} ms")
    print(f"  total       {1e3 * total:8.1f} ms  ->  {n / total:,.0f} sat-epochs/s")
    print(f"  RINEX obs parse alone: {len(raw.data) / best['read_obs']:,.0f} records/s")
    print(f"  peak traced Python memory (one run): {peak / 2**20:.1f} MiB; "
          f"process max RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
