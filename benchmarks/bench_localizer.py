"""Localizer on the real drives: batch and online 2-D error and ms per epoch.

Usage: python benchmarks/bench_localizer.py [DATA_DIR] [VARIANT ...]  (default: gaussian,
cauchy_95, gm_90, lcauchy_80, lcauchy_50; variants from ``estimation.variants.make_noise``).
TST: GNSS only, scored where ground truth exists (485 of 1760 epochs, 5 s margin); Berlin
(libRSF and RTKLIB preprocessing): with odometry.
Online cost is printed as wall ms per epoch and as this thread's CPU ms per epoch (the latter
is free of other processes' load on a shared machine).
"""

from __future__ import annotations

import os
import resource
import sys
import time
from pathlib import Path

import pandas as pd
from bench_reference import localizer_drives

from gnss_outliers.estimation.evaluation import summarize
from gnss_outliers.estimation.localizer import Localizer, LocalizerSettings
from gnss_outliers.estimation.variants import make_noise
from gnss_outliers.pipelines.reports import markdown_header, markdown_row


def main(argv):
    data_dir = Path(argv[1] if len(argv) > 1 else os.environ.get("GNSS_OUTLIERS_DATA", "."))
    variants = argv[2:] or ["gaussian", "cauchy_95", "gm_90", "lcauchy_80", "lcauchy_50"]
    rows = []
    for name, obs, gt, odo, wls, use_odo in localizer_drives(data_dir):
        for v in variants:
            loc = Localizer(make_noise(v), LocalizerSettings(use_odometry=use_odo))
            a = time.perf_counter()
            tb = loc.run_batch(obs, odo, wls)
            b = time.perf_counter()
            ev_b = [e for e in loc.events if e["event"] != "fault"]
            to = loc.run_online(obs, odo, wls)
            cpu = loc.last_cpu_ms
            ev_o = [e for e in loc.events if e["event"] != "fault"]
            s = summarize(pd.concat([tb, to]), gt)["overall"]
            rows.append((name, v, s, cpu, b - a, len(tb)))
            print(f"{name} {v}: batch {s['err2d_mean_m']:.2f} m mean / {s['err2d_p95_m']:.2f} p95"
                  f" ({b - a:.1f} s); online {s['online_err2d_mean_m']:.2f} / "
                  f"{s['online_err2d_p95_m']:.2f} p95, smoothed "
                  f"{s['online_smoothed_err2d_mean_m']:.2f}; wall {s['online_solve_ms_mean']:.2f}"
                  f" +- {s['online_solve_ms_std']:.2f} ms/epoch, CPU {cpu.mean():.2f} +- "
                  f"{cpu.std():.2f} ms/epoch; epochs {len(tb)}, availability "
                  f"{s['online_availability']:.3f}, diverged {s['online_diverged_epochs']}, "
                  f"bridged {s['online_bridged_epochs']}", flush=True)
            print(f"    events batch {ev_b[:4]} online {ev_o[:4]}", flush=True)
    print("\n" + markdown_header(["dataset", "variant", "batch mean", "batch p95",
                                  "online mean", "online p95", "online wall ms/epoch",
                                  "online CPU ms/epoch"]))
    for name, v, s, cpu, _, _ in rows:
        print(markdown_row([name, v, s["err2d_mean_m"], s["err2d_p95_m"],
                            s["online_err2d_mean_m"], s["online_err2d_p95_m"],
                            f"{s['online_solve_ms_mean']:.2f} ± {s['online_solve_ms_std']:.2f}",
                            f"{cpu.mean():.2f} ± {cpu.std():.2f}"]))
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main(sys.argv)
