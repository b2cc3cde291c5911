"""Streaming feature building at scale: throughput and peak memory against drive length.

Sizes are multiples of a base drive (default 10 min at 10 Hz): 1x, 4x, 16x (16x = 160 min,
about 2.7 h); ``--hours 10`` adds a 10-hour drive. Each size runs in a fresh process so that
its peak RSS (``ru_maxrss``) is its own. The drive is fed chunk by chunk (one base drive per
chunk) through WLS -> labels -> features -> one Parquet part per chunk:

- ``--source replay`` (default): one base drive is generated once and replayed, shifted in
  time, as every chunk (measures the feature path alone);
- ``--source generate``: every chunk is a fresh drive of its own seed (adds generation cost).

Expected: seconds grow linearly with the size, peak RSS stays flat.

    python benchmarks/bench_features_scale.py [--base-min 10] [--rate-hz 10] [--hours 10]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _one(n_chunks: int, base_min: float, rate_hz: float, source: str, out: Path) -> dict:
    import torch

    torch.set_num_threads(1)
    from gnss_outliers.features.schemas import FEATURES
    from gnss_outliers.features.streaming import StreamSettings, stream_features
    from gnss_outliers.features.synthetic.drive import generate_drive, settings_for
    from gnss_outliers.features.tables import read_manifest

    base_s = base_min * 60.0
    gen_s = 0.0

    def drive(seed):
        nonlocal gen_s
        t = time.perf_counter()
        obs = generate_drive(settings_for("synthetic_dense", duration_s=base_s,
                                          rate_hz=rate_hz, seed=seed)).observations
        gen_s += time.perf_counter() - t
        return obs

    base = drive(0) if source == "replay" else None
    span = base_s  # each chunk covers one base drive's length

    def chunks():
        for k in range(n_chunks):
            obs = base.copy() if base is not None else drive(k)
            obs["time_gps_s"] = obs["time_gps_s"] + k * span
            yield obs

    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    rep = stream_features(chunks(), out, "synthetic_dense",
                          StreamSettings(partition_cols=("dataset",)))
    wall = time.perf_counter() - t0
    feat_s = wall - (gen_s if source == "generate" else 0.0)
    m = read_manifest(out, FEATURES)
    return {"chunks": n_chunks, "hours": n_chunks * base_s / 3600.0,
            "sat_epochs": rep["rows_out"], "observations": rep["observations"],
            "wall_s": wall, "feature_s": feat_s, "generate_s": gen_s,
            "sat_epochs_per_s": rep["rows_out"] / feat_s,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "rss_after_first_drive_mb": rss_before / 1024.0,
            "parts": len(m["parts"]), "by_rule": rep["by_rule"],
            "seconds": rep["seconds"],
            "parquet_mb": sum((out / p["path"]).stat().st_size for p in m["parts"]) / 2**20}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base-min", type=float, default=10.0, help="1x drive length, minutes")
    ap.add_argument("--rate-hz", type=float, default=10.0)
    ap.add_argument("--multiples", default="1,4,16", help="comma-separated multiples of 1x")
    ap.add_argument("--hours", type=float, default=None, help="also run a drive this long")
    ap.add_argument("--source", choices=("replay", "generate"), default="replay")
    ap.add_argument("--one", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--out", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.one is not None:
        print(json.dumps(_one(a.one, a.base_min, a.rate_hz, a.source, Path(a.out))))
        return 0
    sizes = [int(x) for x in a.multiples.split(",") if x.strip()]
    if a.hours:
        sizes.append(int(np.ceil(a.hours * 60.0 / a.base_min)))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in sizes:
            cmd = [sys.executable, __file__, "--one", str(k), "--base-min", str(a.base_min),
                   "--rate-hz", str(a.rate_hz), "--source", a.source,
                   "--out", str(Path(tmp) / f"x{k}")]
            res = subprocess.run(cmd, capture_output=True, text=True, check=False)
            if res.returncode:
                print(res.stderr[-3000:], file=sys.stderr)
                return res.returncode
            rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
    print(f"streaming features, base {a.base_min:g} min at {a.rate_hz:g} Hz, "
          f"source={a.source}, one chunk per base drive")
    print(f"{'size':>5} {'hours':>6} {'sat-epochs':>11} {'feature s':>10} {'sat-ep/s':>9} "
          f"{'s per 1x':>9} {'peak RSS MB':>12} {'parquet MB':>11}")
    for r in rows:
        print(f"{r['chunks']:>4}x {r['hours']:>6.2f} {r['sat_epochs']:>11,d} "
              f"{r['feature_s']:>10.1f} {r['sat_epochs_per_s']:>9,.0f} "
              f"{r['feature_s'] / r['chunks']:>9.2f} {r['peak_rss_mb']:>12.0f} "
              f"{r['parquet_mb']:>11.1f}")
    r0 = rows[0]
    print("step seconds (largest size):",
          {k: round(v, 1) for k, v in rows[-1]["seconds"].items()},
          "| label rules:", rows[-1]["by_rule"],
          f"| RSS after the first drive: {r0['rss_after_first_drive_mb']:.0f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
