"""Closed-loop cost: online localizer ms per epoch for each strategy (oracle predictions) and
the prediction cost per epoch of an exported model, on a generated dense-urban drive.

Usage: python benchmarks/bench_closed_loop.py [--duration 300] [--base cauchy_95]
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

import pandas as pd


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=300.0, help="drive length, s (1 Hz)")
    ap.add_argument("--base", default="cauchy_95")
    ap.add_argument("--prior-base", default="mhgmm_mpma")
    a = ap.parse_args()
    import torch
    torch.set_num_threads(1)
    from gnss_outliers.estimation.evaluation import summarize
    from gnss_outliers.estimation.localizer import Localizer, LocalizerSettings
    from gnss_outliers.estimation.strategies import (PRIOR_COLUMN, apply_strategy,
                                                     make_strategy_noise)
    from gnss_outliers.features.synthetic.drive import generate_drive, settings_for
    from gnss_outliers.features.wls import solve_wls
    from gnss_outliers.models.base import build_model
    from gnss_outliers.pipelines.localize import model_predictions

    d = generate_drive(settings_for("synthetic_dense", duration_s=a.duration, seed=11))
    wls, obs = solve_wls(d.observations)
    n_ep = obs["time_gps_s"].nunique()
    oracle = pd.DataFrame({"time_gps_s": obs["time_gps_s"], "sv_id": obs["sv_id"],
                           "p_nlos": obs["true_nlos"].astype(float),
                           "pr_error_pred_m": obs["true_pr_error_m"], "model_id": "oracle"})
    print(f"drive: {n_ep} epochs, {len(obs)} pseudoranges, "
          f"{obs['true_nlos'].mean():.0%} NLOS (synthetic truth)")

    # prediction cost of exported models, epoch by epoch (causal)
    f = obs.dropna(subset=["residual_ls_m", "rss_ls_m"]).copy()
    f = f.assign(pr_error_m=f["true_pr_error_m"], is_nlos=f["true_nlos"].astype(bool),
                 label_rule="synthetic_truth", dataset="bench", sequence="all")
    with tempfile.TemporaryDirectory() as td:
        for kind, params in (("xgboost", {"n_estimators": 100, "max_depth": 4}),
                             ("lstm", {"hidden": 16, "max_epochs": 1, "window_length": 5})):
            art = build_model(kind, params).fit(f).save(Path(td) / kind)
            for online in (False, True):
                t0 = time.perf_counter()
                model_predictions(art, obs, online=online)
                ms = 1e3 * (time.perf_counter() - t0) / n_ep
                print(f"predict {kind:<8} {'online ' if online else 'offline'}: "
                      f"{ms:7.3f} ms/epoch")

    print(f"\n{'variant':<34}{'ms/epoch':>10}{'std':>8}{'2-D mean m':>12}{'p95 m':>8}")
    for strategy in (None, "exclude", "inflate", "correct", "prior"):
        base = a.prior_base if strategy == "prior" else a.base
        noise = make_strategy_noise(base, strategy)
        adjust = None
        if strategy:
            adjust = lambda o, s=strategy: apply_strategy(s, o, oracle)  # noqa: E731
            if strategy == "prior":
                po = apply_strategy("prior", obs, oracle)
                noise.set_priors(po["time_gps_s"].to_numpy(), po["sv_id"].to_numpy(),
                                 po[PRIOR_COLUMN].to_numpy())
        loc = Localizer(noise, LocalizerSettings(), adjust=adjust)
        tr = loc.run_online(obs, d.odometry, wls)
        s = summarize(tr, d.ground_truth)["overall"]
        label = f"oracle:{strategy}/{base}" if strategy else base
        print(f"{label:<34}{s['online_solve_ms_mean']:10.2f}{s['online_solve_ms_std']:8.2f}"
              f"{s['online_err2d_mean_m']:12.2f}{s['online_err2d_p95_m']:8.2f}")
    if a.prior_base != a.base:
        tr = Localizer(make_strategy_noise(a.prior_base, None),
                       LocalizerSettings()).run_online(obs, d.odometry, wls)
        s = summarize(tr, d.ground_truth)["overall"]
        print(f"{a.prior_base:<34}{s['online_solve_ms_mean']:10.2f}"
              f"{s['online_solve_ms_std']:8.2f}{s['online_err2d_mean_m']:12.2f}"
              f"{s['online_err2d_p95_m']:8.2f}")
    print(f"\npeak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
