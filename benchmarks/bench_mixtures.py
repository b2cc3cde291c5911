"""The localizer's noise models against libRSF, in one run, through the command a user runs.

Usage: python benchmarks/bench_mixtures.py [--data DIR] [--drives TST,Berlin,...]
       [--variants gaussian,lcauchy_50,msm_vbi,...] [--librsf default,gauss,mm,mm_vbi_full_inc]
       [--peer PATH] [--batch] [--set NAME=VALUE ...] [--catalog FILE] [--json OUT]

Every row is ``gnss_outliers.localize(DATASET, VARIANT)`` -- what ``gnss-outliers localize
--dataset DATASET --variant VARIANT`` runs, with the catalog's loading, the default config's
ingest settings (its elevation mask) and the localize stage's scoring -- in a fresh
workspace: the drives are the catalog's datasets (TST: ``urbannav_hk_tst``; Berlin:
``smartloc_berlin`` and ``smartloc_berlin_rtklib``; the generated drives ``synthetic_dense``
and ``synthetic_suburban``, 600 s at 1 Hz; any other catalog name as it is, ``--catalog``
adds a user catalog). Per drive and variant: the online mean / p95 2-D error (the estimate
each epoch had in real time), the delayed one (each epoch when it left the solver's window),
optionally the batch mean, and the online cost per epoch (wall and this thread's CPU, ms).
``--set`` overrides a ``LocalizerSettings`` field (e.g. ``--set online_solver=fixed_lag``;
``--set odometry_noise.heading_q=1e-4`` for a field of the odometry noise), as
``localize(settings=...)`` and a config's ``stages.localize.localizer`` do.

On the Berlin files libRSF's own GNSS application runs in the same process tree, before
ours: ``PEER CONFIG INPUT GT OUT`` (default peer: ``<data dir>/../peers/librsf/run``), whose
printed mean 2-D error and ms per epoch go beside ours, with the ratio ours / libRSF. With
``--rtklib``, on every drive read from RINEX, RTKLIB's ``rnx2rtkp -p 0`` (single point, its
defaults, the catalog's constellations) on the same files, scored against the same truth
(mean 2-D error over the truth's epochs it solved, and the share it solved).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

import gnss_outliers as go
from gnss_outliers.estimation.evaluation import add_errors
from gnss_outliers.pipelines.reports import markdown_header, markdown_row

DEFAULT_VARIANTS = ("gaussian", "lcauchy_50", "gmm", "mhgmm", "mhgmm_mpma", "mm_vbi",
                    "msm_vbi")
#: the benchmark's drive names -> catalog datasets
DATASETS = {"TST": "urbannav_hk_tst", "Berlin": "smartloc_berlin",
            "Berlin RTKLIB": "smartloc_berlin_rtklib", "synthetic dense": "synthetic_dense",
            "synthetic suburban": "synthetic_suburban"}
LIBRSF_FILES = {"Berlin": ("librsf", "Berlin_Potsdamer_Platz"),
                "Berlin RTKLIB": ("librsf_rtklib", "Berlin_Potsdamer_Platz_RTK")}
_PEER_LINE = re.compile(r"2-D mean ([0-9.]+) m.*?p95 ([0-9.]+) m.*?\(([0-9.]+) ms/epoch\)")


def bench_row(drive: str, variant: str, summary: dict) -> dict:
    """The benchmark row of one ``localize`` summary (online mode; batch when it ran)."""
    overall = summary["sequences"]["overall"]
    row = {"drive": drive, "dataset": summary["dataset"], "variant": variant,
           "mean": summary["row"]["err2d_mean_m"], "p95": summary["row"]["err2d_p95_m"],
           "delayed": overall["online_smoothed_err2d_mean_m"],
           "ms": summary["row"]["solve_ms_mean"], "cpu_ms": summary["cpu_ms_per_epoch"],
           "diverged": summary["row"]["diverged_epochs"]}
    if "err2d_mean_m" in overall:
        row["batch"] = overall["err2d_mean_m"]
    return row


def run_rtklib(ds, data_dir: Path) -> dict | None:
    """RTKLIB single point (``rnx2rtkp -p 0``) on a RINEX drive of the catalog, scored as
    ``localize`` scores ours: mean / p95 2-D error over the truth's epochs it solved, the
    share of those it solved, ms per epoch; None for a drive not read from RINEX."""
    files = ds.entry.files
    if "obs" not in files or "nav" not in files:
        return None
    navs = files["nav"] if isinstance(files["nav"], list) else [files["nav"]]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "rtklib.pos"
        t0 = time.perf_counter()
        subprocess.run(["rnx2rtkp", "-p", "0", "-sys", ",".join(ds.entry.constellations),
                        "-e", "-o", str(out), str(data_dir / files["obs"]),
                        *(str(data_dir / n) for n in navs)], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        rows = [ln.split() for ln in out.read_text().splitlines()
                if ln.strip() and not ln.startswith("%")]
    a = np.array([[float(v) for v in r[:5]] for r in rows]).reshape(-1, 5)
    traj = pd.DataFrame({"time_gps_s": a[:, 0] * 604800.0 + a[:, 1], "x_m": a[:, 2],
                         "y_m": a[:, 3], "z_m": a[:, 4]})
    gt = ds.ground_truth
    err = add_errors(traj, gt)["err2d_m"].to_numpy()
    ours = add_errors(pd.DataFrame({"time_gps_s": ds.wls["time_gps_s"], "x_m": 0.0,
                                    "y_m": 0.0, "z_m": 0.0}), gt)["err2d_m"]
    covered = int(np.isfinite(ours).sum())  # the drive's epochs the truth covers
    e = err[np.isfinite(err)]
    return {"mean": float(e.mean()), "p95": float(np.percentile(e, 95)),
            "availability": len(e) / max(covered, 1), "ms": 1e3 * wall / max(len(a), 1)}


def librsf_runner(data_dir: Path, given: str | None = None) -> Path:
    """libRSF's run script: ``given``, else ``<data dir>/../peers/librsf/run``."""
    return Path(given) if given else Path(data_dir).parent / "peers" / "librsf" / "run"


def run_peer(peer: Path, config: str, data_dir: Path, drive: str) -> dict:
    """libRSF's GNSS application on a drive's libRSF files: mean / p95 2-D error, ms/epoch."""
    folder, stem = LIBRSF_FILES[drive]
    d = data_dir / "smartloc_berlin_potsdamer_platz" / folder
    with tempfile.TemporaryDirectory() as tmp:
        out = subprocess.run([str(peer), config, str(d / f"{stem}_Input.txt"),
                              str(d / f"{stem}_GT.txt"), str(Path(tmp) / "out.txt")],
                             capture_output=True, text=True)
    m = _PEER_LINE.search(out.stdout)
    if out.returncode != 0 or m is None:
        return {"error": (out.stderr or out.stdout).strip()[-200:]}
    return {"mean": float(m.group(1)), "p95": float(m.group(2)), "ms": float(m.group(3))}


def parse_settings(pairs: list[str]) -> dict:
    """``NAME=VALUE`` overrides of ``LocalizerSettings`` (VALUE as JSON where it parses;
    ``odometry_noise.FIELD`` names a field of its ``OdometryNoise``)."""
    out = {}
    for pair in pairs:
        key, _, value = pair.partition("=")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=os.environ.get("GNSS_OUTLIERS_DATA", "."))
    ap.add_argument("--drives", default="TST,Berlin,Berlin RTKLIB,synthetic dense,"
                                        "synthetic suburban")
    ap.add_argument("--variants", default=",".join(DEFAULT_VARIANTS))
    ap.add_argument("--librsf", default="default,gauss,mm,mm_vbi_full_inc",
                    help="libRSF configs to run on the Berlin files ('' for none)")
    ap.add_argument("--peer", default=None, help="libRSF run script")
    ap.add_argument("--batch", action="store_true", help="also the batch solution")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument("--rtklib", action="store_true",
                    help="RTKLIB single point beside ours on every drive read from RINEX")
    ap.add_argument("--catalog", default=None, help="a user catalog (more datasets)")
    ap.add_argument("--json", default=None, help="write the rows here")
    a = ap.parse_args(argv)
    data_dir = Path(a.data)
    peer = librsf_runner(data_dir, a.peer)
    names = [n for n in a.drives.split(",") if n]
    overrides = parse_settings(a.set)
    rows = []
    with tempfile.TemporaryDirectory() as workspace:
        for name in names:
            if name in LIBRSF_FILES:
                for cfg in [c for c in a.librsf.split(",") if c]:
                    t0 = time.perf_counter()
                    r = run_peer(peer, cfg, data_dir, name)
                    rows.append({"drive": name, "variant": f"libRSF {cfg}", **r})
                    print(f"{name} libRSF {cfg}: {r} ({time.perf_counter() - t0:.0f} s)",
                          flush=True)
            ds = go.load_dataset(DATASETS.get(name, name), catalog=a.catalog,
                                 data_dir=data_dir, workspace=workspace)
            peer_row = run_rtklib(ds, data_dir) if a.rtklib else None
            if peer_row is not None:
                rows.append({"drive": name, "variant": "RTKLIB single point", **peer_row})
                print(f"{name} RTKLIB single point: {peer_row}", flush=True)
            for v in [x for x in a.variants.split(",") if x]:
                t0 = time.perf_counter()
                res = go.localize(ds, v, settings=overrides, batch=a.batch)
                wall = time.perf_counter() - t0
                row = bench_row(name, v, res.summary)
                rows.append(row)
                print(f"{name} {v}: online {row['mean']:.2f} m (p95 {row['p95']:.2f}), "
                      f"delayed {row['delayed']:.2f}"
                      + (f", batch {row['batch']:.2f}" if a.batch else "")
                      + f"; {row['ms']:.2f} ms/epoch wall, {row['cpu_ms']:.2f} CPU; "
                      f"{wall:.1f} s", flush=True)
    print(f"\nsettings: LocalizerSettings defaults{' + ' + str(overrides) if overrides else ''}")
    print("\n" + markdown_header(["drive", "variant", "online mean", "online p95", "delayed mean",
                                  *(["batch mean"] if a.batch else []), "ms / epoch (wall)",
                                  "CPU ms", "vs libRSF default"]))
    peer_mean = {r["drive"]: r.get("mean") for r in rows if r["variant"] == "libRSF default"}
    for r in rows:
        ref = peer_mean.get(r["drive"])
        ratio = f"{r['mean'] / ref:.2f}" if ref and "mean" in r else ""
        if r["variant"] == "RTKLIB single point":
            print(markdown_row([r["drive"], f"RTKLIB single point ({r['availability']:.1%} "
                                "of the truth's epochs)", r["mean"], r["p95"], "",
                                *([""] if a.batch else []), r["ms"], "", ""]))
            continue
        if r["variant"].startswith("libRSF"):
            if "error" in r:
                print(markdown_row([r["drive"], r["variant"], f"failed: {r['error'][:60]}"]))
                continue
            print(markdown_row([r["drive"], r["variant"], r["mean"], r["p95"], "",
                                *([""] if a.batch else []), f"{r['ms']:.1f}", "", ratio]))
            continue
        print(markdown_row([r["drive"], r["variant"], r["mean"], r["p95"], r["delayed"],
                            *([r["batch"]] if a.batch else []), r["ms"], r["cpu_ms"], ratio]))
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
