"""Leave-one-out folds along the catalog's receiver, place and city: does a predictor travel?

For an axis (``receiver``, ``place`` or ``city``: the properties every features row carries
from the catalog) each value is held out in turn: the models train on the datasets of every
other value (each split by its own time blocks: the training block fits, the validation
block calibrates and tunes the decision threshold) and are scored

- ``ID``: on the test blocks of their training datasets, pooled;
- ``OOD``: on every row of the held-out datasets, pooled and per dataset.

Nothing of the held-out group is seen before scoring: no normalisation, no calibration, no
threshold. In every fold the baselines are the C/N0 rule and the C/N0 + elevation rule tuned
on the training folds (what a user can do without labels of the target), and the C/N0 rule
tuned on each held-out dataset's own labels, marked as an **oracle** (what a user with
labelled target data gets).

Scores (``folds.csv``): NLOS precision, recall and F1 at the model's own threshold; for the
learned (calibrated) models also the F1 with the *adaptive* threshold (``f1_adaptive``:
per receiver drive, the threshold maximising the F1 its own recent calibrated predictions
let one expect, causal and label-free: ``models.metrics.causal_thresholds``); the F1 at the
best threshold for those labels (``best_f1``: a diagnostic of the ranking, not reachable
without target labels), PR-AUC and the expected calibration error; the reliability curves
behind the ECE (``reliability.csv``); permutation importance on the held-out rows
(``fold_importance.csv``); for ``ablation_models`` the OOD F1 refitted without each feature
in turn (``ablation.csv``); training rows and seconds per job (``fold_training.csv``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from gnss_outliers.features.errors import MissingDataError
from gnss_outliers.features.feature_sets import feature_set
from gnss_outliers.models.base import build_model, subsample_epochs
from gnss_outliers.models.importance import permutation_importance
from gnss_outliers.models.metrics import (average_precision, causal_thresholds,
                                          classification_metrics, expected_calibration_error,
                                          reliability_curve, tune_threshold)

from . import plots
from .config import ExperimentConfig
from .errors import ConfigError
from .training import BASELINES, fit_timed, model_params, split_blocks

AXES = ("receiver", "place", "city")
#: the rules every fold trains next to the learned models
FOLD_BASELINES = ("cn0_threshold", "cn0_elevation_threshold")
#: the C/N0 rule tuned on the held-out dataset's own labels
ORACLE = "cn0_threshold_oracle"
POOLED = "all held out"
#: the file each table of :func:`fold_tables` is written to
FILES = {"folds": "folds.csv", "reliability": "reliability.csv",
         "importance": "fold_importance.csv", "ablation": "ablation.csv",
         "training": "fold_training.csv"}


@dataclass(frozen=True)
class FoldJob:
    """One model (with one feature set, optionally without one feature) in one fold; plain
    data so that any backend can ship it."""

    kind: str
    params: dict
    feature_set: str          # the set asked for ("": the model's own parameters, the rules)
    axis: str
    held_out: str
    train_set: tuple[str, ...]
    test_sets: tuple[str, ...]
    split: tuple[float, float, float]
    seed: int = 0
    drop: str = ""            # a feature left out (ablation); "" for the full set
    importance_repeats: int = 3
    importance_rows: int = 5000
    max_train_rows: int = 0
    reliability_bins: int = 10

    @property
    def fold(self) -> str:
        return f"{self.axis}={self.held_out}"

    @property
    def train_name(self) -> str:
        return f"all but {self.fold}"

    def run(self, tables: dict[str, pd.DataFrame]) -> dict:
        return run_fold_job(self, tables)


def fold_groups(tables: dict[str, pd.DataFrame], axis: str) -> dict[str, list[str]]:
    """``{value: [datasets]}`` of ``axis`` over the feature tables (one value per dataset)."""
    if axis not in AXES:
        raise ConfigError(f"unknown leave-one-out axis '{axis}'; known: {list(AXES)}")
    groups: dict[str, list[str]] = {}
    for name, df in sorted(tables.items()):
        if axis not in df.columns:
            raise MissingDataError(f"features of '{name}' carry no '{axis}' column (the catalog "
                                   f"property leave-one-out folds group by)")
        values = pd.unique(df[axis].astype(str))
        if len(values) != 1:
            raise MissingDataError(f"features of '{name}' hold {len(values)} values of "
                                   f"'{axis}': {sorted(values)[:5]}")
        groups.setdefault(str(values[0]), []).append(name)
    return dict(sorted(groups.items()))


def feature_set_variants(cfg: ExperimentConfig, kind: str) -> list[tuple[str, dict]]:
    """``(feature set, params)`` for each of ``stages.evaluate.feature_sets`` of a learned
    model; one entry ``("", its own params)`` when none is configured, and for the rules."""
    params = model_params(cfg, kind)
    if kind in (*BASELINES, *FOLD_BASELINES) or not cfg.stages.evaluate.feature_sets:
        return [("", params)]
    own = {k: v for k, v in params.items() if k != "feature_names"}
    return [(fs, {**own, "feature_set": fs}) for fs in cfg.stages.evaluate.feature_sets]


def fold_jobs(cfg: ExperimentConfig, tables: dict[str, pd.DataFrame],
              models: tuple[str, ...]) -> list[FoldJob]:
    """Every job of the configured leave-one-out axes: per fold, each learned model of
    ``models`` with each of ``stages.evaluate.feature_sets`` (else its own), its ablations,
    and the two rules (the oracle rides on the C/N0 rule's job)."""
    ev = cfg.stages.evaluate
    learned = [k for k in models if k not in BASELINES and k not in FOLD_BASELINES]
    jobs = []
    for axis in ev.leave_one_out:
        groups = fold_groups(tables, axis)
        if len(groups) < 2:
            raise ConfigError(f"stages.evaluate.leave_one_out: axis '{axis}' has one value "
                              f"({next(iter(groups))}) over the datasets: nothing to hold out")
        for value, held in groups.items():
            train = tuple(n for n in sorted(tables) if n not in held)
            common = dict(axis=axis, held_out=value, train_set=train, test_sets=tuple(held),
                          split=tuple(cfg.stages.train.split), seed=int(cfg.seed),
                          importance_repeats=ev.importance_repeats,
                          importance_rows=ev.importance_rows, max_train_rows=ev.max_train_rows,
                          reliability_bins=ev.reliability_bins)
            for kind in learned:
                for fs, params in feature_set_variants(cfg, kind):
                    jobs.append(FoldJob(kind, params, fs, **common))
                    if kind in ev.ablation_models and axis in ev.ablation_axes:
                        cols = build_model(kind, params).params["feature_names"]
                        rest = {k: v for k, v in params.items()
                                if k not in ("feature_set", "feature_names")}
                        for f in cols:
                            names = [c for c in cols if c != f]
                            jobs.append(FoldJob(kind, {**rest, "feature_names": names}, fs,
                                                drop=f, **{**common, "importance_repeats": 0}))
            for kind in FOLD_BASELINES:
                jobs.append(FoldJob(kind, model_params(cfg, kind), "", **common))
    return jobs


# --------------------------------------------------------------------------- one job

def _per_dataset(df: pd.DataFrame, max_rows: int) -> pd.DataFrame:
    """At most about ``max_rows`` rows, each dataset in proportion (runs of epochs)."""
    if not max_rows or len(df) <= max_rows:
        return df
    parts = [subsample_epochs(g, max(1, int(max_rows * len(g) / len(df))))
             for _, g in df.groupby("dataset", sort=True)]
    return pd.concat(parts).sort_index()


def adaptive_decisions(df: pd.DataFrame, p: np.ndarray, threshold: float) -> np.ndarray:
    """NLOS decisions at the causal, label-free threshold of each dataset (receiver drive):
    ``models.metrics.causal_thresholds`` over the model's own calibrated predictions."""
    out = np.zeros(len(df), bool)
    for _, idx in df.groupby("dataset", sort=False).indices.items():
        thr = causal_thresholds(df["time_gps_s"].to_numpy()[idx], p[idx], threshold)
        out[idx] = p[idx] >= thr
    return out


def score(y: np.ndarray, p: np.ndarray, threshold: float, bins: int = 10,
          adaptive: np.ndarray | None = None) -> dict:
    """Fold scores of probabilities ``p`` against labels ``y`` at ``threshold`` (and of the
    ``adaptive`` decisions, when given)."""
    c = classification_metrics(y, p >= threshold)
    two = 0 < y.sum() < len(y)
    return {"n_rows": int(len(y)), "nlos_fraction": float(y.mean()) if len(y) else np.nan,
            "precision": c["nlos_precision"], "recall": c["nlos_recall"], "f1": c["nlos_f1"],
            "f1_adaptive": (classification_metrics(y, adaptive)["nlos_f1"]
                            if adaptive is not None else np.nan),
            "best_f1": tune_threshold(y, p)[1] if two else np.nan,
            "pr_auc": average_precision(y, p) if y.any() else np.nan,
            "ece": expected_calibration_error(y, p, bins), "threshold": float(threshold)}


def _row(job: FoldJob, model: str, test_kind: str, test_set: str, scores: dict) -> dict:
    return {"axis": job.axis, "held_out": job.held_out, "model": model,
            "feature_set": job.feature_set, "drop": job.drop, "oracle": model == ORACLE,
            "held_out_datasets": "+".join(sorted(job.test_sets)), "test_kind": test_kind,
            "test_set": test_set, **scores}


def _reliability(job: FoldJob, test_kind: str, y, p) -> list[dict]:
    r = reliability_curve(y, p, job.reliability_bins)
    return [{"axis": job.axis, "held_out": job.held_out, "model": job.kind,
             "feature_set": job.feature_set, "test_kind": test_kind, "bin": i,
             "count": int(r["count"][i]), "sum_p": float(np.nan_to_num(r["mean_p"][i])
                                                          * r["count"][i]),
             "sum_nlos": float(np.nan_to_num(r["frac_nlos"][i]) * r["count"][i])}
            for i in range(job.reliability_bins)]


def run_fold_job(job: FoldJob, tables: dict[str, pd.DataFrame]) -> dict:
    """Fit ``job.kind`` on the training folds and score it in and out of the fold."""
    train_df = pd.concat([tables[n] for n in job.train_set], ignore_index=True)
    blocks = split_blocks(train_df, job.split)
    train = _per_dataset(blocks["train"], job.max_train_rows)
    model, train_s = fit_timed(job.kind, job.params, train, blocks["val"])
    thr = float(model.threshold_)
    bins = job.reliability_bins
    ood = pd.concat([tables[n] for n in job.test_sets], ignore_index=True)
    # each held-out dataset is predicted once; the pooled rows are their concatenation (a
    # model reads each dataset's tracks and epochs on their own)
    p_held = {n: model.predict_p_nlos(tables[n]) for n in job.test_sets}
    tests = [("ID", POOLED, blocks["test"], model.predict_p_nlos(blocks["test"])),
             ("OOD", POOLED, ood, np.concatenate([p_held[n] for n in job.test_sets]))]
    tests += [("OOD", n, tables[n], p_held[n]) for n in job.test_sets]
    rows, reliability = [], []
    learned = job.kind not in FOLD_BASELINES and job.kind not in BASELINES
    for kind, name, df, p in tests:
        y = df["is_nlos"].to_numpy(bool)
        adaptive = adaptive_decisions(df, p, thr) if learned else None
        rows.append(_row(job, job.kind, kind, name, score(y, p, thr, bins, adaptive)))
        if learned and name == POOLED and not job.drop:
            reliability += _reliability(job, kind, y, p)
    if job.kind == "cn0_threshold":
        # the oracle: the same rule tuned on each held-out dataset's own labels
        ys, ps = [], []
        for n in job.test_sets:
            df = tables[n]
            o = build_model("cn0_threshold", job.params).fit(df)
            y, p = df["is_nlos"].to_numpy(bool), o.predict_p_nlos(df)
            ys.append(y)
            ps.append(p)
            rows.append(_row(job, ORACLE, "OOD", n, {**score(y, p, 0.5, bins),
                                                     "feature_threshold": o.feature_threshold_}))
        rows.append(_row(job, ORACLE, "OOD", POOLED,
                         score(np.concatenate(ys), np.concatenate(ps), 0.5, bins)))
    importance = pd.DataFrame()
    if learned and not job.drop and job.importance_repeats > 0:
        sub = _per_dataset(ood, job.importance_rows)
        if sub["is_nlos"].nunique() == 2:
            importance = permutation_importance(model, sub, n_repeats=job.importance_repeats,
                                                seed=job.seed, scores=("nlos_f1",))
            for col, v in (("model", job.kind), ("feature_set", job.feature_set),
                           ("held_out", job.held_out), ("axis", job.axis)):
                importance.insert(0, col, v)
            importance["n_rows"] = int(len(sub))
    return {"kind": job.kind, "feature_set": job.feature_set, "axis": job.axis,
            "held_out": job.held_out, "drop": job.drop, "rows": rows,
            "reliability": reliability, "importance": importance, "train_s": train_s,
            "n_train_rows": int(len(train)), "threshold": thr,
            "feature_names": list(model.feature_names_)}


# --------------------------------------------------------------------------- tables

def fold_tables(results: list[dict]) -> dict[str, pd.DataFrame]:
    """``folds``, ``reliability``, ``importance``, ``ablation`` and ``training`` tables from
    the jobs' results."""
    rows = pd.DataFrame([r for res in results for r in res["rows"]])
    full = rows[rows["drop"] == ""].drop(columns="drop").reset_index(drop=True)
    rel = pd.DataFrame([r for res in results for r in res["reliability"]])
    imps = [res["importance"] for res in results if len(res["importance"])]
    imp = pd.concat(imps, ignore_index=True) if imps else pd.DataFrame()
    abl = rows[(rows["test_kind"] == "OOD") & (rows["test_set"] == POOLED)
               & ~rows["oracle"]].copy()
    base = abl[abl["drop"] == ""].set_index(["axis", "held_out", "model", "feature_set"])["f1"]
    abl = abl[abl["drop"] != ""]
    if len(abl):
        keys = list(zip(abl["axis"], abl["held_out"], abl["model"], abl["feature_set"]))
        abl["f1_all_features"] = [base.get(k, np.nan) for k in keys]
        abl["f1_gain_from_feature"] = abl["f1_all_features"] - abl["f1"]
        abl = abl[["axis", "held_out", "model", "feature_set", "drop", "f1", "f1_all_features",
                   "f1_gain_from_feature"]].rename(columns={"drop": "feature",
                                                            "f1": "f1_without"})
    training = pd.DataFrame([{"axis": r["axis"], "held_out": r["held_out"], "model": r["kind"],
                              "feature_set": r["feature_set"], "drop": r["drop"],
                              "n_train_rows": r["n_train_rows"], "train_s": r["train_s"],
                              "threshold": r["threshold"]} for r in results])
    return {"folds": full, "reliability": rel, "importance": imp,
            "ablation": abl.reset_index(drop=True), "training": training}


def model_label(model: str, feature_set: str) -> str:
    return f"{model} [{feature_set}]" if feature_set else model


def pooled_ood(folds: pd.DataFrame) -> pd.DataFrame:
    """One row per (axis, held-out value, model, feature set): the pooled OOD scores with the
    pooled ID F1 and ECE beside them."""
    f = folds[folds["test_set"] == POOLED]
    keys = ["axis", "held_out", "model", "feature_set"]
    ood = f[f["test_kind"] == "OOD"].set_index(keys)
    idf = f[f["test_kind"] == "ID"].set_index(keys)
    out = ood[["held_out_datasets", "n_rows", "nlos_fraction", "precision", "recall", "f1",
               "f1_adaptive", "best_f1", "pr_auc", "ece", "oracle"]].copy()
    out["f1_id"] = idf["f1"].reindex(out.index)
    out["f1_adaptive_id"] = idf["f1_adaptive"].reindex(out.index)
    out["ece_id"] = idf["ece"].reindex(out.index)
    return out.reset_index()


DECISIONS = {"f1": "the model's own threshold", "f1_adaptive": "the adaptive threshold"}


def distinct_folds(pooled: pd.DataFrame) -> pd.DataFrame:
    """``pooled`` without repeated folds: two axes holding out the same datasets (Berlin is
    the only M8T receiver, the only place and the only city of its kind) train and test on
    the same rows; the first axis keeps them (receiver, then place, then city)."""
    rank = pooled["axis"].map({a: i for i, a in enumerate(AXES)})
    first = pooled.assign(_r=rank).sort_values("_r", kind="stable").drop_duplicates(
        ["held_out_datasets", "model", "feature_set"])
    return first.drop(columns="_r").sort_index()


def aims(pooled: pd.DataFrame, column: str = "f1") -> dict:
    """The issue's measured aims, per learned model and feature set, for the decisions of
    ``column`` (``f1``: the model's threshold; ``f1_adaptive``: the adaptive one):

    - ``loro``: in every leave-one-receiver-out fold, OOD F1 minus the training-fold C/N0
      rule's (``min_margin`` >= 0.10 wanted) and the mean F1 against the oracle's mean;
    - ``ood_over_id``: mean OOD F1 over the mean ID F1 of the same folds (>= 0.8 wanted);
    - ``te_lstm_minus_xgboost``: mean OOD F1 difference over the folds per feature set
      (>= 0.05 wanted).

    Means run over the distinct folds (:func:`distinct_folds`)."""
    out: dict = {"loro": {}, "ood_over_id": {}, "te_lstm_minus_xgboost": {}}
    id_col = "f1_id" if column == "f1" else f"{column}_id"
    learned = distinct_folds(pooled)
    learned = learned[~learned["model"].isin((*FOLD_BASELINES, ORACLE, *BASELINES))]
    rule = pooled[pooled["model"] == "cn0_threshold"].set_index(["axis", "held_out"])["f1"]
    oracle = pooled[pooled["model"] == ORACLE].set_index(["axis", "held_out"])["f1"]
    for (model, fs), g in learned.groupby(["model", "feature_set"], sort=True):
        label = model_label(model, fs)
        r = g[g["axis"] == "receiver"]
        if len(r):
            keys = list(zip(r["axis"], r["held_out"]))
            margin = r[column].to_numpy() - rule.reindex(keys).to_numpy()
            out["loro"][label] = {
                "folds": {h: float(m) for h, m in zip(r["held_out"], margin)},
                "min_margin": float(np.min(margin)), "mean_f1": float(r[column].mean()),
                "oracle_mean_f1": float(oracle.reindex(keys).mean()),
                "beats_rule_by_0.10_everywhere": bool(np.min(margin) >= 0.10),
                "reaches_oracle_on_average": bool(r[column].mean()
                                                  >= oracle.reindex(keys).mean())}
        out["ood_over_id"][label] = {
            "mean_ood_f1": float(g[column].mean()), "mean_id_f1": float(g[id_col].mean()),
            "ratio": float(g[column].mean() / g[id_col].mean()) if g[id_col].mean() > 0
            else float("nan"),
            "min_fold_ratio": float(np.min(g[column] / g[id_col].where(g[id_col] > 0)))}
    for fs in sorted(set(learned["feature_set"])):
        a = learned[(learned["model"] == "te_lstm") & (learned["feature_set"] == fs)]
        b = learned[(learned["model"] == "xgboost") & (learned["feature_set"] == fs)]
        if len(a) and len(b):
            m = a.merge(b, on=["axis", "held_out"], suffixes=("_te", "_xgb"))
            d = m[f"{column}_te"] - m[f"{column}_xgb"]
            out["te_lstm_minus_xgboost"][fs] = {
                "mean_ood_f1_te_lstm": float(m[f"{column}_te"].mean()),
                "mean_ood_f1_xgboost": float(m[f"{column}_xgb"].mean()),
                "difference": float(d.mean()), "holds": bool(d.mean() >= 0.05)}
    return out


def generalisation_statement(pooled: pd.DataFrame) -> str:
    """Which model family generalises best (mean OOD F1 over the distinct folds) and by how
    much."""
    pooled = distinct_folds(pooled)
    learned = pooled[~pooled["model"].isin((*FOLD_BASELINES, ORACLE, *BASELINES))]
    if learned.empty:
        return "No learned model was evaluated in the folds."
    mean = learned.groupby(["model", "feature_set"])["f1"].mean().sort_values(ascending=False)
    (m1, f1s), v1 = mean.index[0], mean.iloc[0]
    other = mean[[m != m1 for m, _ in mean.index]]
    rule = pooled[pooled["model"] == "cn0_threshold"]["f1"].mean()
    oracle = pooled[pooled["model"] == ORACLE]["f1"].mean()
    n = int(((learned["model"] == m1) & (learned["feature_set"] == f1s)).sum())
    text = (f"Out of distribution, `{m1}` on the `{f1s}` features generalises best: mean NLOS "
            f"F1 {v1:.3f} over {n} distinct folds")
    if len(other):
        (m2, f2s), v2 = other.index[0], other.iloc[0]
        text += f", {v1 - v2:+.3f} ahead of the next family, `{m2}` on `{f2s}` ({v2:.3f})"
    text += (f"; the training-fold C/N0 rule reaches {rule:.3f} and the target-tuned oracle "
             f"rule {oracle:.3f} on the same folds.")
    return text


# --------------------------------------------------------------------------- report

def fold_figures(tables: dict[str, pd.DataFrame]) -> dict[str, bytes]:
    """A heat map of OOD F1 per fold and the reliability diagrams (ID and OOD, pooled over
    the folds) per model."""
    figs = {}
    pooled = pooled_ood(tables["folds"])
    if len(pooled):
        pooled = pooled.assign(label=[model_label(m, f) for m, f in
                                      zip(pooled["model"], pooled["feature_set"])],
                               fold=pooled["axis"] + "=" + pooled["held_out"])
        t = pooled.pivot_table(index="label", columns="fold", values="f1", aggfunc="first")
        figs["fold_ood_f1.png"] = plots.heatmap_png(
            t.to_numpy(), list(t.index), list(t.columns),
            "NLOS F1 on the held-out group (rows: model [feature set])")
    rel = tables["reliability"]
    if len(rel):
        for model, g in rel.groupby("model", sort=True):
            curves = {}
            for (fs, kind), h in g.groupby(["feature_set", "test_kind"], sort=True):
                agg = h.groupby("bin")[["count", "sum_p", "sum_nlos"]].sum()
                ok = agg["count"] > 0
                curves[f"{fs} {kind}"] = (
                    (agg["sum_p"][ok] / agg["count"][ok]).to_numpy(),
                    (agg["sum_nlos"][ok] / agg["count"][ok]).to_numpy(),
                    agg["count"][ok].to_numpy())
            figs[f"reliability_{model}.png"] = plots.reliability_png(
                curves, f"{model}: reliability, pooled over the folds")
    return figs


def _md(df: pd.DataFrame, nd: int = 3) -> str:
    def cell(v):
        if isinstance(v, (float, np.floating)):
            return "n/a" if not np.isfinite(v) else f"{v:.{nd}f}"
        return str(v)
    cols = [str(c) for c in df.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(cell(v) for v in r) + " |" for r in df.itertuples(index=False)]
    return "\n".join(lines)


def fold_report(tables: dict[str, pd.DataFrame], figures: dict[str, bytes]) -> list[str]:
    """The markdown lines of the leave-one-out part of the report."""
    pooled = pooled_ood(tables["folds"])
    if pooled.empty:
        return []
    lines = ["## Leave-one-out: receiver, place, city", "",
             generalisation_statement(pooled), ""]
    for column, how in DECISIONS.items():
        lines += [f"### Aims, deciding at {how}", ""] + _aim_lines(aims(pooled, column)) + [""]
    lines += _fold_tables(pooled, tables, figures)
    return lines


def _aim_lines(a: dict) -> list[str]:
    lines = []
    for label, d in a["loro"].items():
        folds = ", ".join(f"{h} {m:+.2f}" for h, m in d["folds"].items())
        lines.append(f"- `{label}`, leave one receiver out: margin over the training-fold "
                     f"C/N0 rule {folds} (least {d['min_margin']:+.2f}: "
                     f"{'reached' if d['beats_rule_by_0.10_everywhere'] else 'NOT reached'} "
                     f"the +0.10 aim); mean F1 {d['mean_f1']:.3f} vs the oracle rule's "
                     f"{d['oracle_mean_f1']:.3f} ("
                     f"{'reaches' if d['reaches_oracle_on_average'] else 'does NOT reach'} it).")
    for label, d in a["ood_over_id"].items():
        lines.append(f"- `{label}`: mean OOD F1 {d['mean_ood_f1']:.3f} / mean ID F1 "
                     f"{d['mean_id_f1']:.3f} = {d['ratio']:.2f} (aim >= 0.80; least fold "
                     f"{d['min_fold_ratio']:.2f}).")
    for fs, d in a["te_lstm_minus_xgboost"].items():
        lines.append(f"- TE-LSTM vs XGBoost on `{fs}`: mean OOD F1 {d['mean_ood_f1_te_lstm']:.3f}"
                     f" vs {d['mean_ood_f1_xgboost']:.3f}, difference {d['difference']:+.3f} "
                     f"({'holds' if d['holds'] else 'does NOT hold'}: the paper's +0.05).")
    return lines


def _fold_tables(pooled: pd.DataFrame, tables: dict, figures: dict) -> list[str]:
    lines = []
    show = pooled.assign(model=[model_label(m, f) + (" (oracle)" if o else "")
                                for m, f, o in zip(pooled["model"], pooled["feature_set"],
                                                   pooled["oracle"])])
    for axis, g in show.groupby("axis", sort=False):
        lines += [f"### Held out by {axis} (pooled over the held-out datasets)", "",
                  "OOD scores at the model's own threshold; `f1_adaptive` with the causal, "
                  "label-free adaptive threshold; `best_f1` at the best threshold for the "
                  "held-out labels (a ranking diagnostic); `f1_id` on the training datasets' "
                  "test blocks.", "",
                  _md(g[["held_out", "model", "n_rows", "nlos_fraction", "precision", "recall",
                         "f1", "f1_adaptive", "best_f1", "pr_auc", "ece", "f1_id",
                         "ece_id"]]), ""]
    per = tables["folds"]
    per = per[(per["test_kind"] == "OOD") & (per["test_set"] != POOLED)]
    if len(per):
        per = per.assign(model=[model_label(m, f) for m, f in zip(per["model"],
                                                                  per["feature_set"])])
        t = per.pivot_table(index="model", columns="test_set", values="f1", aggfunc="mean")
        lines += ["### OOD NLOS F1 per held-out dataset (mean over the folds holding it out)", "",
                  _md(t.reset_index()), ""]
    if "fold_ood_f1.png" in figures:
        lines += ["![OOD F1 per fold](figures/fold_ood_f1.png)", ""]
    imp = tables["importance"]
    if len(imp):
        t = imp.groupby(["model", "feature_set", "feature"])["importance_mean"].mean()
        lines += ["### Permutation importance on the held-out rows (drop in NLOS F1, mean "
                  "over the folds)", ""]
        for fs, g in t.groupby(level="feature_set"):
            u = g.droplevel("feature_set").unstack("feature")
            order = ([c for c in feature_set(fs).columns if c in u.columns] if fs
                     else list(u.columns))
            lines += [f"`{fs or 'the models own'}` features:", "", _md(u[order].reset_index()),
                      ""]
    abl = tables["ablation"]
    if len(abl):
        t = abl.groupby(["model", "feature_set", "feature"], sort=False)[
            ["f1_without", "f1_all_features", "f1_gain_from_feature"]].mean().reset_index()
        lines += ["### OOD F1 with and without each feature (refitted; mean over the "
                  "ablation folds)", "", _md(t), ""]
    rel = [k for k in figures if k.startswith("reliability_")]
    if rel:
        lines += ["### Calibration", "",
                  "ECE over 10 equal-width bins; probabilities calibrated on the training "
                  "folds' validation blocks. Reliability diagrams pooled over the folds:", ""]
        lines += [f"![{k}](figures/{k})" for k in rel] + [""]
    tr = tables["training"]
    if len(tr):
        t = tr[tr["drop"] == ""].groupby(["model", "feature_set"])[
            ["n_train_rows", "train_s"]].mean().reset_index()
        lines += ["### Training cost per fold (mean; shared 2-core machine)", "", _md(t, 1), ""]
    return lines
