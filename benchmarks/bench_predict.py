"""A pretrained predictor on a long unlabelled drive, end to end: ``gnss-outliers predict`` on
a one-hour generated drive at 10 Hz written as RINEX (observations and broadcast navigation
only: no ground truth, no labels, so no reference solution), as a user's own catalog entry.

Usage: python benchmarks/bench_predict.py [--duration 3600] [--rate 10] [--model REF]
Prints the drive's size, the whole command's wall time (process start to exit: imports,
RINEX reading, WLS, the invariant features, the ONNX model, writing Parquet) and its peak
memory (the largest process), against the aim of 30 s and 1 GiB for an hour at 10 Hz.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from gnss_outliers.features.synthetic.drive import export_rinex, generate_drive, settings_for


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=3600.0, help="drive length, s")
    ap.add_argument("--rate", type=float, default=10.0, help="epochs per second")
    ap.add_argument("--model", default="pretrained:default")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as td:
        root = Path(td)
        t0 = time.perf_counter()
        drive = generate_drive(settings_for("synthetic_suburban", duration_s=a.duration,
                                            rate_hz=a.rate, seed=31))
        export_rinex(drive, root / "long.obs", root / "long.nav")
        n_epochs = drive.observations["time_gps_s"].nunique()
        print(f"drive: {a.duration:.0f} s at {a.rate:g} Hz, {n_epochs} epochs, "
              f"{len(drive.observations)} pseudoranges, RINEX "
              f"{(root / 'long.obs').stat().st_size / 2**20:.0f} MiB (written in "
              f"{time.perf_counter() - t0:.1f} s)")
        (root / "cat.yaml").write_text(
            "datasets:\n  long_drive:\n    reader: rinex\n"
            "    files: {obs: long.obs, nav: [long.nav]}\n    constellations: [G, E, C]\n")
        cmd = [sys.executable, "-m", "gnss_outliers.pipelines.cli", "predict",
               "--catalog", str(root / "cat.yaml"), "--data-dir", str(root),
               "--dataset", "long_drive", "--model", a.model, "--workspace", str(root / "ws"),
               "--out", str(root / "pred")]
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ})
        wall = time.perf_counter() - t0
        peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        if r.returncode:
            print(r.stderr[-2000:])
            return r.returncode
        print(f"predict {a.model}: {wall:.1f} s end to end (aim <= 30 s), peak memory "
              f"{peak:.0f} MiB (aim <= 1024 MiB)")
        print(r.stdout.strip()[:400].replace("\n", " "))
    return 0


if __name__ == "__main__":
    sys.exit(main())
