"""``features`` for every real dataset of the catalog together, in one process: wall time per
stage and in all, peak memory, and the tables of docs/datasets.md (the datasets, their
labels and how the threshold label agrees with them, C/N0 of LOS and NLOS per receiver,
the WLS of each drive).

    python benchmarks/bench_features_all.py [--datasets a,b,c] [--out DIR]

Every stage is computed once into an empty temporary folder (or ``--out``: give a fresh one,
or cached stages are reused). Needs $GNSS_OUTLIERS_DATA.
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from gnss_outliers.features import schemas as S
from gnss_outliers.pipelines import stages
from gnss_outliers.pipelines.config import CONFIG_DIR, load_catalog, load_experiment
from gnss_outliers.pipelines.reports import markdown_header, markdown_row


def _label_source(rules: dict) -> str:
    total = sum(rules.values())
    return ", ".join(f"{k} {100 * v / total:.1f} %" for k, v in sorted(rules.items()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--datasets", default=None, help="comma-separated (default: every real one)")
    ap.add_argument("--out", default=None, help="artifacts folder (default: a temporary one)")
    args = ap.parse_args()
    catalog = load_catalog()
    names = (args.datasets.split(",") if args.datasets else
             [n for n, e in catalog.datasets.items() if e.reader != "synthetic"])
    cfg = load_experiment(CONFIG_DIR / "default.yaml")
    data_dir = Path(os.environ["GNSS_OUTLIERS_DATA"])
    tmp = tempfile.TemporaryDirectory()
    root = Path(args.out or tmp.name)

    rows, feats = [], []
    t_all = time.perf_counter()
    for name in names:
        ctx = stages.dataset_context(cfg, name, data_dir, catalog=catalog,
                                     out_root=root / name)
        t = time.perf_counter()
        ing = stages.ingest(ctx)
        t_ing = time.perf_counter() - t
        ref = stages.reference(ctx)            # reuses the ingest just made
        t_ref = time.perf_counter() - t - t_ing
        fea = stages.features(ctx)
        t_total = time.perf_counter() - t
        f = fea.table("features", S.FEATURES)
        feats.append(f)
        e = catalog.datasets[name]
        w = ing.summary.get("wls_summary", {})
        agree = ref.summary.get("threshold_vs_dataset_nlos")
        rows.append({"dataset": name, "place": e.place, "receiver": e.receiver,
                     "epochs": fea.summary["epochs"], "rows": fea.summary["sat_epochs"],
                     "satellites": fea.summary["satellites"],
                     "constellations": "+".join(sorted(f["gnss"].unique())),
                     "labels": _label_source(fea.summary["by_rule"]),
                     "nlos": fea.summary["nlos_fraction"],
                     "wls_avail": w.get("wls_availability", np.nan),
                     "wls_2d": w.get("wls_2d_mean_m", np.nan),
                     "agree": agree, "t_ingest": t_ing, "t_reference": t_ref,
                     "t_total": t_total})
        print(f"{name}: {rows[-1]['rows']} rows in {t_total:.1f} s", flush=True)
    wall = time.perf_counter() - t_all
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    print("\n" + markdown_header(["dataset", "place", "receiver", "epochs", "rows", "satellites",
                                  "systems", "label source", "NLOS fraction", "WLS avail.",
                                  "WLS 2-D mean"]))
    for r in rows:
        print(markdown_row([f"`{r['dataset']}`", r["place"], r["receiver"], f"{r['epochs']:,}",
                            f"{r['rows']:,}", r["satellites"], r["constellations"], r["labels"],
                            f"{r['nlos']:.3f}", f"{100 * r['wls_avail']:.1f} %",
                            f"{r['wls_2d']:.2f} m"]))

    print("\nThreshold label (|error| > 15 m against the reference) against the dataset's own "
          "label, on the rows the reference covers:")
    print(markdown_header(["dataset", "rows", "agreement", "Cohen's kappa", "F1", "precision",
                           "recall", "NLOS: dataset / threshold"]))
    for r in rows:
        a = r["agree"]
        if a:
            print(markdown_row([f"`{r['dataset']}`", f"{a['n']:,}", a["agreement"], a["kappa"],
                                a["f1"], a["precision"], a["recall"],
                                f"{a['positive_rate_b']:.3f} / {a['positive_rate_a']:.3f}"],
                               digits=3))

    allf = pd.concat(feats, ignore_index=True)
    lab = allf[allf["label_rule"] == "dataset"]
    print("\nC/N0 (dB-Hz) of LOS and NLOS rows by receiver (dataset labels only):")
    print(markdown_header(["receiver", "datasets", "LOS rows", "LOS median", "NLOS rows",
                           "NLOS median", "LOS - NLOS"]))
    for rcv, g in lab.groupby("receiver"):
        los, nlos = g[~g["is_nlos"]]["cn0_dbhz"], g[g["is_nlos"]]["cn0_dbhz"]
        print(markdown_row([rcv, g["dataset"].nunique(), f"{len(los):,}", float(los.median()),
                            f"{len(nlos):,}", float(nlos.median()),
                            float(los.median() - nlos.median())], digits=1))
    print("\nC/N0 median (dB-Hz) LOS / NLOS by place and receiver (the same sky):")
    piv = lab.groupby(["place", "receiver", "is_nlos"])["cn0_dbhz"].median().unstack()
    for (place, rcv), v in piv.iterrows():
        print(f"  {place:<24} {rcv:<11} {v[False]:5.1f} / {v[True]:5.1f}")

    print("\nWall time per dataset (s): ingest / reference / all three stages")
    for r in rows:
        print(f"  {r['dataset']:<28} {r['t_ingest']:6.2f} / {r['t_reference']:6.2f} / "
              f"{r['t_total']:6.2f}")
    print(f"\nfeatures for {len(rows)} real datasets: {sum(r['rows'] for r in rows):,} rows, "
          f"{wall:.1f} s wall, peak RSS {peak:.0f} MiB (one process, sequential)")
    tmp.cleanup()


if __name__ == "__main__":
    main()
