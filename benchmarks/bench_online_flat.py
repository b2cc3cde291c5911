"""Online localizer cost over a long drive: ms per epoch per 5-minute block must stay flat
with the fixed-lag smoother (the graph inside the window does not grow with the drive).

Usage: python benchmarks/bench_online_flat.py [--duration 3600] [--variant cauchy_95]
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=3600.0, help="drive length, s (1 Hz)")
    ap.add_argument("--variant", default="cauchy_95")
    ap.add_argument("--block", type=float, default=300.0, help="report block, s")
    a = ap.parse_args()
    import torch
    torch.set_num_threads(1)
    from gnss_outliers.estimation.localizer import Localizer, LocalizerSettings
    from gnss_outliers.estimation.evaluation import add_errors
    from gnss_outliers.estimation.variants import make_noise
    from gnss_outliers.features.synthetic.drive import generate_drive, settings_for
    from gnss_outliers.features.wls import solve_wls

    t0 = time.perf_counter()
    d = generate_drive(settings_for("synthetic_suburban", duration_s=a.duration, seed=21))
    wls, obs = solve_wls(d.observations)
    print(f"drive: {obs['time_gps_s'].nunique()} epochs, {len(obs)} pseudoranges "
          f"(generated in {time.perf_counter() - t0:.1f} s)")
    loc = Localizer(make_noise(a.variant), LocalizerSettings())
    t0 = time.perf_counter()
    tr = loc.run_online(obs, d.odometry, wls)
    wall = time.perf_counter() - t0
    tr = add_errors(tr, d.ground_truth)
    t = tr["time_gps_s"].to_numpy() - tr["time_gps_s"].min()
    blk = (t // a.block).astype(int)
    print(f"{a.variant}, fixed lag {LocalizerSettings().fixed_lag_s:g} s: {wall:.1f} s wall")
    print(f"{'block':>12}{'ms/epoch':>10}{'p95 ms':>8}{'2-D mean m':>12}")
    for b in np.unique(blk):
        sel = blk == b
        ms = tr["solve_ms"].to_numpy()[sel]
        print(f"{b * a.block:6.0f}-{(b + 1) * a.block:<5.0f}{ms.mean():10.2f}"
              f"{np.percentile(ms, 95):8.2f}{np.nanmean(tr['err2d_m'].to_numpy()[sel]):12.2f}")
    first, last = tr["solve_ms"][blk == blk.min()].mean(), tr["solve_ms"][blk == blk.max()].mean()
    print(f"last / first block: {last / first:.2f}")
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
