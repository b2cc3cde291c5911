"""The closed loop's out-of-distribution choice of jobs (by drive), the base kernel chosen on
the training drives, and its learned-vs-static verdict (pre-registered row, oracle rows)."""

from __future__ import annotations

import math

import pytest

from feature_frames import context, synthetic_features

from gnss_outliers.models.base import build_model
from gnss_outliers.pipelines.closed_loop import (choose_bases, closed_loop_jobs, given_models,
                                                 learned_against_static)
from gnss_outliers.pipelines.errors import ConfigError
from gnss_outliers.pipelines.config import ExperimentConfig


def _row(variant, err, train_set=""):
    return {"variant": variant, "err2d_mean_m": err, "train_set": train_set}


def test_preregistered_row_against_the_base_and_the_oracle_rows():
    rows = [_row("gaussian", 12.0), _row("cauchy_90", 9.0), _row("lcauchy_80", 10.0),
            _row("mhgmm_mpma", 5.0),                       # a mixture is not a static kernel
            _row("xgboost:exclude/lcauchy_80", 8.5, "a+b"),
            _row("xgboost:inflate/lcauchy_80", 9.5, "a+b"),
            _row("te_lstm:correct/lcauchy_80", 1.0, "a+b"),  # not exclusion or inflation
            _row("lstm:exclude/lcauchy_80", math.nan, "a+b")]
    a = learned_against_static(rows, "lcauchy_80", "xgboost:inflate/lcauchy_80")
    # picked with the ground truth: oracle
    assert (a["best_static_oracle"], a["best_static_oracle_m"]) == ("cauchy_90", 9.0)
    assert (a["best_learned_oracle"], a["best_learned_oracle_m"]) == \
        ("xgboost:exclude/lcauchy_80", 8.5)
    # the reported row: the pre-registered one, against the base chosen before the run
    assert (a["preregistered"], a["preregistered_m"]) == ("xgboost:inflate/lcauchy_80", 9.5)
    assert a["static_base_m"] == 10.0 and a["preregistered_beats_base"]
    assert a["gap_to_oracle_static_m"] == pytest.approx(0.5)
    worse = learned_against_static([*rows[:4], _row("xgboost:inflate/lcauchy_80", 10.5)],
                                   "lcauchy_80", "xgboost:inflate/lcauchy_80")
    assert not worse["preregistered_beats_base"]
    assert learned_against_static(rows[:4], "lcauchy_80") == {}


def test_base_is_chosen_on_the_training_drives_only():
    cfg = ExperimentConfig.model_validate({
        "experiment": "x", "datasets": ["synthetic_dense", "synthetic_suburban"],
        "stages": {"localize": {"variants": ["gaussian", "cauchy_95", "mhgmm_mpma"],
                                "strategies": ["inflate"], "strategy_base": "auto"}}})
    res = lambda d, v, e: {"dataset": d, "variant": v, "row": {"err2d_mean_m": e}}
    results = [res("synthetic_dense", "gaussian", 5.0), res("synthetic_dense", "cauchy_95", 4.0),
               res("synthetic_dense", "mhgmm_mpma", 1.0),        # not static
               # the test drive's truth would pick gaussian: it is not looked at
               res("synthetic_suburban", "gaussian", 1.0),
               res("synthetic_suburban", "cauchy_95", 9.0)]
    trained = [{"train_set": "synthetic_dense", "kind": "xgboost", "artifact": "a"}]
    bases = choose_bases(cfg, trained, results)
    assert bases["synthetic_dense"][0] == "cauchy_95"
    jobs = closed_loop_jobs(cfg, ["synthetic_suburban"], trained, bases)
    assert [j.variant for j in jobs if j.strategy] == ["cauchy_95"]
    with pytest.raises(ConfigError, match="auto needs a static variant"):
        choose_bases(cfg, [{"train_set": "synthetic_open", "kind": "x", "artifact": "a"}],
                     results)


def test_a_sibling_on_the_train_drive_is_in_distribution():
    cfg = ExperimentConfig.model_validate({
        "experiment": "x", "datasets": ["synthetic_dense", "synthetic_suburban"],
        "stages": {"localize": {"variants": ["gaussian"], "strategies": ["exclude"]}}})
    trained = [{"train_set": "synthetic_dense", "kind": "xgboost", "artifact": "a"}]
    one_car = {"synthetic_dense": "car", "synthetic_suburban": "car"}.get
    jobs = closed_loop_jobs(cfg, ["synthetic_suburban"], trained, drive_of=one_car)
    assert {j.group for j in jobs if j.strategy} == {"ID"}


def test_only_the_configured_groups_are_run():
    cfg = ExperimentConfig.model_validate({
        "experiment": "x", "datasets": ["synthetic_dense", "synthetic_suburban"],
        "stages": {"localize": {"variants": ["gaussian"], "strategies": ["exclude"],
                                "groups": ["OOD"]}}})
    trained = [{"train_set": "synthetic_dense", "kind": "xgboost", "artifact": "a"},
               {"train_set": "synthetic_suburban", "kind": "xgboost", "artifact": "b"}]
    jobs = closed_loop_jobs(cfg, ["synthetic_dense", "synthetic_suburban"], trained)
    learned = [j for j in jobs if j.strategy]
    assert {(j.dataset, j.train_set) for j in learned} == {
        ("synthetic_dense", "synthetic_suburban"), ("synthetic_suburban", "synthetic_dense")}
    assert all(j.group == "OOD" for j in learned)
    assert len(jobs) == 2 + 2   # one baseline variant per dataset


def test_a_given_model_runs_beside_the_trained_ones_off_the_drives_it_saw(tmp_path):
    """``stages.localize.models``: a model reference (here an artifact folder; pretrained:NAME
    alike) joins the closed loop as a trained model of the datasets its manifest names."""
    df = synthetic_features("synthetic_dense", n_epochs=120, n_sats=6)
    model = build_model("xgboost", {"n_estimators": 5, "max_depth": 2}).fit(df)
    folder = model.save(tmp_path / "given", training={"datasets": ["synthetic_dense"]})
    cfg = ExperimentConfig.model_validate({
        "experiment": "x", "datasets": ["synthetic_dense", "synthetic_suburban"],
        "workspace": str(tmp_path / "ws"),
        "stages": {"localize": {"variants": ["gaussian"], "strategies": ["inflate"],
                                "models": [str(folder)]}}})
    given = given_models(context(cfg))
    assert given == [{"train_set": "synthetic_dense", "kind": str(folder),
                      "artifact": str(folder)}]
    jobs = [j for j in closed_loop_jobs(cfg, ["synthetic_dense", "synthetic_suburban"], given)
            if j.strategy]
    assert {(j.dataset, j.group) for j in jobs} == {("synthetic_dense", "ID"),
                                                     ("synthetic_suburban", "OOD")}
    # a manifest that names no training data cannot be kept off the drives it saw
    bare = model.save(tmp_path / "bare")
    cfg2 = cfg.model_copy(update={"stages": cfg.stages.model_copy(update={
        "localize": cfg.stages.localize.model_copy(update={"models": (str(bare),)})})})
    with pytest.raises(ConfigError, match="no training datasets"):
        given_models(context(cfg2))
    # an unknown pretrained name is refused when the config is read
    with pytest.raises(ValueError, match="no such pretrained model"):
        ExperimentConfig.model_validate({
            "experiment": "x", "datasets": ["synthetic_dense"],
            "stages": {"localize": {"models": ["pretrained:nope"]}}})
