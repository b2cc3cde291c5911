"""Which calibration of p_nlos to ship: none, Platt or isotonic, leave one receiver out.

Usage: python benchmarks/bench_calibration.py [CONFIG] [--models xgboost,lstm]
           [--feature-set invariant] [--axis receiver]
The folds of ``configs/real_labels.yaml`` (feature tables from the experiment's cached
stages; real data needs GNSS_OUTLIERS_DATA). For each model, calibration and fold it prints
the expected calibration error on the training datasets' test blocks (ID) and on the
held-out receiver (OOD), the OOD NLOS F1 at the model's own threshold and with the adaptive
threshold, and the means over the folds. The shipped default is the one with the lowest mean
OOD ECE that keeps the F1 (docs/learning.md).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace

import numpy as np
import pandas as pd
import torch

from gnss_outliers.pipelines.context import make_context
from gnss_outliers.pipelines.folds import POOLED, FoldJob, fold_jobs
from gnss_outliers.pipelines.training import load_feature_tables


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("config", nargs="?", default="real_labels")
    ap.add_argument("--models", default="xgboost,lstm")
    ap.add_argument("--feature-set", default="invariant")
    ap.add_argument("--axis", default="receiver")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    ctx = make_context(args.config)
    cfg = ctx.config
    cfg = cfg.model_copy(update={"stages": cfg.stages.model_copy(update={
        "evaluate": cfg.stages.evaluate.model_copy(update={
            "leave_one_out": (args.axis,), "feature_sets": (args.feature_set,),
            "ablation_models": ()})})})
    tables, _ = load_feature_tables(ctx, cfg.datasets)
    models = tuple(args.models.split(","))
    jobs = [j for j in fold_jobs(cfg, tables, models) if j.kind in models]
    rows = []
    for job in jobs:
        for method in ("none", "platt", "isotonic"):
            j: FoldJob = replace(job, params={**job.params, "calibration": method},
                                 importance_repeats=0)
            res = j.run(tables)
            r = pd.DataFrame(res["rows"])
            r = r[r["test_set"] == POOLED].set_index("test_kind")
            rows.append({"model": job.kind, "fold": job.held_out, "calibration": method,
                         "ece_id": r.loc["ID", "ece"], "ece_ood": r.loc["OOD", "ece"],
                         "f1_ood": r.loc["OOD", "f1"],
                         "f1_adaptive_ood": r.loc["OOD", "f1_adaptive"],
                         "train_s": res["train_s"]})
            print(rows[-1], flush=True)
    df = pd.DataFrame(rows)
    pd.set_option("display.width", 200)
    print(df.round(3).to_string(index=False))
    print("\nmeans over the folds:")
    print(df.groupby(["model", "calibration"])[["ece_id", "ece_ood", "f1_ood",
                                                 "f1_adaptive_ood"]].mean().round(3))
    return 0


if __name__ == "__main__":
    sys.exit(main())
