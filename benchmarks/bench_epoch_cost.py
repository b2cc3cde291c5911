"""What one online epoch of the default localizer costs, beside libRSF's on the same files.

Every row is ``gnss_outliers.localize(DATASET)`` -- the default variant and solver, online,
what ``gnss-outliers localize --dataset DATASET`` runs -- in a fresh workspace, on TST 2019 and
the three Berlin drives (libRSF files, RTKLIB files, the raw RINEX). Each drive runs
``--repeats`` times and the medians are printed: this thread's CPU ms per epoch (free of other
processes' load) and wall ms per epoch, with the 2-D error. With ``--librsf`` libRSF's own
GNSS application runs its default configuration on both Berlin file sets in the same run
(wall ms per epoch, as it reports it), once per drive (it takes minutes), right after our
first run of that drive. Run it on an idle machine: a second job on the same cores roughly
doubles every wall figure.

Usage: python benchmarks/bench_epoch_cost.py [--repeats 3] [--librsf] [--peer PATH]
(needs $GNSS_OUTLIERS_DATA; the peer defaults to ``<data dir>/../peers/librsf/run``)
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
from pathlib import Path

import gnss_outliers as go
from bench_mixtures import librsf_runner, run_peer
from gnss_outliers.pipelines.reports import markdown_header, markdown_row

#: drive -> catalog dataset; the Berlin file sets libRSF reads by the same drive names
DRIVES = {"TST": "urbannav_hk_tst", "Berlin": "smartloc_berlin",
          "Berlin RTKLIB": "smartloc_berlin_rtklib", "Berlin raw": "smartloc_berlin_full"}
PEER_DRIVES = ("Berlin", "Berlin RTKLIB")


def ours(dataset: str, data_dir: Path) -> dict:
    with tempfile.TemporaryDirectory() as workspace:
        ds = go.load_dataset(dataset, data_dir=data_dir, workspace=workspace)
        s = go.localize(ds).summary
    return {"variant": s["variant"], "cpu_ms": s["cpu_ms_per_epoch"],
            "wall_ms": s["row"]["solve_ms_mean"], "mean": s["row"]["err2d_mean_m"]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--librsf", action="store_true", help="run libRSF's default as the peer")
    ap.add_argument("--peer", default=None)
    a = ap.parse_args()
    data_dir = Path(os.environ["GNSS_OUTLIERS_DATA"])
    peer = librsf_runner(data_dir, a.peer)
    runs: dict[str, list[dict]] = {d: [] for d in DRIVES}
    peer_runs: dict[str, list[dict]] = {d: [] for d in PEER_DRIVES}
    for rep in range(a.repeats):
        for drive, dataset in DRIVES.items():
            r = ours(dataset, data_dir)
            runs[drive].append(r)
            print(f"{rep + 1}/{a.repeats} {drive} {r['variant']}: {r['cpu_ms']:.2f} CPU ms, "
                  f"{r['wall_ms']:.2f} wall ms per epoch, {r['mean']:.2f} m", flush=True)
            if a.librsf and rep == 0 and drive in PEER_DRIVES:
                p = run_peer(peer, "default", data_dir, drive)
                if "error" in p:
                    raise SystemExit(f"libRSF on {drive}: {p['error']}")
                peer_runs[drive].append(p)
                print(f"{rep + 1}/{a.repeats} {drive} libRSF default: {p['ms']:.1f} ms per "
                      f"epoch, {p['mean']:.2f} m", flush=True)
    med = statistics.median
    print(f"\nmedians of {a.repeats} runs, online, default settings")
    print(markdown_header(["drive", "variant", "CPU ms / epoch", "wall ms / epoch",
                           "2-D mean (m)", "libRSF wall ms / epoch", "libRSF 2-D mean (m)",
                           "libRSF / ours (wall)"]))
    for drive, rs in runs.items():
        wall = med(r["wall_ms"] for r in rs)
        row = [drive, rs[0]["variant"], med(r["cpu_ms"] for r in rs), wall,
               med(r["mean"] for r in rs)]
        ps = peer_runs.get(drive, [])
        if ps:
            p_ms = med(p["ms"] for p in ps)
            row += [p_ms, med(p["mean"] for p in ps), p_ms / wall]
        else:
            row += [None, None, None]
        print(markdown_row(row))


if __name__ == "__main__":
    main()
