"""Out-of-distribution folds: grouping by the catalog's properties, no training dataset on a
held-out drive, nothing of the held-out group fitted, the oracle and the leak probe, seeds,
the pre-registered configuration, the fold tables, the report, and a shifted receiver
scale."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from feature_frames import context, synthetic_features

from gnss_outliers.features.errors import MissingDataError
from gnss_outliers.features.splits import TimeSplit
from gnss_outliers.pipelines import crosseval, folds
from gnss_outliers.pipelines.config import ExperimentConfig
from gnss_outliers.pipelines.errors import ConfigError

SMALL = {"xgboost": {"n_estimators": 15, "max_depth": 3},
         "lstm": {"hidden": 8, "max_epochs": 2, "window_length": 4, "num_threads": 1}}
# two receivers (the second reads 9 dB lower) at two places in two cities; catalog names,
# the properties come from the frames
HK1, HK2 = "urbannav_hk2021_tst_ublox", "urbannav_hk2021_tst_xiaomi"
B1, B2 = "smartloc_berlin", "smartloc_berlin_rtklib"
DATASETS = {HK1: ("rx1", "hk_a", "hong_kong", 0.0, 1),
            HK2: ("rx2", "hk_a", "hong_kong", -9.0, 2),
            B1: ("rx1", "berlin", "berlin", 0.0, 3),
            B2: ("rx2", "berlin", "berlin", -9.0, 4)}


@pytest.fixture(scope="module")
def tables():
    out = {}
    for name, (rx, place, city, offset, seed) in DATASETS.items():
        df = synthetic_features(name, n_epochs=120, n_sats=7, seed=seed, cn0_offset_db=offset,
                                t0_gps_s=1.24e9 + 1e5 * seed)
        out[name] = df.assign(receiver=rx, place=place, city=city)
    return out


def _cfg(tmp_path, **evaluate) -> ExperimentConfig:
    return ExperimentConfig.model_validate({
        "experiment": "folds", "datasets": sorted(DATASETS),
        "workspace": str(tmp_path / "ws"),
        "tracking": {"uri": f"sqlite:///{tmp_path / 'ws' / 'mlflow.db'}"},
        "parallel": {"backend": "sequential", "n_jobs": 1},
        "stages": {"train": {"models": ["xgboost"], "params": SMALL},
                   "evaluate": {"leave_one_out": ["receiver", "city"],
                                "feature_sets": ["paper", "invariant"],
                                "importance_repeats": 2, "importance_rows": 300,
                                **evaluate}}})


def _split(tables) -> TimeSplit:
    return TimeSplit.from_frames(tables.values())


def _jobs(cfg, tables, models=("xgboost",)):
    return folds.fold_jobs(cfg, tables, models, _split(tables))


def _groups(tables, axis):
    return {f.held_out: list(f.test) for f in folds.experiment_folds(tables, axis)}


def test_groups_follow_the_catalog_properties(tables):
    assert _groups(tables, "receiver") == {"rx1": [B1, HK1], "rx2": [B2, HK2]}
    assert _groups(tables, "place") == {"berlin": [B1, B2], "hk_a": [HK1, HK2]}
    assert _groups(tables, "cell") == {n: [n] for n in sorted(tables)}
    with pytest.raises(MissingDataError, match=f"'{HK1}' carry no 'city'"):
        folds.experiment_folds({HK1: tables[HK1].drop(columns="city"),
                                B1: tables[B1]}, "city")
    mixed = tables[HK1].copy()
    mixed.loc[mixed.index[:5], "receiver"] = "other"
    with pytest.raises(MissingDataError, match="2 values of 'receiver'"):
        folds.experiment_folds({"x": mixed}, "receiver")
    with pytest.raises(ConfigError, match="unknown leave-one-out axis"):
        folds.experiment_folds(tables, "year")


def test_jobs_per_fold_hold_the_group_out(tables, tmp_path):
    cfg = _cfg(tmp_path, ablation_models=["xgboost"], ablation_axes=["city"])
    jobs = _jobs(cfg, tables, ("xgboost", "cn0_threshold", "elevation_threshold"))
    for j in jobs:
        held = set(_groups(tables, j.folds[0].axis)[j.folds[0].held_out])
        assert set(j.folds[0].test) == held and not held & set(j.train_set)
        assert set(j.train_set) | held == set(tables)     # no drive shared: nothing excluded
    full = [j for j in jobs if j.kind == "xgboost" and not j.drop]
    assert len(full) == 4 * 2                  # 4 folds x 2 feature sets
    assert {j.params["feature_set"] for j in full} == {"paper", "invariant"}
    assert [j.preregistered for j in full].count(True) == 4   # xgboost [invariant], per fold
    ablation = [j for j in jobs if j.drop]
    assert {j.folds[0].axis for j in ablation} == {"city"}
    assert len(ablation) == 2 * (5 + 9)        # 2 city folds x the columns of both sets
    assert all(j.drop not in j.params["feature_names"] for j in ablation)
    rules = [j for j in jobs if j.kind in folds.FOLD_BASELINES]
    assert len(rules) == 4 * 2
    # a one-valued axis has nothing to hold out
    one = {n: t.assign(city="x") for n, t in tables.items()}
    with pytest.raises(ConfigError, match="axis 'city' leaves no fold"):
        _jobs(cfg, one)


def test_no_fold_trains_on_a_sibling_of_a_held_out_dataset(tables, tmp_path):
    # HK1 and HK2 ride one car (one drive, the same epochs)
    car = {n: (t.assign(drive="hk_car", time_gps_s=t["time_gps_s"] - t["time_gps_s"].min()
                        + 1.24e9) if n in (HK1, HK2) else t) for n, t in tables.items()}
    cfg = _cfg(tmp_path, leave_one_out=["receiver", "cell"])
    jobs = [j for j in _jobs(cfg, car) if j.kind == "xgboost"]
    by = {(f.axis, f.held_out): j for j in jobs for f in j.folds}
    # holding out rx2 (HK2, B2) leaves out HK1 too: it is HK2's drive
    assert by[("receiver", "rx2")].train_set == (B1,)
    assert by[("receiver", "rx2")].folds[0].excluded == (HK1,)
    # a cell trains on another receiver and another drive
    assert by[("cell", HK2)].train_set == (B1,)
    assert by[("cell", B2)].train_set == (B1, HK1)
    # folds with the same training datasets share one fit per model, feature set and seed
    assert by[("receiver", "rx2")] is by[("cell", HK2)]
    assert len(jobs) == 2 * len({j.train_set for j in jobs})
    for j in jobs:
        # no training row shares (time, satellite) with a test row of the same car
        test_keys = {(t, sv) for n in j.folds[0].test if n in (HK1, HK2)
                     for t, sv in zip(car[n]["time_gps_s"], car[n]["sv_id"])}
        for n in j.train_set:
            keys = set(zip(car[n]["time_gps_s"], car[n]["sv_id"]))
            assert not keys & test_keys, (j.folds[0].name, n)


def test_seeds_run_every_learned_model_and_pool_to_a_spread(tables, tmp_path):
    cfg = _cfg(tmp_path, leave_one_out=["receiver"], feature_sets=["invariant"],
               seeds=[0, 1, 2])
    jobs = _jobs(cfg, tables)
    learned = [j for j in jobs if j.kind == "xgboost"]
    assert sorted(j.seed for j in learned) == [0, 0, 1, 1, 2, 2]
    assert {j.params["seed"] for j in learned} == {0, 1, 2}
    assert [j.importance_repeats > 0 for j in learned].count(True) == 2   # the first seed
    results = [replace(j, importance_repeats=0).run(tables) for j in jobs]
    pooled = folds.pooled_ood(folds.fold_tables(results)["folds"])
    x = pooled[pooled["model"] == "xgboost"]
    assert (x["n_seeds"] == 3).all() and x["f1_seed_std"].notna().all()
    best = pooled[pooled["model"] == folds.BEST_ORACLE]
    assert len(best) == 2 and best["oracle"].all() and not best["preregistered"].any()
    assert set(best["feature_set"]) == {"xgboost [invariant]"}


def test_nothing_of_the_held_out_group_is_fitted(tables, tmp_path):
    job = next(j for j in _jobs(_cfg(tmp_path), tables)
               if j.kind == "xgboost" and j.folds[0].axis == "receiver" and j.folds[0].held_out == "rx2")
    res = job.run(tables)
    flipped = {n: (t.assign(is_nlos=~t["is_nlos"], pr_error_m=-t["pr_error_m"])
                   if n in job.folds[0].test else t) for n, t in tables.items()}
    again = job.run(flipped)
    assert again["threshold"] == res["threshold"]
    a, b = pd.DataFrame(res["rows"]), pd.DataFrame(again["rows"])
    idr = (a["test_kind"] == "ID").to_numpy()
    pd.testing.assert_frame_equal(a[idr], b[idr])
    # the held-out labels only enter the scores
    assert not np.allclose(a.loc[~idr, "f1"], b.loc[~idr, "f1"])


def test_oracle_and_probe_are_scored_on_each_held_out_dataset(tables, tmp_path):
    job = next(j for j in _jobs(_cfg(tmp_path), tables)
               if j.kind == "cn0_threshold" and j.folds[0].held_out == "rx2")
    rows = pd.DataFrame(job.run(tables)["rows"])
    oracle = rows[rows["model"] == folds.ORACLE]
    assert oracle["oracle"].all() and set(oracle["test_set"]) == {*job.folds[0].test, folds.POOLED}
    probe = rows[rows["model"] == folds.PROBE]
    assert set(probe["test_set"]) == {*job.folds[0].test, folds.POOLED}
    assert probe["f1"].between(0, 1).all()
    rule = rows[(rows["model"] == "cn0_threshold") & (rows["test_kind"] == "OOD")]
    for name in job.folds[0].test:
        o = oracle[oracle["test_set"] == name].iloc[0]
        r = rule[rule["test_set"] == name].iloc[0]
        assert o["f1"] >= r["f1"] - 1e-9    # best threshold for those labels
        assert np.isfinite(o["feature_threshold"])


@pytest.mark.slow   # ~25 s on the shared 2-core machine: 44 fold jobs, figures, MLflow
def test_evaluate_writes_the_fold_tables_and_report(tables, tmp_path):
    cfg = _cfg(tmp_path, ablation_models=["xgboost"], ablation_axes=["receiver"],
               leave_one_out=["receiver", "city", "cell"])
    s = crosseval.evaluate(context(cfg), tables=tables, out_dir=tmp_path / "out")
    out = tmp_path / "out"
    f = pd.read_csv(out / "folds.csv")
    assert set(f["axis"]) == {"receiver", "city", "cell"}
    pooled = f[(f["test_set"] == folds.POOLED) & (f["test_kind"] == "OOD")]
    # per fold: xgboost x 2 sets, both rules, the oracle and the probe
    assert pooled.groupby(["axis", "held_out"]).size().eq(6).all()
    n_held = {h: sum(len(tables[n]) for n in g)
              for ax in ("receiver", "city", "cell")
              for h, g in _groups(tables, ax).items()}
    assert (pooled["n_rows"] == pooled["held_out"].map(n_held)).all()
    for col in ("precision", "recall", "f1", "best_f1", "pr_auc", "ece"):
        assert pooled[col].dropna().between(0, 1).all()
    learned = pooled[pooled["model"] == "xgboost"]
    assert learned["f1_adaptive"].notna().all()
    assert (learned["best_f1"] >= learned["f1"] - 1e-9).all()
    rel = pd.read_csv(out / "reliability.csv")
    assert set(rel["test_kind"]) == {"ID", "OOD"} and rel["count"].sum() > 0
    abl = pd.read_csv(out / "ablation.csv")
    assert len(abl) == 2 * (5 + 9)
    assert np.allclose(abl["f1_gain_from_feature"], abl["f1_all_features"] - abl["f1_without"],
                       atol=1e-5)   # the CSV keeps 6 significant digits
    imp = pd.read_csv(out / "fold_importance.csv")
    assert set(imp["feature_set"]) == {"paper", "invariant"}
    assert {"rmse_m", "sign_accuracy_large"} <= set(learned.columns)
    sets = pd.read_csv(out / "fold_sets.csv")
    assert len(sets) == 2 + 2 + 4 and sets["train_datasets"].notna().all()
    report = (out / "report.md").read_text()
    for text in ("## Out of distribution", "### The folds: what each trains and tests on",
                 "### Cells: a receiver and a drive the model never saw",
                 "### Aims, deciding at the model's own threshold",
                 "### Aims, deciding at the adaptive threshold", "Held out by receiver",
                 "(oracle)", "pre-registered", "leak probe", "error regression",
                 "figures/fold_ood_f1.png", "figures/reliability_xgboost.png",
                 "with and without each feature"):
        assert text in report, text
    for fig in ("fold_ood_f1.png", "reliability_xgboost.png"):
        assert (out / "figures" / fig).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    aims = s["folds"]["aims"]["f1"]
    assert aims["preregistered"] == "xgboost [invariant]"
    assert set(aims["cells"]["margin_over_oracle"]) == set(tables)
    assert set(aims["axes"]) == {"receiver", "city", "cell"}
    assert "cn0_threshold@receiver=rx1" in s["headline"]


def test_a_receiver_reading_9_db_lower_breaks_raw_cn0_not_the_invariant_features(tables,
                                                                                  tmp_path):
    # train on rx1 (both places), test on rx2: the same sky, C/N0 9 dB lower
    jobs = [j for j in _jobs(_cfg(tmp_path), tables)
            if j.folds[0].axis == "receiver" and j.folds[0].held_out == "rx2"]
    f1 = {}
    for j in jobs:
        rows = pd.DataFrame(j.run(tables)["rows"])
        r = rows[(rows["test_set"] == folds.POOLED) & (rows["test_kind"] == "OOD")
                 & (rows["model"] == j.kind)]
        f1[folds.model_label(j.kind, j.feature_set)] = float(r["f1"].iloc[0])
    assert f1["xgboost [invariant]"] > f1["xgboost [paper]"] + 0.05, f1
    assert f1["xgboost [invariant]"] > f1["cn0_threshold"] + 0.1, f1


def test_training_rows_can_be_capped(tables, tmp_path):
    job = next(j for j in _jobs(_cfg(tmp_path), tables) if j.kind == "xgboost")
    full = job.run(tables)["n_train_rows"]
    capped = replace(job, max_train_rows=400, importance_repeats=0).run(tables)["n_train_rows"]
    assert capped <= 450 < full


def test_folds_holding_out_the_same_datasets_count_once():
    pooled = pd.DataFrame({
        "axis": ["city", "receiver", "place", "receiver"],
        "held_out": ["berlin", "m8t", "berlin", "f9p"],
        "held_out_datasets": ["b", "b", "b", "h1+h2"],
        "train_datasets": ["h1+h2", "h1+h2", "h1+h2", "b"],
        "model": "xgboost", "feature_set": "invariant", "f1": [0.7, 0.7, 0.7, 0.5]})
    d = folds.distinct_folds(pooled)
    assert sorted(zip(d["axis"], d["held_out"])) == [("receiver", "f9p"), ("receiver", "m8t")]
