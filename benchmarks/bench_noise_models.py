"""Benchmark the pseudorange noise-model variants.

Two parts:

* ``isolation``: the per-epoch cost of each variant's ``factor_noise`` (+ ``observe``) alone,
  on a seeded synthetic stream (12 satellites, 30 % biased residuals), with as many
  ``factor_noise`` rounds per epoch as an iterative variant gets from the localizer.
* ``localize``: every variant through ``gnss_outliers.localize`` (what ``gnss-outliers
  localize`` runs), batch and online, on the catalog's UrbanNav TST (``urbannav_hk_tst``) and
  smartLoc Berlin (``smartloc_berlin``, the libRSF files): mean / p95 2-D error as the
  localize stage scores it, and ms per epoch.

Usage: python benchmarks/bench_noise_models.py [--part isolation|localize|both]
       [--data DIR (default: $GNSS_OUTLIERS_DATA)] [--datasets tst,berlin] [--modes batch,online]
       [--variants gaussian,cauchy_80,...]
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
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


#: the benchmark's dataset names -> catalog datasets
DATASETS = {"tst": "urbannav_hk_tst", "berlin": "smartloc_berlin"}


def localize(variants, datasets, modes, data: Path):
    """Every variant through ``gnss_outliers.localize`` (what ``gnss-outliers localize``
    runs; batch: ``online=False``), scored by the localize stage."""
    import gnss_outliers as go

    with tempfile.TemporaryDirectory() as workspace:
        for name in datasets:
            t0 = time.perf_counter()
            ds = go.load_dataset(DATASETS.get(name, name), data_dir=data, workspace=workspace)
            obs = ds.observations
            print(f"\n## {name}: ingest {time.perf_counter() - t0:.1f} s, "
                  f"{obs['time_gps_s'].nunique()} epochs, {len(obs)} rows")
            print(f"{'variant':<14} {'mode':<7} {'mean2d_m':>9} {'p95_m':>7} "
                  f"{'ms/epoch':>9} {'wall_s':>7} {'not ok':>6}")
            for variant in variants:
                for mode in modes:
                    t1 = time.perf_counter()
                    res = go.localize(ds, variant, online=(mode == "online"))
                    wall = time.perf_counter() - t1
                    r = res.summary["row"]
                    tr = res.trajectory
                    bad = int((tr.loc[tr["mode"] == mode, "status"] != "ok").sum())
                    print(f"{variant:<14} {mode:<7} {r['err2d_mean_m']:9.2f} "
                          f"{r['err2d_p95_m']:7.2f} {r['solve_ms_mean']:9.2f} {wall:7.1f} "
                          f"{bad:6d}", flush=True)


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
