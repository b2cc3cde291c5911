"""Broadcast orbits of 2016-06-06 (GPS and GLONASS, RINEX 2) against the GFZ SP3 precise
orbits: RMS per satellite over the Potsdamer Platz drive and over the whole day, the clocks,
the raw-RINEX elevations against the libRSF file's, and the cost of the GLONASS integration.

    python benchmarks/bench_orbits.py

Needs $GNSS_OUTLIERS_DATA.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from gnss_outliers.features.constants import C_MPS
from gnss_outliers.features.ephemeris import satellite_states
from gnss_outliers.features.ingest import IngestSettings
from gnss_outliers.features.preprocess import PreprocessSettings
from gnss_outliers.features.readers import reader_spec
from gnss_outliers.features.readers.librsf import read_librsf_input
from gnss_outliers.features.readers.rinex_nav import read_rinex_nav
from gnss_outliers.features.readers.sp3 import interpolate_sp3, read_sp3

T_DRIVE0 = 1900 * 604800 + 126641.7
T_DAY0 = 1900 * 604800 + 86400.0


def rms_per_satellite(nav, sp3, times) -> dict[str, tuple[float, float]]:
    out = {}
    for sv in sorted(sp3.table["sv_id"].unique()):
        if sv[0] not in "GR":
            continue
        q = np.full(len(times), sv, dtype=object)
        pos, _, _ = satellite_states(nav, q, times)
        e = np.linalg.norm(pos - interpolate_sp3(sp3, q, times), axis=1)
        if np.isfinite(e).any():
            out[sv] = (float(np.sqrt(np.nanmean(e ** 2))), float(np.nanmax(e)))
    return out


def main() -> None:
    d = Path(os.environ["GNSS_OUTLIERS_DATA"]) / "smartloc_berlin_potsdamer_platz"
    nav = read_rinex_nav([d / "rinex" / "brdc1580.16n", d / "rinex" / "brdc1580.16g"])
    sp3 = read_sp3(d / "rinex" / "gbm19001.sp3")
    print(f"navigation screening: {nav.report}")
    drive = rms_per_satellite(nav, sp3, T_DRIVE0 + np.arange(0.0, 290.0, 5.0))
    day = rms_per_satellite(nav, sp3, T_DAY0 + np.arange(0.0, 86400.0, 300.0))
    print("\nbroadcast - SP3, 3-D, m: RMS over the drive (5-s steps) | RMS / max over the day "
          "(5-min steps)")
    for letter, name in (("G", "GPS"), ("R", "GLONASS")):
        svs = [s for s in day if s[0] == letter]
        print(f"\n{name}: {len(svs)} satellites; median RMS drive "
              f"{np.median([drive[s][0] for s in svs if s in drive]):.2f} m, day "
              f"{np.median([day[s][0] for s in svs]):.2f} m; worst day RMS "
              f"{max(day[s][0] for s in svs):.2f} m ({max(svs, key=lambda s: day[s][0])})")
        print("  " + "  ".join(f"{s} {drive[s][0]:.1f}|{day[s][0]:.1f}/{day[s][1]:.1f}"
                               if s in drive else f"{s} -|{day[s][0]:.1f}/{day[s][1]:.1f}"
                               for s in svs))

    tab = sp3.table[(sp3.table["time_gps_s"] >= T_DAY0) & sp3.table["sv_id"].str[0].isin(["G", "R"])]
    pos, vel, clk = satellite_states(nav, tab["sv_id"].to_numpy(), tab["time_gps_s"].to_numpy())
    # SP3 clocks leave out the periodic relativistic term -2 r.v / c^2, which the broadcast
    # GPS clock holds (F e sqrt(A) sin E); GLONASS broadcasts its clock without it
    gps = (tab["sv_id"].str[0] == "G").to_numpy()
    rel = np.where(gps, -2.0 * np.sum(pos * vel, axis=1) / C_MPS ** 2, 0.0)
    diff = C_MPS * (clk - rel - tab["clock_s"].to_numpy())
    print("\nsatellite clocks, broadcast - SP3 (m), over the day, periodic relativistic term "
          "removed, after each constellation's mean (its system time offset):")
    for letter in "GR":
        m = (tab["sv_id"].str[0] == letter).to_numpy() & np.isfinite(diff)
        print(f"  {letter}: std {np.std(diff[m] - diff[m].mean()):.2f} m over {m.sum()} "
              "satellite-epochs")

    spec = reader_spec("smartloc_raw")
    files = {"obs": d / "rinex" / "Berlin_Potsdamer_Platz.obs",
             "nav": [d / "rinex" / "brdc1580.16n", d / "rinex" / "brdc1580.16g"],
             "ground_truth": d / "raw_full" / "NAV-POSLLH.csv",
             "velocity": d / "raw_full" / "VELOCITY.csv", "yaw_rate": d / "raw_full" / "YAWRATE.csv"}
    r = spec.load()(files, spec.resolve_options({}), IngestSettings(
        preprocess=PreprocessSettings(constellations=("G", "R"), elevation_mask_deg=0.0)))
    lib, _ = read_librsf_input(d / "librsf" / "Berlin_Potsdamer_Platz_Input.txt", T_DRIVE0,
                               rx_xyz=(3783000.0, 899000.0, 5036000.0))
    m = r.observations.merge(lib, on=["time_gps_s", "sv_id"], suffixes=("", "_lib"))
    print("\nelevation, raw RINEX - libRSF file, same satellite and time:")
    for letter in "GR":
        e = (m["el_deg"] - m["el_deg_lib"])[m["gnss"] == letter]
        dp = np.linalg.norm(m[["x_sv_m", "y_sv_m", "z_sv_m"]].to_numpy()
                            - m[["x_sv_m_lib", "y_sv_m_lib", "z_sv_m_lib"]].to_numpy(),
                            axis=1)[(m["gnss"] == letter).to_numpy()]
        print(f"  {letter}: {len(e)} pairs, mean {e.mean():+.4f} deg, max |d| {e.abs().max():.4f}"
              f" deg; satellite positions differ by {np.median(dp):.0f} m (median)")

    n = 100000
    g = nav.glonass
    rows = np.arange(n) % len(g)
    q = g["sv_id"].to_numpy()[rows]
    t = g["toe_gps_s"].to_numpy()[rows] + np.random.default_rng(0).uniform(-900, 900, n)
    t0 = time.perf_counter()
    satellite_states(nav, q, t)
    dt = time.perf_counter() - t0
    print(f"\nGLONASS states (RK4, <= 60-s steps over +-15 min): {n / dt:,.0f} per second "
          f"({n} at random times)")


if __name__ == "__main__":
    main()
