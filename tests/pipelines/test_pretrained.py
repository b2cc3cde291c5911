"""Pretrained predictors: artifacts from the pooled train stage with their model cards, the
protocol's fold scores in the card, the default chosen by those scores, and a protocol config
whose models differ refused."""

from __future__ import annotations

import json

import pandas as pd
import pytest
from feature_frames import context, synthetic_features

from gnss_outliers.models.base import load_model
from gnss_outliers.features.artifact import open_artifact
from gnss_outliers.pipelines import crosseval, pretrained, training
from gnss_outliers.pipelines.config import ExperimentConfig
from gnss_outliers.pipelines.errors import ConfigError

NAMES = {"urbannav_hk2021_tst_ublox": ("ublox_f9p", "hk_tst", "hong_kong", 0.0, 1),
         "urbannav_hk2021_wp_xiaomi": ("xiaomi_mi8", "hk_wp", "hong_kong", -8.0, 2),
         "smartloc_berlin_full": ("ublox_m8t", "berlin_potsdamer_platz", "berlin", -3.0, 3)}
POOL = "+".join(NAMES)
SMALL = {"xgboost": {"n_estimators": 15, "max_depth": 3},
         "svm": {"n_components": 20, "max_iter": 5}}


@pytest.fixture(scope="module")
def tables():
    return {n: synthetic_features(n, n_epochs=160, n_sats=7, seed=seed, cn0_offset_db=off,
                                  t0_gps_s=1.24e9 + 1e5 * seed).assign(receiver=rx, place=pl,
                                                                       city=c)
            for n, (rx, pl, c, off, seed) in NAMES.items()}


def _cfg(tmp_path, **pre) -> ExperimentConfig:
    return ExperimentConfig.model_validate({
        "experiment": "pre", "datasets": list(NAMES), "workspace": str(tmp_path / "ws"),
        "tracking": {"uri": f"sqlite:///{tmp_path / 'ws' / 'mlflow.db'}"},
        "parallel": {"backend": "sequential", "n_jobs": 1},
        "stages": {"train": {"models": ["xgboost", "svm"], "train_sets": [POOL],
                             "params": SMALL, "register_models": False},
                   "evaluate": {"leave_one_out": ["cell"], "feature_sets": ["invariant"],
                                "importance_repeats": 1, "importance_rows": 200},
                   "pretrained": {"models": {
                       "xgb": {"model": "xgboost", "failure_modes": ["phones"]},
                       "svm": {"model": "svm"}}, **pre},
                   "localize": {"variants": []}}})


@pytest.mark.slow  # two fits on the pool, six fold fits, MLflow set-up (~30 s)
def test_pretrained_artifacts_carry_their_cards_and_the_default(tables, tmp_path):
    cfg = _cfg(tmp_path)
    ctx = context(cfg)
    trained = [{**training.train_model(ctx, POOL, k, tables=tables), "train_set": POOL,
                "kind": k} for k in ("xgboost", "svm")]
    ev = crosseval.evaluate(ctx, tables=tables)
    index = pretrained.build_pretrained(ctx, trained, ev and
                                        (tmp_path / "ws" / "pre" / "evaluate" / "folds.csv"))
    out = tmp_path / "ws" / "pre" / "pretrained"
    assert json.loads((out / "index.json").read_text())["default"] == index["default"]
    assert set(index["models"]) == {"xgb", "svm"}
    folds = pd.read_csv(tmp_path / "ws" / "pre" / "evaluate" / "folds.csv")
    best = {n: pretrained.protocol_scores(folds, k, "invariant")["distinct_folds"]
            ["mean_nlos_f1"] for n, k in (("xgb", "xgboost"), ("svm", "svm"))}
    assert index["default"] == max(best, key=best.get)
    for name in ("xgb", "svm"):
        manifest = open_artifact(out / name).manifest          # checksums hold
        card = manifest["card"]
        assert card["name"] == name and card["feature_set"] == "invariant"
        assert [t["dataset"] for t in card["training"]] == list(NAMES)
        assert {t["drive"] for t in card["training"]} == {ctx.catalog.drive(n) for n in NAMES}
        assert all(t["licence"] for t in card["training"])
        cells = card["honest_protocol"]["cell"]["folds"]
        assert set(cells) == set(NAMES)
        for c in cells.values():
            assert 0 <= c["nlos_f1"] <= 1 and "oracle_rule_nlos_f1" in c
            assert c["train_datasets"] and c["held_out_datasets"] not in c["train_datasets"]
        assert any("C/N0" in o for o in card["observables"])
        assert card["decision_threshold"] == manifest["label"]["decision_threshold"]
        load_model(out / name)                           # loads like any artifact
    assert load_model(out / "xgb").threshold_ == pytest.approx(
        load_model(trained[0]["artifact"]).threshold_)
    assert json.loads((out / "xgb" / "manifest.json").read_text())["card"][
        "known_failure_modes"] == ["phones"]


def test_a_protocol_that_trained_other_models_is_refused(tmp_path):
    cfg = _cfg(tmp_path, protocol="real_labels")   # its xgboost has other parameters
    with pytest.raises(ConfigError, match="would describe another model"):
        pretrained.protocol_folds(context(cfg), None)


def test_default_must_be_an_entry_or_auto():
    cards = {"a": {"honest_protocol": {"distinct_folds": {"mean_nlos_f1": 0.5}}},
             "b": {"honest_protocol": {"distinct_folds": {"mean_nlos_f1": 0.7}}}}
    assert pretrained.choose_default(cards, "auto")[0] == "b"
    assert pretrained.choose_default(cards, "a") == ("a", "named in the config")
    with pytest.raises(ConfigError, match="not an entry"):
        pretrained.choose_default(cards, "c")
    with pytest.raises(ValueError, match="'default' is the alias"):
        ExperimentConfig.model_validate({"experiment": "x", "datasets": ["synthetic_dense"],
                                         "stages": {"pretrained": {"models": {
                                             "default": {"model": "xgboost"}}}}})
