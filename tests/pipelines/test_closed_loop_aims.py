"""The closed loop's out-of-distribution choice of jobs and its learned-vs-static verdict."""

from __future__ import annotations

import math

from gnss_outliers.pipelines.closed_loop import closed_loop_jobs, learned_against_static
from gnss_outliers.pipelines.config import ExperimentConfig


def _row(variant, err, train_set=""):
    return {"variant": variant, "err2d_mean_m": err, "train_set": train_set}


def test_best_static_and_best_learned_are_picked_by_mean_error():
    rows = [_row("gaussian", 12.0), _row("cauchy_90", 9.0), _row("lcauchy_80", 10.0),
            _row("mhgmm_mpma", 5.0),                       # a mixture is not a static kernel
            _row("xgboost:exclude/lcauchy_80", 8.5, "a+b"),
            _row("te_lstm:inflate/lcauchy_80", 9.5, "a+b"),
            _row("te_lstm:correct/lcauchy_80", 1.0, "a+b"),  # not exclusion or inflation
            _row("lstm:exclude/lcauchy_80", math.nan, "a+b")]
    a = learned_against_static(rows, "lcauchy_80")
    assert (a["best_static"], a["best_static_m"]) == ("cauchy_90", 9.0)
    assert (a["best_learned"], a["best_learned_m"]) == ("xgboost:exclude/lcauchy_80", 8.5)
    assert a["beats_best_static"] and a["beats_base"] and a["strategy_base_m"] == 10.0
    worse = learned_against_static([*rows[:4], _row("x:inflate/lcauchy_80", 9.2)],
                                   "lcauchy_80")
    assert not worse["beats_best_static"] and worse["beats_base"]
    assert learned_against_static(rows[:4], "lcauchy_80") == {}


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
