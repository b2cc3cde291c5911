"""Out-of-distribution folds: does a predictor travel to a receiver, a place, a city, a drive?

The folds come from ``features.splits.leave_one_out``: along ``receiver``, ``place`` and
``city`` each value is held out in turn, and along ``cell`` each dataset ("a receiver and a
drive it never saw"); a fold trains on no dataset that shares a drive with a held-out dataset
(the receivers of one car are one drive), and a cell trains on no dataset of its receiver
either. The models train on the training datasets' training blocks (every drive cut by time:
training, validation, test, guard gaps between), calibrate and tune their decision
threshold on the validation blocks, and are scored

- ``ID``: on the test blocks of their training datasets (after all training time), pooled;
- ``OOD``: on every row of the held-out datasets, pooled and per dataset.

Nothing of the held-out drives is seen before scoring: no normalisation, no calibration, no
threshold, no choice of family or feature set. The **pre-registered** configuration
(``stages.evaluate.preregistered``: the package's default model and feature set unless a
config says otherwise, fixed before any fold runs) is the reported figure of every fold; the
other families and feature sets are shown beside it, and the best of them per fold, picked
with the held-out labels, is an **oracle** row. In every fold the baselines are the C/N0
rule and the C/N0 + elevation rule tuned on the training folds, the C/N0 rule tuned on each
held-out dataset's own labels (``cn0_threshold_oracle``), and a leak probe: a 1-nearest
neighbour on elevation and azimuth alone (``nn_el_az_probe``), which can only score well when
training and test rows share sky tracks, i.e. when a fold leaks.

Scores (``folds.csv``): NLOS precision, recall and F1 at the model's own threshold; for the
learned (calibrated) models also the F1 with the *adaptive* threshold (``f1_adaptive``:
per receiver drive, the threshold maximising the F1 its own recent calibrated predictions
let one expect, causal and label-free: ``models.metrics.causal_thresholds``); the F1 at the
best threshold for those labels (``best_f1``: a diagnostic of the ranking, not reachable
without target labels), PR-AUC, the expected calibration error, and the pseudorange-error
regression (RMSE; sign and magnitude accuracy on errors beyond 10 m; the C/N0 rule's
class-median error is the baseline); the reliability curves behind the ECE
(``reliability.csv``); permutation importance on the held-out rows (``fold_importance.csv``);
for ``ablation_models`` the OOD F1 refitted without each feature in turn (``ablation.csv``);
training datasets, rows and seconds per job (``fold_training.csv``). Learned models run once
per seed of ``stages.evaluate.seeds``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from gnss_outliers.features.errors import MissingDataError
from gnss_outliers.features.lazy import lazy_module
from gnss_outliers.features.splits import (FOLD_AXES, Fold, TimeSplit, leave_one_out,
                                           table_properties)
from gnss_outliers.models.base import build_model, subsample_epochs
from gnss_outliers.models.importance import permutation_importance
from gnss_outliers.models.metrics import (average_precision, causal_thresholds,
                                          classification_metrics, expected_calibration_error,
                                          large_error_metrics, regression_metrics,
                                          reliability_curve, tune_threshold)

from .config import ExperimentConfig
from .errors import ConfigError
from .training import BASELINES, fit_timed, model_params

neighbors = lazy_module("sklearn.neighbors")   # the leak probe only

AXES = FOLD_AXES
#: the rules every fold trains next to the learned models
FOLD_BASELINES = ("cn0_threshold", "cn0_elevation_threshold")
#: the C/N0 rule tuned on the held-out dataset's own labels
ORACLE = "cn0_threshold_oracle"
#: the leak probe: 1-nearest neighbour on elevation and azimuth (rides on the C/N0 rule's job)
PROBE = "nn_el_az_probe"
#: the best learned row of a fold, picked with the held-out labels
BEST_ORACLE = "best learned (oracle)"
NOT_LEARNED = (*FOLD_BASELINES, *BASELINES, ORACLE, PROBE, BEST_ORACLE)
POOLED = "all held out"
#: errors beyond this (m) are "large" in the regression scores
LARGE_ERROR_M = 10.0
#: the file each table of :func:`fold_tables` is written to
FILES = {"folds": "folds.csv", "reliability": "reliability.csv",
         "importance": "fold_importance.csv", "ablation": "ablation.csv",
         "training": "fold_training.csv"}


@dataclass(frozen=True)
class FoldJob:
    """One model (with one feature set, optionally without one feature, at one seed) fitted
    once on the training datasets that ``folds`` share, and scored in each of them; plain
    data so that any backend can ship it."""

    kind: str
    params: dict
    feature_set: str          # the set asked for ("": the model's own parameters, the rules)
    folds: tuple[Fold, ...]   # every fold with this training set
    split: TimeSplit
    seed: int = 0
    drop: str = ""            # a feature left out (ablation); "" for the full set
    preregistered: bool = False
    importance_repeats: int = 3
    importance_rows: int = 5000
    max_train_rows: int = 0
    reliability_bins: int = 10
    probe_rows: int = 100_000

    @property
    def train_set(self) -> tuple[str, ...]:
        return self.folds[0].train

    def run(self, tables: dict[str, pd.DataFrame]) -> dict:
        return run_fold_job(self, tables)


def experiment_folds(tables: dict[str, pd.DataFrame], axis: str) -> list[Fold]:
    """The folds of ``axis`` over feature tables (their receiver / place / city / drive
    columns): ``features.splits.leave_one_out``."""
    if axis not in AXES:
        raise ConfigError(f"unknown leave-one-out axis '{axis}'; known: {list(AXES)}")
    try:
        props = table_properties(tables)
    except ValueError as exc:
        raise MissingDataError(str(exc)) from None
    needed = ("receiver",) if axis == "cell" else (axis,)
    for name, p in props.items():
        for a in needed:
            if p[a] == "unknown" and a not in tables[name].columns:
                raise MissingDataError(f"features of '{name}' carry no '{a}' column (the "
                                       f"catalog property leave-one-out folds group by)")
    return leave_one_out(props, axis)


def feature_set_variants(cfg: ExperimentConfig, kind: str) -> list[tuple[str, dict]]:
    """``(feature set, params)`` for each of ``stages.evaluate.feature_sets`` of a learned
    model; one entry ``("", its own params)`` when none is configured, and for the rules."""
    params = model_params(cfg, kind)
    if kind in (*BASELINES, *FOLD_BASELINES) or not cfg.stages.evaluate.feature_sets:
        return [("", params)]
    own = {k: v for k, v in params.items() if k != "feature_names"}
    return [(fs, {**own, "feature_set": fs}) for fs in cfg.stages.evaluate.feature_sets]


def is_preregistered(cfg: ExperimentConfig, kind: str, fs: str, params: dict) -> bool:
    """Whether (``kind``, feature set) is the experiment's pre-registered configuration."""
    pre = cfg.stages.evaluate.preregistered
    own = fs or build_model(kind, params).params.get("feature_set", "")
    return kind == pre.model and own == pre.feature_set


def fold_jobs(cfg: ExperimentConfig, tables: dict[str, pd.DataFrame],
              models: tuple[str, ...], split: TimeSplit) -> list[FoldJob]:
    """Every job of the configured axes. Folds with the same training datasets (e.g.
    ``receiver=novatel`` and ``city=hong_kong``, both trained on Berlin alone) share their
    jobs: each learned model of ``models`` with each of ``stages.evaluate.feature_sets``
    (else its own) at each seed (``seeds``; only the first for a feature set outside
    ``seeded_feature_sets``), its ablations (first seed, the folds of ``ablation_axes``),
    and the two rules (the oracle and the leak probe ride on the C/N0 rule's job)."""
    ev = cfg.stages.evaluate
    learned = [k for k in models if k not in BASELINES and k not in FOLD_BASELINES]
    seeds = tuple(int(x) for x in (ev.seeds or (cfg.seed,)))
    by_train: dict[tuple[str, ...], list[Fold]] = {}
    for axis in ev.leave_one_out:
        found = experiment_folds(tables, axis)
        if not found:
            raise ConfigError(f"stages.evaluate.leave_one_out: axis '{axis}' leaves no fold "
                              f"with a training dataset of another drive")
        for fold in found:
            by_train.setdefault(fold.train, []).append(fold)
    jobs = []
    for group in by_train.values():
        common = dict(split=split, importance_rows=ev.importance_rows,
                      max_train_rows=ev.max_train_rows, reliability_bins=ev.reliability_bins)
        ablated = tuple(f for f in group if f.axis in ev.ablation_axes)
        for kind in learned:
            for fs, params in feature_set_variants(cfg, kind):
                pre = is_preregistered(cfg, kind, fs, params)
                many = not ev.seeded_feature_sets or fs in ev.seeded_feature_sets
                for i, seed in enumerate(seeds if many else seeds[:1]):
                    jobs.append(FoldJob(kind, {**params, "seed": seed}, fs, tuple(group),
                                        seed=seed, preregistered=pre,
                                        importance_repeats=(ev.importance_repeats
                                                            if i == 0 else 0), **common))
                if kind in ev.ablation_models and ablated:
                    cols = build_model(kind, params).params["feature_names"]
                    rest = {k: v for k, v in params.items()
                            if k not in ("feature_set", "feature_names")}
                    for f in cols:
                        names = [c for c in cols if c != f]
                        jobs.append(FoldJob(kind, {**rest, "feature_names": names, "seed":
                                                   seeds[0]}, fs, ablated, seed=seeds[0],
                                            drop=f, importance_repeats=0, **common))
        for kind in FOLD_BASELINES:
            jobs.append(FoldJob(kind, model_params(cfg, kind), "", tuple(group), seed=seeds[0],
                                importance_repeats=0, **common))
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
          adaptive: np.ndarray | None = None, err_true: np.ndarray | None = None,
          err_pred: np.ndarray | None = None) -> dict:
    """Fold scores of probabilities ``p`` against labels ``y`` at ``threshold`` (and of the
    ``adaptive`` decisions, and of the error regression ``err_pred``, when given)."""
    c = classification_metrics(y, p >= threshold)
    two = 0 < y.sum() < len(y)
    out = {"n_rows": int(len(y)), "nlos_fraction": float(y.mean()) if len(y) else np.nan,
           "precision": c["nlos_precision"], "recall": c["nlos_recall"], "f1": c["nlos_f1"],
           "f1_adaptive": (classification_metrics(y, adaptive)["nlos_f1"]
                           if adaptive is not None else np.nan),
           "best_f1": tune_threshold(y, p)[1] if two else np.nan,
           "pr_auc": average_precision(y, p) if y.any() else np.nan,
           "ece": expected_calibration_error(y, p, bins), "threshold": float(threshold)}
    if err_true is not None and err_pred is not None:
        ok = np.isfinite(err_true) & np.isfinite(err_pred)
        out["rmse_m"] = regression_metrics(err_true[ok], err_pred[ok], bins=())["rmse_m"]
        big = large_error_metrics(err_true[ok], err_pred[ok], LARGE_ERROR_M)
        out.update({k: big[k] for k in ("n_large", "sign_accuracy_large",
                                         "magnitude_accuracy_large", "rmse_m_large",
                                         "sign_accuracy_large_neg", "rmse_m_large_neg")})
    return out


def _row(job: FoldJob, fold: Fold, model: str, test_kind: str, test_set: str,
         scores: dict) -> dict:
    return {"axis": fold.axis, "held_out": fold.held_out, "model": model,
            "feature_set": job.feature_set, "seed": job.seed, "drop": job.drop,
            "oracle": model == ORACLE, "preregistered": job.preregistered and model == job.kind,
            "held_out_datasets": "+".join(sorted(fold.test)),
            "train_datasets": "+".join(fold.train), "test_kind": test_kind,
            "test_set": test_set, **scores}


def _reliability(job: FoldJob, fold: Fold, test_kind: str, y, p) -> list[dict]:
    r = reliability_curve(y, p, job.reliability_bins)
    return [{"axis": fold.axis, "held_out": fold.held_out, "model": job.kind,
             "feature_set": job.feature_set, "test_kind": test_kind, "bin": i,
             "count": int(r["count"][i]), "sum_p": float(np.nan_to_num(r["mean_p"][i])
                                                          * r["count"][i]),
             "sum_nlos": float(np.nan_to_num(r["frac_nlos"][i]) * r["count"][i])}
            for i in range(job.reliability_bins)]


def sky_track_probe(train: pd.DataFrame, test: pd.DataFrame, max_rows: int,
                    seed: int = 0) -> np.ndarray:
    """NLOS decisions of a 1-nearest neighbour on (elevation, azimuth) alone, fitted on at
    most ``max_rows`` training rows: it knows nothing of the signal, so it scores well only
    where training rows saw the same sky tracks as the test (siblings, the same drive)."""
    if len(train) > max_rows:
        train = train.sample(max_rows, random_state=seed)

    def xy(df):
        el = np.radians(df["el_deg"].to_numpy(np.float64))
        az = np.radians(df["az_deg"].to_numpy(np.float64))
        # a point on the unit sphere: azimuth wraps, the zenith is one point
        return np.column_stack([np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.sin(el)])

    nn = neighbors.KNeighborsClassifier(n_neighbors=1).fit(xy(train), train["is_nlos"].to_numpy(bool))
    return nn.predict(xy(test)).astype(bool)


def run_fold_job(job: FoldJob, tables: dict[str, pd.DataFrame]) -> dict:
    """Fit ``job.kind`` once on the folds' training datasets and score it in and out of
    each fold."""
    train_df = pd.concat([tables[n] for n in job.train_set], ignore_index=True)
    blocks = job.split.split(train_df)
    train = _per_dataset(blocks["train"], job.max_train_rows)
    model, train_s = fit_timed(job.kind, job.params, train, blocks["val"])
    thr = float(model.threshold_)
    bins = job.reliability_bins
    learned = job.kind not in FOLD_BASELINES and job.kind not in BASELINES
    # each held-out dataset is predicted once (a model reads each dataset's tracks and epochs
    # on their own); a fold's pooled rows are the concatenation of its datasets
    held = sorted({n for f in job.folds for n in f.test})
    out = {n: model.predict_outputs(tables[n]) for n in held}
    p_id, e_id = model.predict_outputs(blocks["test"])
    scored: dict = {}

    def scores(name, df, p, e):
        if name not in scored:
            y = df["is_nlos"].to_numpy(bool)
            adaptive = adaptive_decisions(df, p, thr) if learned else None
            scored[name] = score(y, p, thr, bins, adaptive,
                                 df["pr_error_m"].to_numpy(np.float64), np.asarray(e))
        return scored[name]

    rows, reliability, importance = [], [], []
    probes = _probe_and_oracle(job, tables, blocks["train"], held) \
        if job.kind == "cn0_threshold" else {}
    for fold in job.folds:
        ood = pd.concat([tables[n] for n in fold.test], ignore_index=True)
        p_ood = np.concatenate([out[n][0] for n in fold.test])
        e_ood = np.concatenate([out[n][1] for n in fold.test])
        tests = [("ID", POOLED, "ID", blocks["test"], p_id, e_id),
                 ("OOD", POOLED, "+".join(fold.test), ood, p_ood, e_ood)]
        tests += [("OOD", n, n, tables[n], *out[n]) for n in fold.test]
        for kind, name, key, df, p, e in tests:
            rows.append(_row(job, fold, job.kind, kind, name, scores(key, df, p, e)))
            if learned and name == POOLED and not job.drop:
                reliability += _reliability(job, fold, kind, df["is_nlos"].to_numpy(bool), p)
        if probes:
            rows += _oracle_and_probe_rows(job, fold, tables, probes, bins)
        if learned and not job.drop and job.importance_repeats > 0:
            sub = _per_dataset(ood, job.importance_rows)
            if sub["is_nlos"].nunique() == 2:
                imp = permutation_importance(model, sub, n_repeats=job.importance_repeats,
                                             seed=job.seed, scores=("nlos_f1",))
                for col, v in (("model", job.kind), ("feature_set", job.feature_set),
                               ("held_out", fold.held_out), ("axis", fold.axis)):
                    imp.insert(0, col, v)
                imp["n_rows"] = int(len(sub))
                importance.append(imp)
    return {"kind": job.kind, "feature_set": job.feature_set, "drop": job.drop,
            "seed": job.seed, "folds": [(f.axis, f.held_out, list(f.test), list(f.excluded))
                                        for f in job.folds],
            "rows": rows, "reliability": reliability,
            "importance": pd.concat(importance, ignore_index=True) if importance
            else pd.DataFrame(), "train_s": train_s, "n_train_rows": int(len(train)),
            "threshold": thr, "train_datasets": list(job.train_set),
            "feature_names": list(model.feature_names_)}


def _probe_and_oracle(job: FoldJob, tables, train_block: pd.DataFrame, held) -> dict:
    """Per held-out dataset: labels, the oracle rule's probabilities and threshold (the C/N0
    rule tuned on the dataset's own labels), and the leak probe's decisions."""
    out = {}
    for n in held:
        df = tables[n]
        o = build_model("cn0_threshold", job.params).fit(df)
        out[n] = (df["is_nlos"].to_numpy(bool), o.predict_p_nlos(df), o.feature_threshold_,
                  sky_track_probe(train_block, df, job.probe_rows, job.seed))
    return out


def _oracle_and_probe_rows(job: FoldJob, fold: Fold, tables, probes: dict,
                           bins: int) -> list[dict]:
    """The oracle and the leak probe rows of one fold, per held-out dataset and pooled."""
    rows = []
    for n in fold.test:
        y, p, thr, q = probes[n]
        rows.append(_row(job, fold, ORACLE, "OOD", n, {**score(y, p, 0.5, bins),
                                                       "feature_threshold": thr}))
        rows.append(_row(job, fold, PROBE, "OOD", n, score(y, q.astype(np.float64), 0.5, bins)))
    y = np.concatenate([probes[n][0] for n in fold.test])
    rows.append(_row(job, fold, ORACLE, "OOD", POOLED,
                     score(y, np.concatenate([probes[n][1] for n in fold.test]), 0.5, bins)))
    rows.append(_row(job, fold, PROBE, "OOD", POOLED, score(
        y, np.concatenate([probes[n][3] for n in fold.test]).astype(np.float64), 0.5, bins)))
    return rows


# --------------------------------------------------------------------------- tables

#: the scores averaged over seeds in :func:`pooled_ood`
SCORES = ("precision", "recall", "f1", "f1_adaptive", "best_f1", "pr_auc", "ece", "rmse_m",
          "n_large", "sign_accuracy_large", "magnitude_accuracy_large", "rmse_m_large",
          "sign_accuracy_large_neg", "rmse_m_large_neg")
KEYS = ["axis", "held_out", "model", "feature_set"]


def fold_tables(results: list[dict]) -> dict[str, pd.DataFrame]:
    """``folds``, ``reliability``, ``importance``, ``ablation``, ``training`` and
    ``fold_sets`` tables from the jobs' results."""
    rows = pd.DataFrame([r for res in results for r in res["rows"]])
    full = rows[rows["drop"] == ""].drop(columns="drop").reset_index(drop=True)
    rel = pd.DataFrame([r for res in results for r in res["reliability"]])
    imps = [res["importance"] for res in results if len(res["importance"])]
    imp = pd.concat(imps, ignore_index=True) if imps else pd.DataFrame()
    abl = rows[(rows["test_kind"] == "OOD") & (rows["test_set"] == POOLED)
               & ~rows["model"].isin(NOT_LEARNED)].copy()
    base = abl[abl["drop"] == ""].set_index([*KEYS, "seed"])["f1"]
    abl = abl[abl["drop"] != ""]
    if len(abl):
        keys = list(zip(abl["axis"], abl["held_out"], abl["model"], abl["feature_set"],
                        abl["seed"]))
        abl["f1_all_features"] = [base.get(k, np.nan) for k in keys]
        abl["f1_gain_from_feature"] = abl["f1_all_features"] - abl["f1"]
        abl = abl[["axis", "held_out", "model", "feature_set", "drop", "f1", "f1_all_features",
                   "f1_gain_from_feature"]].rename(columns={"drop": "feature",
                                                            "f1": "f1_without"})
    training = pd.DataFrame([{"axis": a, "held_out": h, "model": r["kind"],
                              "feature_set": r["feature_set"], "seed": r["seed"],
                              "drop": r["drop"], "n_train_rows": r["n_train_rows"],
                              "train_s": r["train_s"], "threshold": r["threshold"]}
                             for r in results for a, h, _, _ in r["folds"]])
    sets = {}
    for r in results:
        for a, h, test, excluded in r["folds"]:
            sets.setdefault((a, h), {"axis": a, "held_out": h,
                                     "held_out_datasets": "+".join(sorted(test)),
                                     "train_datasets": "+".join(r["train_datasets"]),
                                     "excluded_datasets": "+".join(excluded)})
    fold_sets = pd.DataFrame(list(sets.values()))
    return {"folds": full, "reliability": rel, "importance": imp,
            "ablation": abl.reset_index(drop=True), "training": training,
            "fold_sets": fold_sets}


FILES["fold_sets"] = "fold_sets.csv"


def model_label(model: str, feature_set: str) -> str:
    return f"{model} [{feature_set}]" if feature_set else model


def _over_seeds(rows: pd.DataFrame, keys: list[str]) -> pd.DataFrame:
    """Rows of ``rows`` averaged over seeds per ``keys``, with ``f1_seed_std`` and
    ``n_seeds``."""
    scores = [c for c in SCORES if c in rows.columns]
    # a rule has no feature set: "" in memory, empty (NaN) when read back from folds.csv
    rows = rows.assign(feature_set=rows["feature_set"].fillna("").astype(str))
    agg = rows.groupby(keys, sort=False)
    out = agg[scores].mean()
    first = agg[[c for c in ("held_out_datasets", "train_datasets", "n_rows",
                             "nlos_fraction", "oracle", "preregistered") if c in rows]].first()
    out = pd.concat([first, out], axis=1)
    out["f1_seed_std"] = agg["f1"].std(ddof=0)
    out["n_seeds"] = agg["f1"].size()
    return out


def pooled_ood(folds: pd.DataFrame) -> pd.DataFrame:
    """One row per (axis, held-out value, model, feature set): the pooled OOD scores (mean
    over seeds) with the pooled ID F1 and ECE beside them, and per fold the best learned row
    picked with the held-out labels (``best learned (oracle)``)."""
    f = folds[folds["test_set"] == POOLED]
    ood = _over_seeds(f[f["test_kind"] == "OOD"], KEYS)
    idf = _over_seeds(f[f["test_kind"] == "ID"], KEYS)
    out = ood.copy()
    out["f1_id"] = idf["f1"].reindex(out.index)
    out["f1_adaptive_id"] = idf["f1_adaptive"].reindex(out.index)
    out["ece_id"] = idf["ece"].reindex(out.index)
    out = out.reset_index()
    learned = out[~out["model"].isin(NOT_LEARNED)]
    if len(learned):
        best = learned.loc[learned.groupby(["axis", "held_out"], sort=False)["f1"].idxmax()]
        best = best.assign(feature_set=[model_label(m, fs) for m, fs in
                                        zip(best["model"], best["feature_set"])],
                           model=BEST_ORACLE, oracle=True, preregistered=False)
        out = pd.concat([out, best], ignore_index=True)
    return out


def per_dataset_ood(folds: pd.DataFrame) -> pd.DataFrame:
    """The OOD scores of every held-out dataset on its own (mean over seeds)."""
    f = folds[(folds["test_kind"] == "OOD") & (folds["test_set"] != POOLED)]
    return _over_seeds(f, [*KEYS, "test_set"]).reset_index()


DECISIONS = {"f1": "the model's own threshold", "f1_adaptive": "the adaptive threshold"}


def distinct_folds(pooled: pd.DataFrame) -> pd.DataFrame:
    """``pooled`` without repeated folds: two axes that train and test on the same datasets
    (Berlin is the only M8T receiver, the only place and the only city of its kind, and its
    own cell) score the same rows; the first axis keeps them (receiver, place, city, cell)."""
    rank = pooled["axis"].map({a: i for i, a in enumerate(AXES)})
    first = pooled.assign(_r=rank).sort_values("_r", kind="stable").drop_duplicates(
        ["train_datasets", "held_out_datasets", "model", "feature_set"])
    return first.drop(columns="_r").sort_index()


def _mean(x) -> float:
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    return float(x.mean()) if len(x) else float("nan")


def aims(pooled: pd.DataFrame, column: str = "f1", folds: pd.DataFrame | None = None) -> dict:
    """The protocol's measured aims for the decisions of ``column`` (``f1``: the model's own
    threshold; ``f1_adaptive``: the adaptive one), for the pre-registered configuration:

    - ``cells``: per "receiver and drive never seen" cell, F1 minus the oracle rule's (the C/N0
      rule tuned on the cell's own labels): reached where >= 0 in every cell, and by >= 0.05
      on average;
    - ``ood_over_id``: per distinct fold, OOD F1 over the ID F1 of the same fold (>= 0.9 in
      every fold wanted);
    - ``axes``: per axis, the mean F1 of the pre-registered model, the training-fold rules, the
      oracle, the leak probe and the best learned row per fold (oracle);
    - ``leak_probe``: the folds where the elevation / azimuth nearest neighbour beats the
      oracle rule (none wanted: it would mean training rows shared sky tracks with the test);
    - ``te_lstm_minus_xgboost``: per feature set, the OOD F1 difference over distinct folds and
      seeds (mean, spread over folds, spread over seeds); the paper claims >= +0.05;
    - ``regression``: pre-registered model against the C/N0 rule's class-median error, mean over
      distinct folds: RMSE, and sign / magnitude accuracy on errors beyond 10 m."""
    out: dict = {}
    id_col = "f1_id" if column == "f1" else f"{column}_id"
    pre = pooled[pooled["preregistered"].astype(bool)]
    if pre.empty:
        return out
    label = model_label(pre["model"].iloc[0], pre["feature_set"].iloc[0])
    out["preregistered"] = label
    by = lambda model: pooled[pooled["model"] == model].set_index(["axis", "held_out"])
    rule, rule_el = by("cn0_threshold"), by("cn0_elevation_threshold")
    oracle, probe, best = by(ORACLE), by(PROBE), by(BEST_ORACLE)
    cells = pre[pre["axis"] == "cell"]
    if len(cells):
        keys = list(zip(cells["axis"], cells["held_out"]))
        margin = cells[column].to_numpy() - oracle["f1"].reindex(keys).to_numpy()
        out["cells"] = {
            "margin_over_oracle": {h: float(m) for h, m in zip(cells["held_out"], margin)},
            "f1": {h: float(v) for h, v in zip(cells["held_out"], cells[column])},
            "oracle_f1": {h: float(v) for h, v in
                          zip(cells["held_out"], oracle["f1"].reindex(keys))},
            "mean_f1": _mean(cells[column]), "mean_oracle_f1": _mean(oracle["f1"].reindex(keys)),
            "mean_margin": _mean(margin), "min_margin": float(np.nanmin(margin)),
            "reaches_oracle_in_every_cell": bool(np.nanmin(margin) >= 0),
            "beats_oracle_by_0.05_on_average": bool(_mean(margin) >= 0.05)}
    dpre = distinct_folds(pre)
    ratio = dpre[column] / dpre[id_col].where(dpre[id_col] > 0)
    out["ood_over_id"] = {
        "folds": {f"{a}={h}": float(r) for a, h, r in zip(dpre["axis"], dpre["held_out"], ratio)},
        "mean_ratio": _mean(ratio), "min_ratio": float(np.nanmin(ratio)) if len(ratio) else
        float("nan"), "at_least_0.9_in_every_fold": bool(np.nanmin(ratio) >= 0.9)
        if len(ratio) else False}
    out["axes"] = {}
    for axis, g in pre.groupby("axis", sort=False):
        keys = list(zip(g["axis"], g["held_out"]))
        out["axes"][axis] = {
            "folds": int(len(g)), label: _mean(g[column]),
            "cn0_threshold": _mean(rule["f1"].reindex(keys)),
            "cn0_elevation_threshold": _mean(rule_el["f1"].reindex(keys)),
            ORACLE: _mean(oracle["f1"].reindex(keys)), PROBE: _mean(probe["f1"].reindex(keys)),
            BEST_ORACLE: _mean(best["f1"].reindex(keys))}
    both = oracle[["f1"]].join(probe[["f1"]], lsuffix="_oracle", rsuffix="_probe",
                               how="inner")
    leaks = both[both["f1_probe"] > both["f1_oracle"]]
    out["leak_probe"] = {"folds_where_probe_beats_oracle": [f"{a}={h}" for a, h in leaks.index],
                         "max_probe_minus_oracle": float((both["f1_probe"]
                                                          - both["f1_oracle"]).max())
                         if len(both) else float("nan")}
    out["te_lstm_minus_xgboost"] = _te_vs_xgb(folds, column) if folds is not None else {}
    d_rule = distinct_folds(pooled[pooled["model"] == "cn0_threshold"])
    reg = {}
    for name, g in ((label, dpre), ("cn0_threshold (class-median error)", d_rule)):
        reg[name] = {k: _mean(g[k]) for k in ("rmse_m", "rmse_m_large", "sign_accuracy_large",
                                              "magnitude_accuracy_large",
                                              "sign_accuracy_large_neg") if k in g}
    out["regression"] = reg
    return out


def _te_vs_xgb(folds: pd.DataFrame, column: str) -> dict:
    """TE-LSTM minus XGBoost, pooled OOD, per (distinct fold, seed) and feature set."""
    f = folds[(folds["test_set"] == POOLED) & (folds["test_kind"] == "OOD")]
    f = f.assign(_r=f["axis"].map({a: i for i, a in enumerate(AXES)})).sort_values(
        "_r", kind="stable")
    first = f.drop_duplicates(["train_datasets", "held_out_datasets"])[["axis", "held_out"]]
    f = f.merge(first, on=["axis", "held_out"])
    out = {}
    for fs in sorted(set(f["feature_set"]) - {""}):
        a = f[(f["model"] == "te_lstm") & (f["feature_set"] == fs)]
        b = f[(f["model"] == "xgboost") & (f["feature_set"] == fs)]
        if a.empty or b.empty:
            continue
        # XGBoost with seed s against TE-LSTM with seed s; a single XGBoost seed pairs with all
        on = ["axis", "held_out", "seed"] if set(a["seed"]) <= set(b["seed"]) else \
            ["axis", "held_out"]
        m = a.merge(b[[*on, column]], on=on, suffixes=("_te", "_xgb"))
        d = m[f"{column}_te"] - m[f"{column}_xgb"]
        per_fold = m.assign(d=d).groupby(["axis", "held_out"])["d"]
        per_seed = m.assign(d=d).groupby("seed")["d"].mean()
        out[fs] = {"mean_ood_f1_te_lstm": _mean(m[f"{column}_te"]),
                   "mean_ood_f1_xgboost": _mean(m[f"{column}_xgb"]),
                   "difference": _mean(d), "spread_over_folds": float(per_fold.mean().std(ddof=0)),
                   "mean_spread_over_seeds": _mean(per_fold.std(ddof=0)),
                   "per_seed": {int(k): float(v) for k, v in per_seed.items()},
                   "folds": int(per_fold.ngroups), "seeds": int(m["seed"].nunique()),
                   "holds": bool(_mean(d) >= 0.05)}
    return out


def generalisation_statement(pooled: pd.DataFrame) -> str:
    """The pre-registered configuration's mean OOD F1 over the distinct folds, beside the
    training-fold rule, the oracle rule, and the family that scored best after the fact."""
    d = distinct_folds(pooled)
    pre = d[d["preregistered"].astype(bool)]
    learned = d[~d["model"].isin(NOT_LEARNED)]
    if pre.empty or learned.empty:
        return "No pre-registered learned model was evaluated in the folds."
    label = model_label(pre["model"].iloc[0], pre["feature_set"].iloc[0])
    rule = d[d["model"] == "cn0_threshold"]["f1"].mean()
    oracle = d[d["model"] == ORACLE]["f1"].mean()
    mean = learned.groupby(["model", "feature_set"])["f1"].mean().sort_values(ascending=False)
    (m1, f1s), v1 = mean.index[0], mean.iloc[0]
    return (f"Out of distribution, the pre-registered `{label}` scores a mean NLOS F1 of "
            f"{pre['f1'].mean():.3f} over {len(pre)} distinct folds; the training-fold C/N0 "
            f"rule {rule:.3f}, the C/N0 rule tuned on each held-out set's own labels (oracle) "
            f"{oracle:.3f}. Chosen after the fact, with the held-out labels (an oracle choice), "
            f"the best family would have been `{model_label(m1, f1s)}` at {v1:.3f}.")
