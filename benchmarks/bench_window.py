"""Online solvers on the real drives: fixed-lag smoothing vs the sliding-window re-solve.

Usage: python benchmarks/bench_window.py [DATA_DIR] [VARIANT ...]  (default: cauchy_90,
lcauchy_80, lcauchy_50, mhgmm_mpma); ``--sweep`` instead: the one-sided Cauchy 50 % on the
Berlin files at windows of 5, 10 and 30 s (error against cost).

For each drive and variant: the online 2-D error (mean, p95), the error of each epoch's
estimate when it left the window ("delayed": the fixed lag's 8 epochs, the window's 30 s),
wall and CPU ms per epoch. Same loaders and scoring as
``bench_localizer.py`` (TST without, Berlin with odometry).

Then an oracle on the Berlin files: Gaussian pseudoranges with every one more than 10 m off
left out, the error taken from the ground truth (Sagnac term included, receiver clock as the
25 % quantile per constellation and epoch) -- what perfect outlier exclusion would give
online with this graph.
"""

from __future__ import annotations

import os
import resource
import sys
import time
from pathlib import Path

import numpy as np
from bench_reference import localizer_drives

from gnss_outliers.estimation.evaluation import summarize
from gnss_outliers.estimation.localizer import Localizer, LocalizerSettings
from gnss_outliers.estimation.variants import make_noise
from gnss_outliers.features.geometry import sagnac_m
from gnss_outliers.pipelines.reports import markdown_header, markdown_row


def oracle_exclusion(obs, gt, bound_m: float = 10.0) -> np.ndarray:
    """True for pseudoranges more than ``bound_m`` off the ground truth (see module doc)."""
    t = obs["time_gps_s"].to_numpy()
    rx = np.column_stack([np.interp(t, gt["time_gps_s"], gt[c]) for c in ("x_m", "y_m", "z_m")])
    sv = obs[["x_sv_m", "y_sv_m", "z_sv_m"]].to_numpy()
    e = obs["pseudorange_m"] - np.linalg.norm(sv - rx, axis=1) - sagnac_m(rx, sv)
    e = e - e.groupby([obs["time_gps_s"], obs["gnss"]]).transform(lambda x: x.quantile(0.25))
    return np.abs(e.to_numpy()) > bound_m


def sweep(data_dir: Path) -> None:
    print(markdown_header(["drive", "window s", "online mean", "delayed mean", "ms / epoch"]))
    for name, obs, gt, odo, wls, use_odo in localizer_drives(data_dir):
        if not use_odo:
            continue
        for w in (5.0, 10.0, 30.0):
            loc = Localizer(make_noise("lcauchy_50"),
                            LocalizerSettings(online_solver="window", window_s=w))
            s = summarize(loc.run_online(obs, odo, wls), gt)["overall"]
            print(markdown_row([name, f"{w:g}", s["online_err2d_mean_m"],
                                s["online_smoothed_err2d_mean_m"],
                                f"{s['online_solve_ms_mean']:.2f} ± "
                                f"{s['online_solve_ms_std']:.2f}"]), flush=True)


def main(argv):
    args = [a for a in argv[1:] if a != "--sweep"]
    data_dir = Path(args[0] if args else os.environ.get("GNSS_OUTLIERS_DATA", "."))
    if "--sweep" in argv:
        return sweep(data_dir)
    variants = args[1:] or ["cauchy_90", "lcauchy_80", "lcauchy_50", "mhgmm_mpma"]
    rows = []
    for name, obs, gt, odo, wls, use_odo in localizer_drives(data_dir):
        for v in variants:
            for solver in ("fixed_lag", "window"):
                loc = Localizer(make_noise(v), LocalizerSettings(use_odometry=use_odo,
                                                                 online_solver=solver))
                a = time.perf_counter()
                tr = loc.run_online(obs, odo, wls)
                wall = time.perf_counter() - a
                s = summarize(tr, gt)["overall"]
                cpu = loc.last_cpu_ms
                rows.append((name, v, solver, s, cpu))
                print(f"{name} {v} {solver}: online {s['online_err2d_mean_m']:.2f} m "
                      f"(p95 {s['online_err2d_p95_m']:.2f}), delayed "
                      f"{s['online_smoothed_err2d_mean_m']:.2f}; {s['online_solve_ms_mean']:.2f}"
                      f" +- {s['online_solve_ms_std']:.2f} ms/epoch wall, CPU {cpu.mean():.2f};"
                      f" {wall:.1f} s, diverged {s['online_diverged_epochs']}", flush=True)
        if use_odo:
            cut = obs.assign(exclude=oracle_exclusion(obs, gt))
            for solver in ("fixed_lag", "window"):
                loc = Localizer(make_noise("gaussian"), LocalizerSettings(online_solver=solver))
                s = summarize(loc.run_online(cut, odo, wls), gt)["overall"]
                rows.append((name, "oracle: error > 10 m out, gaussian", solver, s,
                             loc.last_cpu_ms))
                print(f"{name} oracle {solver}: online {s['online_err2d_mean_m']:.2f} m, delayed"
                      f" {s['online_smoothed_err2d_mean_m']:.2f}", flush=True)
    print("\n" + markdown_header(["drive", "variant", "solver", "online mean", "online p95",
                                  "delayed mean", "wall ms/epoch", "CPU ms/epoch"]))
    for name, v, solver, s, cpu in rows:
        print(markdown_row([name, v, solver, s["online_err2d_mean_m"], s["online_err2d_p95_m"],
                            s["online_smoothed_err2d_mean_m"],
                            f"{s['online_solve_ms_mean']:.2f} ± {s['online_solve_ms_std']:.2f}",
                            float(cpu.mean())]))
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main(sys.argv)
