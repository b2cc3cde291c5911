"""Label-free adaptation ideas on the "cell" folds: each real-label dataset held out, XGBoost
trained on every dataset of another receiver and another drive (``features.splits``), with
inputs that try to carry a receiver's C/N0 scale without its labels.

Usage: python benchmarks/bench_adaptation.py [--config real_labels] [--variants a,b,...]
The feature tables come from the config's cached stages (real data: GNSS_OUTLIERS_DATA).
Prints, per variant, the mean NLOS F1 over the cells at the model's own threshold, with the
causal adaptive threshold and at the best threshold for the held-out labels (a ceiling for
any threshold on that score), beside the C/N0 rule tuned on each cell's own labels; then
every cell. Variants (computed from each drive's own rows, causally):

- ``invariant``: the default feature set;
- ``pct``: + the C/N0 percentile among the receiver's earlier rows;
- ``context``: + same-epoch sky context (C/N0 against the epoch's strongest, median and high
  (> 45 deg) satellites; ranks of C/N0 and residual within the epoch);
- ``frozen``: + C/N0 minus the receiver's high-elevation C/N0 level over the first 120 s of
  the drive, then frozen;
- ``frozen_context``: both;
- ``el_pct`` / ``el_frozen``: elevation and one C/N0 input only;
- ``monotone``: ``invariant`` with monotone constraints (elevation and the C/N0 inputs
  decreasing, residuals increasing; XGBoost directly, no calibration).
"""

from __future__ import annotations

import argparse
import bisect
import sys

import numpy as np
import pandas as pd
import torch
import xgboost

from gnss_outliers.features.feature_sets import feature_set
from gnss_outliers.features.splits import TimeSplit, leave_one_out, table_properties
from gnss_outliers.models.metrics import tune_threshold
from gnss_outliers.pipelines.context import make_context
from gnss_outliers.pipelines.folds import adaptive_decisions, score
from gnss_outliers.pipelines.training import fit_timed, load_feature_tables

INV = list(feature_set("invariant").columns)
CONTEXT = ["cn0_epoch_max_rel", "cn0_epoch_med_rel", "cn0_epoch_rank", "cn0_vs_high_sats",
           "resid_epoch_rank"]
VARIANTS = {"invariant": INV, "pct": INV + ["cn0_pct"], "context": INV + CONTEXT,
            "frozen": INV + ["cn0_frozen_rel"], "frozen_context": INV + ["cn0_frozen_rel", *CONTEXT],
            "el_pct": ["el_deg", "cn0_pct"], "el_frozen": ["el_deg", "cn0_frozen_rel"],
            "monotone": INV}
PARAMS = {"n_estimators": 300, "max_depth": 4, "learning_rate": 0.05, "seed": 0}


def causal_percentile(df: pd.DataFrame) -> np.ndarray:
    """Per row, the fraction of the receiver's rows up to its epoch with a lower C/N0."""
    out = np.empty(len(df))
    t, c = df["time_gps_s"].to_numpy(), df["cn0_dbhz"].to_numpy()
    order = np.argsort(t, kind="stable")
    hist: list[float] = []
    bounds = np.flatnonzero(np.r_[True, t[order][1:] != t[order][:-1], True])
    for a, b in zip(bounds[:-1], bounds[1:]):
        idx = order[a:b]
        for x in c[idx]:
            bisect.insort(hist, x)
        out[idx] = [bisect.bisect_left(hist, x) / len(hist) for x in c[idx]]
    return out


def frozen_level(df: pd.DataFrame, warm_s: float = 120.0, el_min: float = 40.0,
                 q: float = 0.9) -> np.ndarray:
    """Per row, C/N0 minus the receiver's high-elevation level: the ``q`` quantile of C/N0
    above ``el_min`` over the epochs so far, frozen ``warm_s`` after the first epoch."""
    t, c, el = (df[k].to_numpy(np.float64) for k in ("time_gps_s", "cn0_dbhz", "el_deg"))
    order = np.argsort(t, kind="stable")
    level = np.empty(len(df))
    bounds = np.flatnonzero(np.r_[True, t[order][1:] != t[order][:-1], True])
    seen: list[float] = []
    cur = np.nan
    for a, b in zip(bounds[:-1], bounds[1:]):
        idx = order[a:b]
        if t[idx[0]] - t[order[0]] <= warm_s:
            seen += c[idx][el[idx] >= el_min].tolist()
            cur = float(np.quantile(seen, q)) if seen else cur
        level[idx] = cur if np.isfinite(cur) else c[idx].max()
    return c - level


def with_inputs(df: pd.DataFrame) -> pd.DataFrame:
    """The table with every variant's extra inputs (one receiver drive)."""
    df = df.reset_index(drop=True)
    g = df.groupby("time_gps_s", sort=False)
    c = df["cn0_dbhz"]
    high = c.where(df["el_deg"] > 45).groupby(df["time_gps_s"]).transform("median")
    return df.assign(
        cn0_pct=causal_percentile(df), cn0_frozen_rel=frozen_level(df),
        cn0_epoch_max_rel=c - g["cn0_dbhz"].transform("max"),
        cn0_epoch_med_rel=c - g["cn0_dbhz"].transform("median"),
        cn0_epoch_rank=g["cn0_dbhz"].rank(pct=True),
        cn0_vs_high_sats=(c - high).fillna(c - g["cn0_dbhz"].transform("median")),
        resid_epoch_rank=g["residual_z"].rank(pct=True))


def oracle_f1(df: pd.DataFrame) -> float:
    """The C/N0 rule tuned on these labels: the best F1 of 'NLOS below a threshold'."""
    return tune_threshold(df["is_nlos"].to_numpy(bool), (60.0 - df["cn0_dbhz"]) / 60.0)[1]


def fit_monotone(train, val, cols):
    cons = [-1 if c in ("el_deg", "cn0_rel_dbhz", "cn0_change_dbhz") else
            1 if c in ("residual_z", "rss_z", "residual_change_z") else 0 for c in cols]
    clf = xgboost.XGBClassifier(n_estimators=PARAMS["n_estimators"],
                                max_depth=PARAMS["max_depth"],
                                learning_rate=PARAMS["learning_rate"], tree_method="hist",
                                n_jobs=1, random_state=0,
                                monotone_constraints="(" + ",".join(map(str, cons)) + ")")
    clf.fit(train[cols].to_numpy(), train["is_nlos"].to_numpy())
    p_val = clf.predict_proba(val[cols].to_numpy())[:, 1]
    thr = tune_threshold(val["is_nlos"].to_numpy(bool), p_val)[0]
    return lambda df: clf.predict_proba(df[cols].to_numpy())[:, 1], thr


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="real_labels")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    ctx = make_context(a.config)
    tables, _ = load_feature_tables(ctx, list(ctx.config.datasets))
    tables = {n: with_inputs(t) for n, t in tables.items()}
    split = TimeSplit.from_frames(tables.values())
    cells = leave_one_out(table_properties(tables), "cell")
    oracle = {f.held_out: oracle_f1(tables[f.test[0]]) for f in cells}
    print(f"{len(cells)} cells; the C/N0 rule tuned on each cell's own labels: mean "
          f"{np.mean(list(oracle.values())):.3f}")
    print("| inputs | F1 | F1 adaptive | best threshold (ceiling) |\n|---|---|---|---|")
    per = {}
    for name in a.variants.split(","):
        cols = VARIANTS[name]
        res = {}
        for f in cells:
            blocks = split.split(pd.concat([tables[n] for n in f.train], ignore_index=True))
            test = tables[f.test[0]]
            if name == "monotone":
                predict, thr = fit_monotone(blocks["train"], blocks["val"], cols)
                p = predict(test)
            else:
                model, _ = fit_timed("xgboost", {**PARAMS, "feature_names": cols},
                                     blocks["train"], blocks["val"])
                p, thr = model.predict_p_nlos(test), model.threshold_
            y = test["is_nlos"].to_numpy(bool)
            s = score(y, p, thr, adaptive=adaptive_decisions(test, p, thr))
            res[f.held_out] = (s["f1"], s["f1_adaptive"], s["best_f1"])
        per[name] = res
        m = np.mean(list(res.values()), axis=0)
        print(f"| `{name}` | {m[0]:.3f} | {m[1]:.3f} | {m[2]:.3f} |")
        sys.stdout.flush()
    print("\nper cell (F1 / adaptive / ceiling; oracle rule):")
    for cell, o in oracle.items():
        print(f"  {cell:30s} " + "  ".join(f"{n} {per[n][cell][0]:.3f}/{per[n][cell][1]:.3f}/"
                                           f"{per[n][cell][2]:.3f}" for n in per)
              + f"  | oracle {o:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
