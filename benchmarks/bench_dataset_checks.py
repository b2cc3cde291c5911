"""The checks behind the UrbanNav 2021 and Pixel 5 readers' choices, measured against the
truth (docs/datasets.md, "How the readers were checked"):

- UrbanNav 2021: the satellite frame (WLS with the positions as given and turned to the
  frame of transmission), the truth (``gt_*`` columns against the SPAN files, and LOS
  residuals against each), the troposphere (LOS residual by elevation without and with
  Saastamoinen), the label polarity (C/N0, elevation and residual of label 1 and label 0);
- Pixel 5: the truth's height against SPAN and the phone's own WLS, L1 C/A against L5.

A LOS residual is pseudorange - range to the truth - Sagnac - the epoch's median over LOS
rows of its constellation (the receiver clock).

    python benchmarks/bench_dataset_checks.py

Needs $GNSS_OUTLIERS_DATA.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from gnss_outliers.features.geometry import ecef_to_geodetic, sagnac_m
from gnss_outliers.features.ingest import IngestSettings
from gnss_outliers.features.preprocess import PreprocessSettings
from gnss_outliers.features.readers import reader_spec
from gnss_outliers.features.readers.rinex_obs import read_rinex_obs
from gnss_outliers.features.readers.urbannav2021 import read_urbannav2021, truth_difference
from gnss_outliers.features.readers.urbannav_gt import read_urbannav_span
from gnss_outliers.features.wls import solve_wls, wls_summary
from gnss_outliers.pipelines.reports import markdown_header, markdown_row

FILES = ("TST_ublox", "TST_xiaomi", "TST_novatel", "WP_ublox", "WP_xiaomi", "WP_novatel",
         "MK_xiaomi", "MK_novatel")
SPAN = {"TST": "UrbanNav_TST_GT_raw.txt", "WP": "UrbanNav_whampoa.txt"}


def los_residuals(obs: pd.DataFrame, truth: pd.DataFrame, tropo: bool = False) -> pd.DataFrame:
    """Per row: residual against ``truth`` less the epoch's LOS median per constellation."""
    gt = truth.set_index("time_gps_s")
    o = obs[obs["time_gps_s"].isin(gt.index)]
    rx = gt.loc[o["time_gps_s"], ["x_m", "y_m", "z_m"]].to_numpy()
    sat = o[["x_sv_m", "y_sv_m", "z_sv_m"]].to_numpy()
    res = (o["pseudorange_m"].to_numpy() - np.linalg.norm(sat - rx, axis=1) - sagnac_m(rx, sat)
           - (o["tropo_m"].to_numpy() if tropo else 0.0))
    df = pd.DataFrame({"t": o["time_gps_s"].to_numpy(), "g": o["gnss"].to_numpy(), "res": res,
                       "los": o["nlos"].to_numpy() == 0, "el": o["el_deg"].to_numpy(),
                       "cn0": o["cn0_dbhz"].to_numpy()})
    clk = df[df["los"]].groupby(["t", "g"])["res"].median().rename("clk")
    df = df.join(clk, on=["t", "g"])
    df["x"] = df["res"] - df["clk"]
    return df


def urbannav2021(d: Path) -> None:
    base = d / "urbannav_hk_2021_labelled"
    spec = reader_spec("urbannav2021")
    read = spec.load()
    settings = IngestSettings(preprocess=PreprocessSettings(constellations=("G", "C")))
    print("UrbanNav 2021: satellite frame (WLS 2-D mean against the table's truth)")
    print(markdown_header(["file", "positions as given", "turned to the frame of transmission"]))
    for name in FILES:
        obs, truth = read_urbannav2021(base / "csv" / f"{name}.csv", 2158)
        wls_given, _ = solve_wls(obs)
        r = read({"table": base / "csv" / f"{name}.csv"}, spec.resolve_options({"gps_week": 2158}),
                 settings)
        print(markdown_row([name, f"{wls_summary(wls_given, truth)['wls_2d_mean_m']:.2f} m",
                            f"{r.report['wls_summary']['wls_2d_mean_m']:.2f} m"]))

    print("\nUrbanNav 2021: the tables' truth (gt_*) against the SPAN files, and the median "
          "|LOS residual| against each")
    print(markdown_header(["file", "epochs", "gt - SPAN 2-D p50 / p90", "height p50 / p90",
                           "epochs > 1 m apart", "LOS residual vs gt", "vs SPAN",
                           "at the epochs > 1 m apart: vs gt / vs SPAN"]))
    for name in FILES:
        place = name.split("_")[0]
        if place not in SPAN:
            continue
        r = read({"table": base / "csv" / f"{name}.csv"}, spec.resolve_options({"gps_week": 2158}),
                 settings)
        span = read_urbannav_span(base / "ground_truth" / SPAN[place])
        c = truth_difference(r.ground_truth, span)
        a, b = los_residuals(r.observations, r.ground_truth), los_residuals(r.observations, span)
        m = r.ground_truth.merge(span, on="time_gps_s")
        far = set(m["time_gps_s"][np.linalg.norm(
            m[["x_m_x", "y_m_x", "z_m_x"]].to_numpy() - m[["x_m_y", "y_m_y", "z_m_y"]].to_numpy(),
            axis=1) > 1.0])
        med = lambda df, sel=None: np.nanmedian(np.abs(df["x"][df["los"] & (  # noqa: E731
            df["t"].isin(far) if sel else True)]))
        print(markdown_row([name, c["epochs"], f"{c['h_p50_m']:.2f} / {c['h_p90_m']:.2f} m",
                            f"{c['up_p50_m']:.2f} / {c['up_p90_m']:.2f} m",
                            f"{100 * c['fraction_3d_beyond_1m']:.1f} %", f"{med(a):.2f} m",
                            f"{med(b):.2f} m", f"{med(a, True):.2f} / {med(b, True):.2f} m"]))

    print("\nUrbanNav 2021: troposphere. Median LOS residual (m) by elevation, without | with "
          "Saastamoinen; median |LOS residual|")
    bins = [0, 20, 30, 45, 60, 90]
    print(markdown_header(["file", "<20", "20-30", "30-45", "45-60", ">60 deg", "median abs",
                           "with Saastamoinen: <20", "20-30", "30-45", "45-60", ">60",
                           "median abs"]))
    for name in FILES:
        cells = []
        for tropo in ("none", "saastamoinen"):
            r = read({"table": base / "csv" / f"{name}.csv"},
                     spec.resolve_options({"gps_week": 2158, "tropo": tropo}), settings)
            df = los_residuals(r.observations, r.ground_truth, tropo=tropo != "none")
            los = df[df["los"]]
            by = los.groupby(pd.cut(los["el"], bins), observed=False)["x"].median()
            cells += [f"{v:+.2f}" if np.isfinite(v) else None for v in by.to_numpy()]
            cells.append(float(np.nanmedian(np.abs(los["x"]))))
        print(markdown_row([name, *cells]))

    print("\nUrbanNav 2021: label polarity (label 1 = LOS). Medians of LOS / NLOS rows")
    print(markdown_header(["file", "rows", "NLOS", "C/N0 dB-Hz", "elevation deg", "residual m",
                           "|residual| > 10 m"]))
    for name in FILES:
        r = read({"table": base / "csv" / f"{name}.csv"}, spec.resolve_options({"gps_week": 2158}),
                 settings)
        df = los_residuals(r.observations, r.ground_truth)
        lo, nl = df[df["los"]], df[~df["los"]]
        print(markdown_row([name, f"{len(df):,}", f"{len(nl) / len(df):.3f}",
                            f"{lo['cn0'].median():.1f} / {nl['cn0'].median():.1f}",
                            f"{lo['el'].median():.1f} / {nl['el'].median():.1f}",
                            f"{lo['x'].median():.2f} / {nl['x'].median():.2f}",
                            f"{np.mean(np.abs(lo['x']) > 10):.3f} / "
                            f"{np.mean(np.abs(nl['x']) > 10):.3f}"]))


def pixel5(d: Path) -> None:
    p = d / "gsdc2021_mtv_pixel5"
    spec = reader_spec("gsdc")
    files = {"obs": p / "Pixel5_GnssLog.21o", "nav": [p / "hour1180.21n"],
             "ground_truth": p / "ground_truth.csv", "span": p / "SPAN_Pixel5_10Hz.csv"}
    settings = IngestSettings(preprocess=PreprocessSettings(constellations=("G",)))
    print("\nPixel 5: heights (median over the drive, m above the WGS-84 ellipsoid)")
    for th in ("gsdc", "span"):
        r = spec.load()(files, spec.resolve_options({"truth_height": th}), settings).frames()
        w = r.wls[r.wls["ok"]]
        h_wls = np.median(ecef_to_geodetic(w[["x_m", "y_m", "z_m"]].to_numpy())[2])
        h_gt = np.median(ecef_to_geodetic(r.ground_truth[["x_m", "y_m", "z_m"]].to_numpy())[2])
        print(f"  truth_height {th}: truth {h_gt:.2f}, phone WLS {h_wls:.2f} "
              f"(WLS - truth {h_wls - h_gt:+.2f}); 2-D {r.report['wls_summary']['wls_2d_mean_m']:.2f} m")
    c = r.report["truth_check"]
    print(f"  truth file - SPAN: height {c['height_minus_span_p50_m']:.3f} m (std "
          f"{c['height_minus_span_std_m']:.4f}), horizontal p95 {c['h_p95_m']:.6f} m")
    l1 = read_rinex_obs(p / "Pixel5_GnssLog.21o", ["G"])
    l5 = read_rinex_obs(p / "Pixel5_GnssLog.21o", ["G"], {"G": ("C5X",)})
    n1, n5 = l1.table.groupby("time_gps_s").size(), l5.table.groupby("time_gps_s").size()
    print(f"  GPS satellites per epoch: L1 C/A median {n1.median():.0f} (min {n1.min()}), "
          f"L5 median {n5.median():.0f} (max {n5.max()}; epochs with >= 4: {(n5 >= 4).sum()})")
    # L1 and L5 on the satellites with both, against the truth (L1 WLS model and clock)
    o = r.observations
    gt = r.ground_truth
    rx = np.column_stack([np.interp(o["time_gps_s"], gt["time_gps_s"], gt[c]) for c in
                          ("x_m", "y_m", "z_m")])
    sat = o[["x_sv_m", "y_sv_m", "z_sv_m"]].to_numpy()
    model = (np.linalg.norm(sat - rx, axis=1) + sagnac_m(rx, sat) - o["clock_sv_m"]
             + o["tropo_m"])
    x1 = o["pseudorange_m"] - model - o["iono_m"]
    clk = x1.groupby(o["time_gps_s"]).median()
    both = o.assign(x1=x1 - o["time_gps_s"].map(clk)).merge(
        l5.table[["time_gps_s", "sv_id", "pseudorange_m"]].rename(columns={"pseudorange_m": "pr5"}),
        on=["time_gps_s", "sv_id"])
    k5 = (1575.42 / 1176.45) ** 2
    both["x5"] = (both["pr5"] - (both["pseudorange_m"] - both["x1"]) - both["iono_m"] * (k5 - 1))
    dev = lambda v: np.median(np.abs(v - v.groupby(both["sv_id"]).transform("mean")))  # noqa: E731
    print(f"  on the {both['sv_id'].nunique()} satellites with both ({len(both)} pairs): median "
          f"|residual - its satellite's mean| L1 {dev(both['x1']):.2f} m, L5 {dev(both['x5']):.2f} m"
          f"; L5 - L1 offset {np.median(both['x5'] - both['x1']):.0f} m")
    gaps = l1.table.groupby("sv_id")["time_gps_s"].apply(lambda t: int((np.diff(np.sort(
        t.to_numpy())) > 1.5).sum()))
    ep = np.diff(np.sort(l1.table["time_gps_s"].unique()))
    print(f"  epochs every {np.median(ep):.1f} s (max gap {ep.max():.1f} s); per-satellite "
          f"tracking gaps > 1.5 s: {int(gaps.sum())} over {len(gaps)} satellites (max "
          f"{gaps.max()}, {gaps.idxmax()}); blank pseudorange fields counted: "
          f"{l1.report.get('missing_pseudorange', 0)}")


def main() -> None:
    d = Path(os.environ["GNSS_OUTLIERS_DATA"])
    urbannav2021(d)
    pixel5(d)


if __name__ == "__main__":
    main()
