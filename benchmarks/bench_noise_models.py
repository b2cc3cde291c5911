"""Benchmark the pseudorange noise-model variants.

Two parts:

* ``isolation``: the per-epoch cost of each variant's ``factor_noise`` (+ ``observe``) alone,
  on a seeded synthetic stream (12 satellites, 30 % biased residuals), with as many
  ``factor_noise`` rounds per epoch as an iterative variant gets from the localizer.
* ``localize``: every variant through ``Localizer.run_batch`` and ``run_online`` on UrbanNav
  TST (GPS+BeiDou) and smartLoc Berlin (libRSF files): mean / p95 2-D error (ENU at the first
  ground-truth point, ground truth interpolated to the epochs) and ms per epoch.

Usage: python benchmarks/bench_noise_models.py [--part isolation|localize|both]
       [--data DIR (default: $GNSS_OUTLIERS_DATA)] [--datasets tst,berlin] [--modes batch,online]
       [--variants gaussian,cauchy_80,...]
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

from gnss_outliers.estimation.noise_models import EpochContext
from gnss_outliers.estimation.variants import VARIANT_NAMES, make_noise


def isolation(variants, n_epochs=600, n_sats=12, rounds=4, seed=0):
    rng = np.random.default_rng(seed)
    sv = [f"G{i:02d}" for i in range(n_sats)]
    sigma = rng.uniform(2.0, 15.0, n_sats)
    nlos = rng.random((n_epochs, n_sats)) < 0.3
    res = np.where(nlos, rng.normal(30.0, 15.0, (n_epochs, n_sats)),
                   rng.normal(0.0, 2.0, (n_epochs, n_sats)))
    print(f"## isolation: {n_epochs} epochs x {n_sats} satellites; iterative variants get "
          f"{rounds} factor_noise rounds per epoch")
    print(f"{'variant':<14} {'ms/epoch':>9} {'us/factor':>10}")
    for name in variants:
        nm = make_noise(name)
        k_rounds = rounds if nm.iterative else 1
        t0 = time.perf_counter()
        for k in range(n_epochs):
            ctx = EpochContext.of(sv, sigma, k=k, time_gps_s=float(k), motion_delta_m=5.0)
            r = None
            for _ in range(k_rounds):
                nm.factor_noise(ctx, r)
                r = res[k]
            nm.observe(ctx, res[k])
        dt = (time.perf_counter() - t0) / n_epochs * 1e3
        print(f"{name:<14} {dt:9.3f} {dt * 1e3 / (n_sats * k_rounds):10.2f}")


def _load(dataset: str, data: Path):
    from gnss_outliers.features.ingest import IngestSettings
    from gnss_outliers.features.preprocess import PreprocessSettings
    from gnss_outliers.features.readers import reader_spec

    if dataset == "tst":
        d = data / "urbannav_hk_tst_20190428"
        files = {"obs": d / "COM3_190428_124409.obs",
                 "nav": [d / "hksc1180.19n", d / "hksc1180.19b"],
                 "ground_truth": d / "groundTruth_TST.csv"}
        return reader_spec("rinex").load()(files, {}, IngestSettings(
            preprocess=PreprocessSettings(constellations=("G", "C"))))
    d = data / "smartloc_berlin_potsdamer_platz" / "librsf"
    spec = reader_spec("librsf")
    files = {"input": d / "Berlin_Potsdamer_Platz_Input.txt",
             "ground_truth": d / "Berlin_Potsdamer_Platz_GT.txt"}
    return spec.load()(files, spec.resolve_options({"t0_gps_s": 1149246641.7}),
                       IngestSettings())


def _err2d(traj, gt) -> np.ndarray:
    from gnss_outliers.features.geometry import ecef_to_enu

    t = traj["time_gps_s"].to_numpy()
    gt = gt.sort_values("time_gps_s")
    tg = gt["time_gps_s"].to_numpy()
    inside = (t >= tg[0]) & (t <= tg[-1])
    ref = gt[["x_m", "y_m", "z_m"]].to_numpy()
    g = np.column_stack([np.interp(t[inside], tg, ref[:, i]) for i in range(3)])
    est = traj[["x_m", "y_m", "z_m"]].to_numpy()[inside]
    enu_e = ecef_to_enu(est, ref[0])
    enu_g = ecef_to_enu(g, ref[0])
    return np.linalg.norm((enu_e - enu_g)[:, :2], axis=1)


def localize(variants, datasets, modes, data: Path):
    from gnss_outliers.estimation.localizer import Localizer, LocalizerSettings

    for ds in datasets:
        t0 = time.perf_counter()
        r = _load(ds, data)
        print(f"\n## {ds}: ingest {time.perf_counter() - t0:.1f} s, "
              f"{r.observations['time_gps_s'].nunique()} epochs, {len(r.observations)} rows")
        print(f"{'variant':<14} {'mode':<7} {'mean2d_m':>9} {'p95_m':>7} {'max_m':>8} "
              f"{'ms/epoch':>9} {'wall_s':>7} {'not ok':>6}")
        for name in variants:
            for mode in modes:
                loc = Localizer(make_noise(name), LocalizerSettings())
                t1 = time.perf_counter()
                try:
                    run = loc.run_batch if mode == "batch" else loc.run_online
                    traj = run(r.observations, r.odometry, r.wls)
                except Exception as exc:  # noqa: BLE001 - report and go on
                    print(f"{name:<14} {mode:<7} failed: {type(exc).__name__}: {str(exc)[:80]}")
                    continue
                wall = time.perf_counter() - t1
                e = _err2d(traj, r.ground_truth)
                bad = int((traj["status"] != "ok").sum())
                print(f"{name:<14} {mode:<7} {e.mean():9.2f} {np.percentile(e, 95):7.2f} "
                      f"{e.max():8.1f} {traj['solve_ms'].mean():9.2f} {wall:7.1f} {bad:6d}",
                      flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", default="both", choices=("isolation", "localize", "both"))
    ap.add_argument("--data", default=os.environ.get("GNSS_OUTLIERS_DATA"))
    ap.add_argument("--datasets", default="tst,berlin")
    ap.add_argument("--modes", default="batch,online")
    ap.add_argument("--variants", default=",".join(VARIANT_NAMES))
    a = ap.parse_args(argv)
    variants = [v for v in a.variants.split(",") if v]
    try:
        import torch  # noqa: F401 - only to pin its threads if something imported it
        torch.set_num_threads(1)
    except ImportError:
        pass
    if a.part in ("isolation", "both"):
        isolation(variants)
    if a.part in ("localize", "both"):
        if not a.data:
            print("no data directory: pass --data or set GNSS_OUTLIERS_DATA", file=sys.stderr)
            return 2
        localize(variants, a.datasets.split(","), a.modes.split(","), Path(a.data))
    print(f"\npeak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
