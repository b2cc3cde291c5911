"""Online solvers on the real drives: fixed-lag smoothing vs the sliding-window re-solve,
through the command a user runs.

Usage: python benchmarks/bench_window.py [DATA_DIR] [VARIANT ...]  (default: cauchy_90,
lcauchy_80, lcauchy_50, mhgmm_mpma); ``--sweep`` instead: the one-sided Cauchy 50 % on the
Berlin files at windows of 5, 10 and 30 s (error against cost).

Every row is ``gnss_outliers.localize(DATASET, VARIANT, settings={"online_solver": ...})``
on the catalog's TST 2019, Berlin and Berlin RTKLIB drives (what ``gnss-outliers localize``
runs with ``stages.localize.localizer.online_solver`` set). For each drive and variant: the
online 2-D error (mean, p95), the error of each epoch's estimate when it left the window
("delayed": the fixed lag's 8 epochs, the window's 30 s), wall and CPU ms per epoch.

Then an oracle (labelled so: it reads the truth) on the Berlin drives: Gaussian pseudoranges
with every one more than 10 m off left out -- a PREDICTIONS table whose p_nlos is 1 there,
given to ``localize`` with the ``exclude`` strategy; the error taken from the ground truth
(Sagnac term included, receiver clock as the 25 % quantile per constellation and epoch) --
what perfect outlier exclusion would give online with this graph.
"""

from __future__ import annotations

import os
import resource
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from bench_localizer import DRIVES

import gnss_outliers as go
from gnss_outliers.features import schemas as S
from gnss_outliers.features.geometry import sagnac_m
from gnss_outliers.features.tables import write_table
from gnss_outliers.pipelines.reports import markdown_header, markdown_row

WITH_ODOMETRY = ("Berlin", "Berlin RTKLIB")


def oracle_exclusion(obs, gt, bound_m: float = 10.0) -> np.ndarray:
    """True for pseudoranges more than ``bound_m`` off the ground truth (see module doc)."""
    t = obs["time_gps_s"].to_numpy()
    rx = np.column_stack([np.interp(t, gt["time_gps_s"], gt[c]) for c in ("x_m", "y_m", "z_m")])
    sv = obs[["x_sv_m", "y_sv_m", "z_sv_m"]].to_numpy()
    e = obs["pseudorange_m"] - np.linalg.norm(sv - rx, axis=1) - sagnac_m(rx, sv)
    e = e - e.groupby([obs["time_gps_s"], obs["gnss"]]).transform(lambda x: x.quantile(0.25))
    return np.abs(e.to_numpy()) > bound_m


def oracle_predictions(ds, path: Path) -> Path:
    """A PREDICTIONS table of ``ds`` whose p_nlos is 1 for the pseudoranges > 10 m off."""
    obs = ds.observations
    out = oracle_exclusion(obs, ds.ground_truth)
    write_table(pd.DataFrame({"time_gps_s": obs["time_gps_s"], "sv_id": obs["sv_id"],
                              "p_nlos": out.astype(float), "pr_error_pred_m": 0.0,
                              "model_id": "oracle"}), path, S.PREDICTIONS)
    return path


def _row(s: dict) -> tuple[dict, dict]:
    return s["row"], s["sequences"]["overall"]


def sweep(data_dir: Path, workspace: str) -> None:
    print(markdown_header(["drive", "window s", "online mean", "delayed mean", "ms / epoch"]))
    for name in WITH_ODOMETRY:
        ds = go.load_dataset(DRIVES[name], data_dir=data_dir, workspace=workspace)
        for w in (5.0, 10.0, 30.0):
            r, o = _row(go.localize(ds, "lcauchy_50", settings={"online_solver": "window",
                                                                "window_s": w}).summary)
            print(markdown_row([name, f"{w:g}", r["err2d_mean_m"],
                                o["online_smoothed_err2d_mean_m"],
                                f"{r['solve_ms_mean']:.2f} ± {r['solve_ms_std']:.2f}"]),
                  flush=True)


def main(argv):
    args = [a for a in argv[1:] if a != "--sweep"]
    data_dir = Path(args[0] if args else os.environ.get("GNSS_OUTLIERS_DATA", "."))
    with tempfile.TemporaryDirectory() as workspace:
        if "--sweep" in argv:
            return sweep(data_dir, workspace)
        variants = args[1:] or ["cauchy_90", "lcauchy_80", "lcauchy_50", "mhgmm_mpma"]
        rows = []
        for name, dataset in DRIVES.items():
            ds = go.load_dataset(dataset, data_dir=data_dir, workspace=workspace)
            runs = [(v, solver, {}) for v in variants for solver in ("fixed_lag", "window")]
            if name in WITH_ODOMETRY:
                pred = oracle_predictions(ds, Path(workspace) / f"oracle_{dataset}.parquet")
                runs += [("oracle: error > 10 m out, gaussian", solver,
                          {"predictions": pred, "strategy": "exclude"})
                         for solver in ("fixed_lag", "window")]
            for v, solver, closed_loop in runs:
                variant = "gaussian" if closed_loop else v
                s = go.localize(ds, variant, settings={"online_solver": solver},
                                **closed_loop).summary
                r, o = _row(s)
                rows.append((name, v, solver, r, o, s["cpu_ms_per_epoch"]))
                print(f"{name} {v} {solver}: online {r['err2d_mean_m']:.2f} m (p95 "
                      f"{r['err2d_p95_m']:.2f}), delayed {o['online_smoothed_err2d_mean_m']:.2f};"
                      f" {r['solve_ms_mean']:.2f} ms/epoch wall, CPU "
                      f"{s['cpu_ms_per_epoch']:.2f}; diverged {r['diverged_epochs']}", flush=True)
    print("\n" + markdown_header(["drive", "variant", "solver", "online mean", "online p95",
                                  "delayed mean", "wall ms/epoch", "CPU ms/epoch"]))
    for name, v, solver, r, o, cpu in rows:
        print(markdown_row([name, v, solver, r["err2d_mean_m"], r["err2d_p95_m"],
                            o["online_smoothed_err2d_mean_m"],
                            f"{r['solve_ms_mean']:.2f} ± {r['solve_ms_std']:.2f}", cpu]))
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main(sys.argv)
