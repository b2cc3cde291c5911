"""Scheduled retraining: the lock (a second run exits 3) and the champion/challenger rule
against a real MLflow registry (SQLite in a temporary folder)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pandas as pd
import pytest
from feature_frames import cn0_rule_table

from gnss_outliers.models.base import build_model
from gnss_outliers.pipelines import cli
from gnss_outliers.pipelines import model_registry as registry
from gnss_outliers.pipelines.config import Promotion
from gnss_outliers.pipelines.context import make_context
from gnss_outliers.features.splits import TimeSplit, drop_seen
from gnss_outliers.pipelines.retrain import (decide, evaluation_data, lock_path,
                                             promote_if_better)


def _config(tmp_path, **extra) -> str:
    p = tmp_path / "exp.yaml"
    body = textwrap.dedent(f"""\
        experiment: retrain_test
        datasets: [synthetic_dense, synthetic_suburban]
        workspace: {tmp_path / 'artifacts'}
        tracking: {{uri: "sqlite:///{tmp_path / 'mlflow.db'}"}}
        promotion: {{metric: nlos_f1, higher_is_better: true, min_improvement: 0.0}}
        parallel: {{backend: sequential}}
        """)
    for k, v in extra.items():
        body += f"{k}: {v}\n"
    p.write_text(body)
    return str(p)


def test_second_run_exits_3_while_the_lock_is_held(tmp_path, capsys):
    cfg_path = _config(tmp_path)
    lock = lock_path(make_context(cfg_path))
    lock.parent.mkdir(parents=True)
    holder = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(f"""\
            import sys, time
            from filelock import FileLock
            lock = FileLock({str(lock)!r}); lock.acquire()
            print("held", flush=True); sys.stdin.read()
            """)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        rc = cli.main(["retrain", cfg_path])
        err = capsys.readouterr().err
    finally:
        holder.stdin.close()
        holder.wait(timeout=20)
    assert rc == cli.EXIT_LOCKED == 3
    assert "another retrain of experiment 'retrain_test' is running" in err
    assert str(lock) in err


def test_lock_is_free_again_after_the_holder_exits(tmp_path):
    from gnss_outliers.pipelines.retrain import acquire_lock
    ctx = make_context(_config(tmp_path))
    lock = acquire_lock(ctx)
    lock.release()
    again = acquire_lock(ctx)  # no LockedError
    again.release()


@pytest.mark.parametrize("higher,new,old,action", [
    (True, 0.70, 0.80, "refused"), (True, 0.85, 0.80, "promoted"),
    (True, 0.80, 0.80, "promoted"), (False, 3.0, 2.0, "refused"),
    (False, 1.5, 2.0, "promoted"), (True, 0.5, None, "first_champion"),
    (True, float("nan"), 0.8, "refused")])
def test_decision_rule(higher, new, old, action):
    rule = Promotion(metric="m", higher_is_better=higher, min_improvement=0.0)
    assert decide(new, old, rule).action == action


def test_min_improvement_is_required():
    rule = Promotion(metric="m", min_improvement=0.05)
    assert decide(0.84, 0.80, rule).action == "refused"
    assert decide(0.86, 0.80, rule).action == "promoted"


# --------------------------------------------------------------------------- registry

def _artifact(tmp_path, tag: str, train: pd.DataFrame, flip: bool, seen=None):
    t = train.copy()
    if flip:  # a worse model: trained on inverted labels, its rule points the wrong way
        t["is_nlos"] = ~t["is_nlos"]
    m = build_model("cn0_threshold", {"tune_threshold": False}).fit(t)
    return m.save(tmp_path / tag, training={"seen_spans_gps_s": seen or {}})


def test_evaluation_data_is_heldout_plus_ood_less_what_either_model_saw():
    tables = {"a": cn0_rule_table("a", 1000, 1), "b": cn0_rule_table("b", 500, 2)}
    t_a = tables["a"]["time_gps_s"]
    split = TimeSplit.from_frames(tables.values())
    full = evaluation_data(tables, "a", split, "heldout_and_ood", [])
    # a's last 15 % of epochs and all of b
    assert set(full["dataset"]) == {"a", "b"}
    assert (full["dataset"] == "b").sum() == 500
    held_a = full[full["dataset"] == "a"]
    assert held_a["time_gps_s"].min() > t_a.quantile(0.8)
    # a span either model saw is left out for both
    t0 = float(held_a["time_gps_s"].min())
    seen = [{"training": {"seen_spans_gps_s": {"a": [[t0, t0 + 5]]}}},
            {"training": {"seen_spans_gps_s": {"b": [[1e9, 1e9 + 10]]}}}]
    less = evaluation_data(tables, "a", split, "heldout_and_ood", seen)
    assert less["time_gps_s"][less["dataset"] == "a"].min() > t0 + 5
    assert (less["time_gps_s"][less["dataset"] == "b"] > 1e9 + 10).all()
    assert len(drop_seen(tables["b"], {"b": [[1e9, 1e9 + 10]]})) == 500 - 11 * 5
    only_ood = evaluation_data(tables, "a", split, "ood", [])
    assert set(only_ood["dataset"]) == {"b"}
    # the spans a new artifact records are per drive: a sibling of a counts as seen
    sib = {**tables, "a2": tables["a"].assign(dataset="a2", drive="car"),
           "a": tables["a"].assign(drive="car")}
    split = TimeSplit.from_frames(sib.values())
    seen = [{"training": {"seen_drive_spans_gps_s": {"car": [[t0, t0 + 5]]}}}]
    both = evaluation_data(sib, "a", split, "heldout_and_ood", seen)
    assert set(both["dataset"]) == {"a", "a2", "b"}
    for d in ("a", "a2"):   # the sibling never trained on is held to the drive's test block
        assert both["time_gps_s"][both["dataset"] == d].min() > t0 + 5


@pytest.mark.slow  # MLflow loads in this process (~5 s); the backends are test_distributed's
def test_promotion_refused_for_worse_and_granted_for_better_challenger(tmp_path):
    ctx = make_context(_config(tmp_path))
    uri = ctx.tracking_uri()
    tables = {"synthetic_dense": cn0_rule_table("synthetic_dense", 1000, 1),
              "synthetic_suburban": cn0_rule_table("synthetic_suburban", 1000, 2)}
    train = tables["synthetic_dense"]
    name = "retrain_test-cn0_threshold-synthetic_dense"

    def register(tag, flip):
        art = _artifact(tmp_path, tag, train, flip)
        return art, registry.register_artifact(name, str(art), run_id=None, uri=uri)

    good, v1 = register("good", False)
    d1 = promote_if_better(ctx, name, v1, good, "synthetic_dense", tables)
    assert d1.action == "first_champion"
    assert registry.get_alias_version(name, "champion", uri) == v1

    bad, v2 = register("bad", True)
    d2 = promote_if_better(ctx, name, v2, bad, "synthetic_dense", tables)
    assert d2.action == "refused" and d2.challenger_score < d2.champion_score
    assert registry.get_alias_version(name, "champion", uri) == v1
    assert registry.get_alias_version(name, "challenger", uri) == v2
    # both were scored on the same rows: the held-out block of dense and all of suburban
    assert d2.evaluation_rows == d1.evaluation_rows > 1000

    better, v3 = register("better", False)
    d3 = promote_if_better(ctx, name, v3, better, "synthetic_dense", tables)
    assert d3.action == "promoted" and d3.challenger_score >= d3.champion_score
    assert registry.get_alias_version(name, "champion", uri) == v3


@pytest.mark.slow  # MLflow loads in this process (~5 s); the backends are test_distributed's
def test_a_first_champion_must_beat_the_baseline(tmp_path):
    """``promotion.baseline`` (e.g. ``pretrained:default``; here an artifact folder): a model
    without a champion faces it on the data neither saw, and is refused when it loses."""
    tables = {"synthetic_dense": cn0_rule_table("synthetic_dense", 1000, 1),
              "synthetic_suburban": cn0_rule_table("synthetic_suburban", 1000, 2)}
    train = tables["synthetic_dense"]
    baseline = _artifact(tmp_path, "baseline", train, False)
    cfg = Path(_config(tmp_path))
    cfg.write_text(cfg.read_text().replace("min_improvement: 0.0}",
                                           f"min_improvement: 0.0, baseline: '{baseline}'}}"))
    ctx = make_context(str(cfg))
    assert ctx.config.promotion.baseline == str(baseline)
    uri = ctx.tracking_uri()
    name = "retrain_test-cn0_threshold-synthetic_dense"
    bad = _artifact(tmp_path, "bad", train, True)
    v1 = registry.register_artifact(name, str(bad), run_id=None, uri=uri)
    d1 = promote_if_better(ctx, name, v1, bad, "synthetic_dense", tables)
    assert d1.action == "refused" and "baseline" in d1.reason
    assert d1.challenger_score < d1.champion_score
    assert registry.get_alias_version(name, "champion", uri) is None
    good = _artifact(tmp_path, "good", train, False)
    v2 = registry.register_artifact(name, str(good), run_id=None, uri=uri)
    d2 = promote_if_better(ctx, name, v2, good, "synthetic_dense", tables)
    assert d2.action == "promoted" and registry.get_alias_version(name, "champion", uri) == v2
