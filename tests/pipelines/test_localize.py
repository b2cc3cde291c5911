"""The localize command: trajectory + summary without NaN, cached on rerun, closed loop with
an offline predictions table, and the comparison tables' selection logic."""

from __future__ import annotations

import json
import math
import textwrap

import numpy as np
import pandas as pd
import pytest

from gnss_outliers.features import schemas as S
from gnss_outliers.features.tables import read_table
from gnss_outliers.pipelines import cli
from gnss_outliers.pipelines.reports import (best_mestimator, best_per_kernel, kernel_table,
                                             noise_table)


@pytest.fixture(scope="module")
def cfg_path(tmp_path_factory):
    root = tmp_path_factory.mktemp("loc")
    p = root / "exp.yaml"
    p.write_text(textwrap.dedent(f"""\
        experiment: localize_test
        datasets: [synthetic_dense]
        workspace: {root / 'artifacts'}
        stages:
          localize: {{online: true, odometry: true}}
        parallel: {{backend: sequential, n_jobs: 1}}
        """))
    return p


def _run(argv, capsys):
    rc = cli.main(argv)
    out = capsys.readouterr().out
    assert rc == 0, out
    return json.loads(out)


def _no_nan(obj, where="summary"):
    if isinstance(obj, dict):
        for k, v in obj.items():
            _no_nan(v, f"{where}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            _no_nan(v, f"{where}[{i}]")
    elif isinstance(obj, float):
        assert math.isfinite(obj), where


@pytest.mark.slow  # generates a 600 s drive and runs the online localizer twice (~25 s)
def test_localize_writes_trajectory_and_summary(cfg_path, tmp_path, capsys):
    out = _run(["localize", "--config", str(cfg_path), "--dataset", "synthetic_dense",
                "--variant", "cauchy_95"], capsys)
    assert not out["cached"]
    folder = out["out_dir"]
    traj = read_table(f"{folder}/trajectory.parquet", S.TRAJECTORY)
    assert len(traj) == out["epochs"] > 500
    assert np.isfinite(traj[["x_m", "y_m", "z_m", "err2d_m", "solve_ms"]].to_numpy()).all()
    assert set(traj["mode"]) == {"online"} and set(traj["variant"]) == {"cauchy_95"}
    summary = json.loads(open(f"{folder}/summary.json").read())
    _no_nan(summary)
    row = summary["row"]
    assert 0 < row["err2d_mean_m"] < 50 and row["availability"] > 0.9
    assert {"overall", "dense_first_half", "dense_second_half"} <= set(summary["sequences"])
    assert all(isinstance(e, str) for e in summary["events"])

    # unchanged inputs: reused
    again = _run(["localize", "--config", str(cfg_path), "--dataset", "synthetic_dense",
                  "--variant", "cauchy_95"], capsys)
    assert again["cached"] and again["row"] == row

    # closed loop from an offline predictions table: the truth, through 'exclude'
    obs = read_table(f"{folder}/../../ingest/observations.parquet", S.OBSERVATIONS)
    pred = pd.DataFrame({"time_gps_s": obs["time_gps_s"], "sv_id": obs["sv_id"],
                         "p_nlos": obs["true_nlos"].astype(float),
                         "pr_error_pred_m": obs["true_pr_error_m"], "model_id": "oracle"})
    pq = tmp_path / "oracle.parquet"
    pred.to_parquet(pq)
    ex = _run(["localize", "--config", str(cfg_path), "--dataset", "synthetic_dense",
               "--variant", "cauchy_95", "--strategy", "exclude", "--predictions", str(pq)],
              capsys)
    _no_nan(ex)
    assert ex["label"] == "predictions:exclude/cauchy_95" and ex["excluded_rows"] > 0
    assert ex["row"]["err2d_mean_m"] < row["err2d_mean_m"]
    assert ex["missing_predictions"] == 0 and ex["missing_prediction_policy"] == "base"

    # a third of the rows without a prediction, left out by the config's policy: counted
    pq_part = tmp_path / "oracle_part.parquet"
    pred.iloc[::3].to_parquet(pq_part)
    cfg2 = cfg_path.parent / "exp_missing.yaml"
    cfg2.write_text(cfg_path.read_text().replace(
        "localize: {online: true, odometry: true}",
        "localize: {online: true, odometry: true, strategy: {missing: exclude}}"))
    part = _run(["localize", "--config", str(cfg2), "--dataset", "synthetic_dense",
                 "--variant", "cauchy_95", "--strategy", "inflate", "--predictions",
                 str(pq_part)], capsys)
    n_missing = len(pred) - len(pred.iloc[::3])
    assert part["missing_predictions"] == n_missing
    assert part["missing_prediction_policy"] == "exclude"
    assert part["excluded_rows"] == n_missing


def test_strategy_without_predictions_is_a_config_error(cfg_path, capsys):
    rc = cli.main(["localize", "--config", str(cfg_path), "--dataset", "synthetic_dense",
                   "--variant", "gaussian", "--strategy", "inflate"])
    assert rc == cli.EXIT_BAD_INPUT
    assert "needs --model or --predictions" in capsys.readouterr().err


@pytest.mark.parametrize("block,message", [
    ("strategy: {treshold: 0.6}", "unknown strategy setting(s) ['treshold']"),
    ("strategy: {missing: guess}", "missing must be one of base, los, exclude, error"),
    ("localizer: {window_s: -1.0}", "window_s must be > 0 s"),
    ("noise: {gaussian: {min_sd: 0.5}}", "stages.localize.noise.gaussian: GaussianNoise()"),
    ("noise: {nope: {min_sd: 0.5}}", "unknown variant(s) in stages.localize.noise ['nope']")])
def test_a_bad_setting_is_refused_before_any_work(cfg_path, capsys, block, message):
    bad = cfg_path.parent / "exp_bad.yaml"
    bad.write_text(cfg_path.read_text().replace(
        "localize: {online: true, odometry: true}",
        f"localize: {{online: true, odometry: true, {block}}}"))
    rc = cli.main(["localize", "--config", str(bad), "--dataset", "synthetic_open",
                   "--variant", "gaussian"])
    err = capsys.readouterr().err
    assert rc == cli.EXIT_BAD_INPUT and message in err, err
    assert "Traceback" not in err
    assert not list(cfg_path.parent.rglob("*synthetic_open*"))  # nothing was ingested


def _result(dataset, variant, err, seqs=None, ms=10.0):
    row = {"err2d_mean_m": err, "err2d_std_m": 1.0, "err2d_p95_m": 2 * err,
           "availability": 1.0, "diverged_epochs": 0, "solve_ms_mean": ms, "solve_ms_std": 1.0}
    blocks = {"overall": {"online_err2d_mean_m": err, "err2d_mean_m": err - 1.0,
                          "err2d_std_m": 1.0},
              **{k: {"online_err2d_mean_m": v} for k, v in (seqs or {}).items()}}
    return {"dataset": dataset, "variant": variant, "strategy": None, "mode": "online",
            "row": row, "sequences": blocks}


def test_tables_pick_the_best_efficiency_and_treat_nan_as_worst():
    res = [_result("a", "cauchy_95", 5.0, {"s1": 4.0}), _result("a", "cauchy_80", 4.0),
           _result("a", "welsch_80", float("nan")), _result("a", "gm_90", 4.5),
           _result("a", "gaussian", 20.0), _result("a", "mhgmm_mpma", 3.0),
           _result("b", "welsch_80", 1.0)]
    assert best_mestimator(res, "a") == "cauchy_80"
    assert best_per_kernel(res, "a") == {"cauchy": "cauchy_80", "gm": "gm_90",
                                         "welsch": "welsch_80"}
    kt = kernel_table(res, "a")
    assert kt.iloc[0][["efficiency_pct", "kernel"]].tolist() == [95, "cauchy"]
    assert kt.set_index("kernel").loc["cauchy"].query("efficiency_pct == 95")["s1"].item() == 4.0
    assert kt.set_index("kernel").loc["cauchy"].query("efficiency_pct == 80")[
        "batch_overall"].item() == 3.0
    nt = noise_table(res, "a")
    assert nt["noise_model"].tolist() == ["gaussian", "M-estimator (cauchy_80)", "mhgmm_mpma"]


SHORT_CATALOG = """\
datasets:
  synthetic_short:
    reader: synthetic
    receiver: synthetic
    place: synthetic_short
    city: synthetic
    description: a 60 s generated suburban drive
    source: generated by the package, no files needed
    constellations: [G, E, C]
    options:
      preset: synthetic_suburban
      settings: {duration_s: 60, rate_hz: 1, seed: 4}
    sequences:
      all: [0.0, 60.0]
"""


def test_a_benchmark_row_is_what_the_command_gives(tmp_path, capsys):
    """One path: bench_mixtures.py runs ``gnss_outliers.localize``, so its row of a drive is
    the summary of ``gnss-outliers localize`` on the same catalog dataset."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    import bench_mixtures

    catalog = tmp_path / "catalog.yaml"
    catalog.write_text(SHORT_CATALOG)
    rows_file = tmp_path / "rows.json"
    assert bench_mixtures.main(["--drives", "synthetic_short", "--variants", "lcauchy_50",
                                "--librsf", "", "--catalog", str(catalog), "--set",
                                "odometry_noise.heading_q=2e-5", "--json",
                                str(rows_file)]) == 0
    capsys.readouterr()
    (bench,) = json.loads(rows_file.read_text())
    cfg = tmp_path / "exp.yaml"
    cfg.write_text(textwrap.dedent("""\
        experiment: one_path
        datasets: [synthetic_short]
        stages:
          localize: {localizer: {odometry_noise.heading_q: 2.0e-5}}
        """))
    out = _run(["localize", "--config", str(cfg), "--catalog", str(catalog), "--dataset",
                "synthetic_short", "--variant", "lcauchy_50", "--workspace",
                str(tmp_path / "ws")], capsys)
    assert not out["cached"]
    assert bench["mean"] == pytest.approx(out["row"]["err2d_mean_m"], abs=1e-9)
    assert bench["p95"] == pytest.approx(out["row"]["err2d_p95_m"], abs=1e-9)
    assert bench["delayed"] == pytest.approx(
        out["sequences"]["overall"]["online_smoothed_err2d_mean_m"], abs=1e-9)
    assert bench["diverged"] == out["row"]["diverged_epochs"]


def test_noise_settings_reach_the_variant_and_its_cache_key(tmp_path):
    """``noise_settings`` (config: ``stages.localize.noise``) build the variant's noise model
    with them: another run, not the cached one, and another trajectory; an unknown
    parameter is refused by name."""
    import gnss_outliers as go
    from gnss_outliers.pipelines.errors import ConfigError
    from gnss_outliers.pipelines.localize import variant_noise

    catalog = tmp_path / "catalog.yaml"
    catalog.write_text(SHORT_CATALOG)
    ds = go.load_dataset("synthetic_short", catalog=str(catalog), workspace=tmp_path / "ws")
    base = go.localize(ds, "msm_vbi", settings={"online_warmup_s": 5.0})
    wide = go.localize(ds, "msm_vbi", settings={"online_warmup_s": 5.0},
                       noise_settings={"min_sd": 3.0})
    assert not wide.cached
    assert wide.summary["row"]["err2d_mean_m"] != base.summary["row"]["err2d_mean_m"]
    again = go.localize(ds, "msm_vbi", settings={"online_warmup_s": 5.0},
                        noise_settings={"min_sd": 3.0})
    assert again.cached
    cfg = ds.context.config
    loc = cfg.stages.localize.model_copy(update={"noise": {"msm_vbi": {"min_sd": 3.0}}})
    cfg = cfg.model_copy(update={"stages": cfg.stages.model_copy(update={"localize": loc})})
    assert variant_noise(cfg, "msm_vbi").settings.min_sd == 3.0
    with pytest.raises(ConfigError, match=r"noise\.msm_vbi: .*unknown parameter.*'min_sdd'"):
        go.localize(ds, "msm_vbi", noise_settings={"min_sdd": 3.0})
    with pytest.raises(ConfigError, match=r"noise\.mhgmm: n_components: .*tied=False"):
        go.localize(ds, "mhgmm", noise_settings={"n_components": 2})


def test_bench_default_reports_batch_beside_the_peers(tmp_path, capsys, monkeypatch):
    """bench_default.py --report: the batch table holds every drive's batch figures, the
    peers' rows of the same run beside them (RTKLIB with its share of epochs), and counts
    the drives where a variant is worse than Gaussian in batch."""
    from pathlib import Path

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[2] / "benchmarks"))
    import bench_default

    rows = [
        {"dataset": "tst", "variant": "gaussian", "setting": "base", "mean": 4.0, "batch": 6.0,
         "wall_s": 1.0},
        {"dataset": "tst", "variant": "msm_vbi", "setting": "base", "mean": 3.0, "batch": 6.5,
         "wall_s": 2.0},
        {"dataset": "berlin", "variant": "gaussian", "setting": "base", "mean": 9.0,
         "batch": 8.0, "wall_s": 1.0},
        {"dataset": "berlin", "variant": "msm_vbi", "setting": "base", "mean": 6.0,
         "batch": 3.5, "wall_s": 2.0},
        {"dataset": "tst", "variant": "RTKLIB single point", "setting": "base", "mean": 8.36,
         "availability": 0.436},
        {"dataset": "berlin", "variant": "libRSF default", "setting": "base", "mean": 4.05},
    ]
    out = tmp_path / "runs.jsonl"
    out.write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert bench_default.main(["--report", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    batch = text.split("batch mean 2-D error")[1].split("per variant, batch")[0]
    assert "| berlin | 8.00 | 3.50 |  | 4.05 |" in batch
    assert "| tst | 6.00 | 6.50 | 8.36 (44%) |  |" in batch
    assert "| drives worse than Gaussian | 0 | 1 |" in batch
    assert "| mean | 7.00 | 5.00 |" in batch
    assert "tst (6.50 / 6.00)" in text.split("per variant, batch")[1]
