"""Reference solution on the real drives: solve time and pseudorange-error shares.

Usage: python benchmarks/bench_reference.py [DATA_DIR]   (default: $GNSS_OUTLIERS_DATA)
Prints, for UrbanNav TST (GPS+BeiDou) and smartLoc Berlin (libRSF files): epochs, pseudoranges,
batch and incremental solve time (ms per epoch), |pr_error| > 10 m / > 30 m shares, peak RSS.
"""

from __future__ import annotations

import os
import resource
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from gnss_outliers.estimation.reference import (ReferenceSettings, pseudorange_error,
                                                solve_reference)
from gnss_outliers.features.readers.librsf import read_librsf_gt, read_librsf_input
from gnss_outliers.features.preprocess import PreprocessSettings, preprocess_rinex
from gnss_outliers.features.readers.rinex_nav import read_rinex_nav
from gnss_outliers.features.readers.rinex_obs import read_rinex_obs
from gnss_outliers.features.readers.urbannav_gt import read_urbannav_gt
from gnss_outliers.features.wls import solve_wls

_CATALOG = Path(__file__).resolve().parents[1] / "configs" / "datasets.yaml"


def berlin_t0_gps_s() -> float:
    """libRSF t = 0 of smartLoc Berlin in GPS seconds (GPS week 1900, TOW 126641.7), from the
    dataset catalog."""
    with open(_CATALOG, encoding="utf-8") as f:
        return float(yaml.safe_load(f)["datasets"]["smartloc_berlin"]["options"]["t0_gps_s"])


def load_tst(data_dir: Path, constellations=("G", "C")):
    """(observations, ground_truth, odometry=None, wls) of UrbanNav TST."""
    d = data_dir / "urbannav_hk_tst_20190428"
    raw = read_rinex_obs(d / "COM3_190428_124409.obs", constellations=constellations)
    nav = read_rinex_nav([d / "hksc1180.19n", d / "hksc1180.19b"])
    obs = preprocess_rinex(raw, nav, PreprocessSettings(constellations=constellations))[0].frame()
    wls, obs = solve_wls(obs)
    gt = read_urbannav_gt(d / "groundTruth_TST.csv")
    return obs, gt, None, wls


def _load_librsf(folder: Path, stem: str):
    """(observations, ground_truth, odometry, wls) from ``<stem>_Input.txt`` / ``_GT.txt``."""
    t0 = berlin_t0_gps_s()
    obs, odo = read_librsf_input(folder / f"{stem}_Input.txt", t0)
    gt = read_librsf_gt(folder / f"{stem}_GT.txt", t0)
    wls, obs = solve_wls(obs)
    return obs, gt, odo, wls


def load_berlin(data_dir: Path):
    """(observations, ground_truth, odometry, wls) of smartLoc Berlin (libRSF files)."""
    return _load_librsf(data_dir / "smartloc_berlin_potsdamer_platz" / "librsf",
                        "Berlin_Potsdamer_Platz")


def main(argv):
    data_dir = Path(argv[1] if len(argv) > 1 else os.environ.get("GNSS_OUTLIERS_DATA", "."))
    for name, loader in (("TST G+C", load_tst), ("Berlin libRSF", load_berlin)):
        t0 = time.perf_counter()
        obs, gt, odo, wls = loader(data_dir)
        print(f"{name}: loaded in {time.perf_counter() - t0:.1f} s")
        for solver in ("batch", "incremental"):
            ref, info = solve_reference(obs, gt, odo, wls, ReferenceSettings(solver=solver))
            err = pseudorange_error(obs, ref)
            e = np.abs(err[np.isfinite(err)])
            print(f"  {solver:11s}: {info['n_epochs']} epochs, {info['n_pseudoranges']} "
                  f"pseudoranges, solve {info['solve_s']:.2f} s, {info['ms_per_epoch']:.2f} ms/"
                  f"epoch, clock resets {info['clock_jumps']}; |err|>10 m {np.mean(e > 10):.1%}, "
                  f">30 m {np.mean(e > 30):.1%}, >50 m {np.mean(e > 50):.1%}, "
                  f"median |err| {np.median(e):.2f} m")
            isb = [c for c in ref.columns if len(c) == 9 and c.startswith("clock_") and c != "clock_G_m"]
            for c in isb:
                print(f"    {c} - clock_G_m median {np.median(ref[c] - ref['clock_G_m']):.2f} m")
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main(sys.argv)
