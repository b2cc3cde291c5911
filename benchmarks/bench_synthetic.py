"""Synthetic urban drives: generation time of each preset's default drive, statistics of each
preset against the real Hong Kong TST figures, and throughput / peak memory of a one-hour
10 Hz dense drive.

Run: python benchmarks/bench_synthetic.py [--hour-rate HZ] [--skip-hour]
"""

from __future__ import annotations

import argparse
import json
import resource
import time

import numpy as np
import pandas as pd

from gnss_outliers.features.synthetic.drive import (PRESETS, drive_statistics, generate_drive,
                                                    settings_for)

# measured on the real UrbanNav TST drive (ground truth + per-epoch median clock; the C/N0
# and satellite counts from its RINEX file, GPS + BeiDou)
TST = {"nlos_fraction_paper_hk": 0.39, "sats_per_epoch_mean": 14.85,
       "cn0_all": {"median": 32.0, "p10": 22.0, "p90": 41.0},
       "frac_abs_error_gt_10m": 0.29, "frac_abs_error_gt_30m": 0.12,
       "frac_abs_error_gt_50m": 0.066,
       "mean_abs_error_m_cn0_15_20": 31.0, "mean_abs_error_m_cn0_40_45": 4.0}


def _q3(d, keys=("median", "p10", "p90")):
    return "/".join(f"{d.get(k, np.nan):.1f}" for k in keys)


def _row(name, st):
    e = st.get("abs_error_m", {})
    b = st.get("abs_error_by_cn0", {})
    return {
        "preset": name, "sats/epoch": round(st["sats_per_epoch_mean"], 2),
        "NLOS": round(st["nlos_fraction"], 3),
        "cn0 all med/p10/p90": _q3(st["cn0_all"]),
        "cn0 LOS": _q3(st.get("cn0_los", {})),
        "cn0 NLOS": _q3(st.get("cn0_nlos", {})),
        "|e| p50/p90/p95/p99": _q3(e, ("p50", "p90", "p95", "p99")),
        ">10m": round(st.get("frac_abs_error_gt_10m", np.nan), 3),
        ">30m": round(st.get("frac_abs_error_gt_30m", np.nan), 3),
        ">50m": round(st.get("frac_abs_error_gt_50m", np.nan), 3),
        "mean|e| 15-20": round(b.get("15-20", {}).get("mean_abs_error_m", np.nan), 1),
        "mean|e| 40-45": round(b.get("40-45", {}).get("mean_abs_error_m", np.nan), 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--hour-rate", type=float, default=10.0)
    ap.add_argument("--hour-s", type=float, default=3600.0)
    ap.add_argument("--skip-hour", action="store_true")
    ap.add_argument("--stats-s", type=float, default=600.0)
    args = ap.parse_args()

    print("== default drive per preset (generation time, s)")
    for p in PRESETS:
        s = settings_for(p)
        generate_drive(settings_for(p, duration_s=10))           # warm imports / caches
        t0 = time.perf_counter()
        d = generate_drive(s)
        dt = time.perf_counter() - t0
        print(f"{p:20s} {s.duration_s:.0f} s at {s.rate_hz:g} Hz: {dt:.3f} s, "
              f"{d.report['n_observations']} observations, {d.report['n_buildings']} buildings")

    print(f"\n== statistics, {args.stats_s:.0f} s x 3 seeds at 1 Hz per preset, against TST")
    rows = []
    for p in PRESETS:
        obs = []
        for seed in (0, 1, 2):
            o = generate_drive(settings_for(p, seed=seed, duration_s=args.stats_s)).observations
            obs.append(o.assign(time_gps_s=o["time_gps_s"] + 1e7 * seed))
        st = drive_statistics(pd.concat(obs, ignore_index=True))
        rows.append(_row(p, st))
        print(p, "mean |e| by C/N0:", json.dumps({k: round(v["mean_abs_error_m"], 1)
                                                 for k, v in st["abs_error_by_cn0"].items()}))
    print(pd.DataFrame(rows).to_string(index=False))
    print("TST:", json.dumps(TST))

    if not args.skip_hour:
        print(f"\n== dense drive, {args.hour_s:.0f} s at {args.hour_rate:g} Hz")
        s = settings_for("synthetic_dense", duration_s=args.hour_s, rate_hz=args.hour_rate)
        t0, c0 = time.perf_counter(), time.process_time()
        d = generate_drive(s)
        dt, cpu = time.perf_counter() - t0, time.process_time() - c0
        peak_gib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20
        r = d.report
        n_se = r["n_candidates_above_mask"]
        print(f"generation {dt:.1f} s wall, {cpu:.1f} s CPU; {n_se} sat-epochs above the mask "
              f"({n_se / dt:,.0f}/s); {r['n_observations']} observations "
              f"({r['n_observations'] / dt:,.0f}/s); {r['n_epochs']} epochs; "
              f"peak RSS {peak_gib:.2f} GiB")


if __name__ == "__main__":
    main()
