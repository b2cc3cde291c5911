"""The honest protocol's figures per model, read off an evaluate run's ``folds.csv``.

Usage: python benchmarks/protocol_summary.py EVALUATE_DIR
(EVALUATE_DIR: ``<workspace>/real_labels/evaluate`` after
``gnss-outliers evaluate configs/real_labels.yaml``.)

Prints one Markdown table, a row per model and feature set (and the rules, the target-tuned
oracle, the leak probe and the best learned row per fold, an oracle): the mean over the
distinct out-of-distribution folds of NLOS F1 at the model's own threshold (and its spread
over seeds), at the adaptive threshold, PR-AUC, ECE, the same folds' in-distribution F1 and
the OOD / ID ratio; the mean F1 per axis (leave one receiver / place / city out, and the
"receiver and drive never seen" cells) and, on the cells, the mean margin over the C/N0 rule
tuned on each cell's own labels with the number of cells where it is >= 0. Nothing is
recomputed: the figures are the run's.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

from gnss_outliers.pipelines.folds import (AXES, BEST_ORACLE, ORACLE, distinct_folds,
                                           model_label, pooled_ood)
from gnss_outliers.pipelines.reports import markdown_table


def summary_table(folds: pd.DataFrame) -> pd.DataFrame:
    pooled = pooled_ood(folds)
    pooled["feature_set"] = pooled["feature_set"].fillna("").astype(str)
    # the best learned row of each fold is one row, whichever family it picked
    pooled.loc[pooled["model"] == BEST_ORACLE, "feature_set"] = ""
    distinct = distinct_folds(pooled)
    oracle_cells = pooled[(pooled["axis"] == "cell") & (pooled["model"] == ORACLE)] \
        .set_index("held_out")["f1"]
    rows = []
    for (model, fs), g in distinct.groupby(["model", "feature_set"], sort=False):
        label = model_label(model, fs)
        row = {"model": label, "pre-registered": bool(g["preregistered"].astype(bool).any()),
               "OOD F1": g["f1"].mean(), "seed spread": g["f1_seed_std"].mean(),
               "OOD F1 adaptive": g["f1_adaptive"].mean(), "OOD PR-AUC": g["pr_auc"].mean(),
               "OOD ECE": g["ece"].mean(), "ID F1": g["f1_id"].mean(),
               "OOD / ID": float(np.nanmean(g["f1"] / g["f1_id"]))}
        every = pooled[(pooled["model"] == model) & (pooled["feature_set"] == fs)]
        for axis in AXES:
            a = every[every["axis"] == axis]
            row[f"{axis} F1"] = a["f1"].mean() if len(a) else float("nan")
        cells = every[every["axis"] == "cell"].set_index("held_out")["f1"]
        margin = (cells - oracle_cells.reindex(cells.index)).dropna()
        row["cells: margin over oracle rule"] = margin.mean() if len(margin) else float("nan")
        row["cells >= oracle"] = f"{int((margin >= 0).sum())}/{len(margin)}"
        rows.append(row)
    return pd.DataFrame(rows)


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print(__doc__.strip().splitlines()[2])
        return 2
    path = Path(argv[0]) / "folds.csv"
    if not path.is_file():
        print(f"{path}: no folds.csv (run gnss-outliers evaluate configs/real_labels.yaml)")
        return 2
    folds = pd.read_csv(path)
    n = distinct_folds(pooled_ood(folds))[["axis", "held_out"]].drop_duplicates()
    print(f"{path}: {len(n)} distinct out-of-distribution folds "
          f"({', '.join(f'{a} {int((n.axis == a).sum())}' for a in AXES)})\n")
    print(markdown_table(summary_table(folds), digits=3))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
