"""Reader throughput on the real files (rows per second, best of N) and, on the two raw-RINEX
drives new here (smartLoc Berlin GPS+GLONASS, the Pixel 5 phone), our whole ingest (read,
orbits, corrections, WLS) beside RTKLIB's ``rnx2rtkp`` single point on the same files, with
both scored against the truth (2-D, availability over the truth's epochs).

    python benchmarks/bench_readers.py [--repeats 5] [--no-peer]

Needs $GNSS_OUTLIERS_DATA; the peer runs when ``rnx2rtkp`` is on the PATH
(``apt-get install rtklib``).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from gnss_outliers.features.geometry import ecef_to_enu
from gnss_outliers.features.ingest import IngestSettings
from gnss_outliers.features.preprocess import PreprocessSettings
from gnss_outliers.features.readers import reader_spec
from gnss_outliers.features.readers.gsdc import read_gsdc_truth, read_span_gga
from gnss_outliers.features.readers.librsf import read_librsf_input
from gnss_outliers.features.readers.rinex_nav import read_rinex_nav
from gnss_outliers.features.readers.rinex_obs import read_rinex_obs
from gnss_outliers.features.readers.smartloc_raw import (read_odometry, read_posllh,
                                                         read_rawx)
from gnss_outliers.features.readers.sp3 import read_sp3
from gnss_outliers.features.readers.urbannav2021 import read_urbannav2021
from gnss_outliers.features.readers.urbannav_gt import read_urbannav_gt, read_urbannav_span
from gnss_outliers.pipelines.reports import markdown_header, markdown_row


def _rows(x) -> int:
    """Rows a reader returned: a table, the first of a tuple, or a parsed file's tables."""
    if isinstance(x, tuple):
        x = x[0]
    if hasattr(x, "glonass"):                    # navigation: Keplerian + GLONASS records
        return len(x.table) + len(x.glonass)
    return len(x.table) if hasattr(x, "table") else len(x)


def reader_cases(d: Path) -> list[tuple[str, str, object]]:
    b = d / "smartloc_berlin_potsdamer_platz"
    hk = d / "urbannav_hk_2021_labelled"
    px = d / "gsdc2021_mtv_pixel5"
    tst = d / "urbannav_hk_tst_20190428"
    gsdc_truth = read_gsdc_truth(px / "ground_truth.csv")
    return [
        ("RINEX 3.03 obs (TST 2019)", "records",
         lambda: read_rinex_obs(tst / "COM3_190428_124409.obs")),
        ("RINEX 2.11 obs (Berlin)", "records",
         lambda: read_rinex_obs(b / "rinex" / "Berlin_Potsdamer_Platz.obs")),
        ("RINEX 3.03 obs (Pixel 5)", "records",
         lambda: read_rinex_obs(px / "Pixel5_GnssLog.21o")),
        ("RINEX 2 GPS + GLONASS nav (Berlin)", "records",
         lambda: read_rinex_nav([b / "rinex" / "brdc1580.16n", b / "rinex" / "brdc1580.16g"])),
        ("RINEX 3.03 mixed nav (Berlin)", "records",
         lambda: read_rinex_nav(b / "rinex" / "BRDC00WRD_U_20161580000_01D_MN.rnx")),
        ("SP3-c (GFZ, one day)", "positions", lambda: read_sp3(b / "rinex" / "gbm19001.sp3")),
        ("smartLoc RXM-RAWX labels", "rows",
         lambda: read_rawx(b / "raw_full" / "RXM-RAWX_CLEANED.csv", 1900)),
        ("smartLoc NAV-POSLLH truth", "rows", lambda: read_posllh(b / "raw_full" / "NAV-POSLLH.csv")),
        ("smartLoc VELOCITY + YAWRATE", "rows",
         lambda: read_odometry(b / "raw_full" / "VELOCITY.csv", b / "raw_full" / "YAWRATE.csv",
                               0.05, 0.002)),
        ("libRSF input (Berlin)", "rows",
         lambda: read_librsf_input(b / "librsf" / "Berlin_Potsdamer_Platz_Input.txt",
                                   1149246641.7, rx_xyz=(3783000.0, 899000.0, 5036000.0))),
        ("UrbanNav 2021 table (WP u-blox)", "rows",
         lambda: read_urbannav2021(hk / "csv" / "WP_ublox.csv", 2158)),
        ("UrbanNav 2021 table (MK NovAtel)", "rows",
         lambda: read_urbannav2021(hk / "csv" / "MK_novatel.csv", 2158)),
        ("UrbanNav 2021 SPAN truth (WP)", "rows",
         lambda: read_urbannav_span(hk / "ground_truth" / "UrbanNav_whampoa.txt")),
        ("UrbanNav 2019 truth CSV (TST)", "rows",
         lambda: read_urbannav_gt(tst / "groundTruth_TST.csv")),
        ("GSDC truth CSV (Pixel 5)", "rows", lambda: read_gsdc_truth(px / "ground_truth.csv")),
        ("GSDC SPAN 10 Hz (Pixel 5)", "rows",
         lambda: read_span_gga(px / "SPAN_Pixel5_10Hz.csv", gsdc_truth)),
    ]


def time_readers(d: Path, repeats: int) -> None:
    print(f"Readers on the real files (best of {repeats}; rows per second of the reader alone)")
    print(markdown_header(["reader", "rows", "ms", "rows/s", "unit"]))
    for name, unit, fn in reader_cases(d):
        best, n = np.inf, 0
        for _ in range(repeats):
            t = time.perf_counter()
            out = fn()
            best = min(best, time.perf_counter() - t)
            n = _rows(out)
        print(markdown_row([name, f"{n:,}", f"{1e3 * best:.1f}", f"{n / best:,.0f}", unit]))


def _score(times, xyz, truth: pd.DataFrame, tol_s: float = 0.1) -> tuple[float, float]:
    """(availability over the truth's epochs, mean 2-D error in m) of positions at times."""
    gt = truth.sort_values("time_gps_s").reset_index(drop=True)
    sol = pd.DataFrame({"t": times, "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2]})
    sol = sol.dropna().sort_values("t")
    m = pd.merge_asof(gt, sol, left_on="time_gps_s", right_on="t", direction="nearest",
                      tolerance=tol_s).dropna()
    ref = gt[["x_m", "y_m", "z_m"]].to_numpy()[0]
    e = ecef_to_enu(m[["x", "y", "z"]].to_numpy(), ref) - ecef_to_enu(
        m[["x_m", "y_m", "z_m"]].to_numpy(), ref)
    return len(m) / len(gt), float(np.hypot(e[:, 0], e[:, 1]).mean())


def _rtklib(obs: Path, navs: list[Path], systems: str, out: Path) -> tuple[float, np.ndarray,
                                                                            np.ndarray]:
    """Run rnx2rtkp single point; (wall s, GPS times, ECEF positions)."""
    t = time.perf_counter()
    subprocess.run(["rnx2rtkp", "-p", "0", "-sys", systems, "-e", "-o", str(out), str(obs),
                    *map(str, navs)], check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t
    rows = [ln.split() for ln in out.read_text().splitlines() if ln and not ln.startswith("%")]
    # GPS week, time of week, then x, y, z (ECEF with -e)
    a = np.array([[float(v) for v in r[:5]] for r in rows]).reshape(-1, 5)
    times = a[:, 0] * 604800.0 + a[:, 1]
    xyz = a[:, 2:5]
    return wall, times, xyz


def compare_with_rtklib(d: Path, repeats: int, peer: bool) -> None:
    b = d / "smartloc_berlin_potsdamer_platz"
    px = d / "gsdc2021_mtv_pixel5"
    drives = [
        ("smartLoc Berlin, raw RINEX 2.11, GPS+GLONASS", "smartloc_raw", ("G", "R"), "G,R",
         {"obs": b / "rinex" / "Berlin_Potsdamer_Platz.obs",
          "nav": [b / "rinex" / "brdc1580.16n", b / "rinex" / "brdc1580.16g"],
          "ground_truth": b / "raw_full" / "NAV-POSLLH.csv",
          "velocity": b / "raw_full" / "VELOCITY.csv", "yaw_rate": b / "raw_full" / "YAWRATE.csv",
          "labels": b / "raw_full" / "RXM-RAWX_CLEANED.csv"}, {}),
        ("Pixel 5, RINEX 3.03, GPS L1", "gsdc", ("G",), "G",
         {"obs": px / "Pixel5_GnssLog.21o", "nav": [px / "hour1180.21n"],
          "ground_truth": px / "ground_truth.csv", "span": px / "SPAN_Pixel5_10Hz.csv"},
         {"truth_height": "span"}),
    ]
    use_peer = peer and shutil.which("rnx2rtkp") is not None
    print()
    print(f"Whole ingest on the raw drives (best of {repeats}) beside RTKLIB rnx2rtkp -p 0 "
          f"(single point, its defaults){'' if use_peer else ' [peer not run]'}")
    print(markdown_header(["drive", "ours: wall s", "rows/s", "WLS avail.", "WLS 2-D mean",
                           "RTKLIB: wall s", "avail.", "2-D mean"]))
    for name, reader, cons, sys_arg, files, options in drives:
        spec = reader_spec(reader)
        read = spec.load()
        settings = IngestSettings(preprocess=PreprocessSettings(constellations=cons))
        best = np.inf
        for _ in range(repeats):
            t = time.perf_counter()
            r = read(files, spec.resolve_options(options), settings)
            best = min(best, time.perf_counter() - t)
        w = r.report["wls_summary"]
        row = [name, best, f"{len(r.observations) / best:,.0f}",
               f"{100 * w['wls_availability']:.1f} %", f"{w['wls_2d_mean_m']:.2f} m"]
        if use_peer:
            with tempfile.TemporaryDirectory() as tmp:
                walls, res = [], None
                for _ in range(repeats):
                    wall, times, xyz = _rtklib(files["obs"], files["nav"], sys_arg,
                                               Path(tmp) / "out.pos")
                    walls.append(wall)
                    res = (times, xyz)
            avail, err = _score(res[0], res[1], r.ground_truth)
            row += [min(walls), f"{100 * avail:.1f} %", f"{err:.2f} m"]
        else:
            row += [None, None, None]
        print(markdown_row(row))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-peer", action="store_true", help="skip rnx2rtkp")
    args = ap.parse_args()
    d = Path(os.environ["GNSS_OUTLIERS_DATA"])
    time_readers(d, args.repeats)
    compare_with_rtklib(d, args.repeats, not args.no_peer)


if __name__ == "__main__":
    main()
