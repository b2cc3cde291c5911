"""A pretrained predictor on a long unlabelled drive, end to end: ``gnss-outliers predict`` on
a one-hour generated drive at 10 Hz written as RINEX (observations and broadcast navigation
only: no ground truth, no labels, so no reference solution), as a user's own catalog entry.

Usage: python benchmarks/bench_predict.py [--duration 3600] [--rate 10] [--model pretrained:default]
           [--drive-dir DIR] [--breakdown]
``--model``: a model reference (``pretrained:NAME``, an artifact folder), or a model kind
(``xgboost``, ``svm``, ``lstm``, ``te_lstm``): an artifact of that kind with the parameters of
the shipped predictors (``configs/pretrained.yaml``; deep models one epoch: latency does not
depend on the weights) fitted on a 10-minute generated drive first, not timed.
``--drive-dir``: keep the generated RINEX there and reuse it on later runs.
Prints the drive's size, the whole command's wall time (process start to exit: imports,
RINEX reading, WLS, the invariant features, the ONNX model, writing Parquet), its CPU time
(user + system) and its peak memory (the largest process), against the aim of 30 s and
1 GiB for an hour at 10 Hz, with the machine's load average before and after; ``--runs N``
alternates N runs of it with the peer, RTKLIB's ``rnx2rtkp -p 0`` (single-point positions)
on the same two files, when it is on the PATH (``apt-get install rtklib``), and prints the
medians. With ``--breakdown``, one more pass in this process times each step of the same
work.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import gnss_outliers as go
from gnss_outliers.features.synthetic.drive import export_rinex, generate_drive, settings_for
from gnss_outliers.models.registry import MODEL_KINDS

CATALOG = ("datasets:\n  long_drive:\n    reader: rinex\n"
           "    files: {obs: long.obs, nav: [long.nav]}\n    constellations: [G, E, C]\n")
CONSTELLATIONS = ("G", "E", "C")


def write_drive(root: Path, duration_s: float, rate_hz: float) -> None:
    """The generated drive as RINEX in ``root`` (kept when already there)."""
    stamp = root / "drive.txt"
    want = f"synthetic_suburban {duration_s} s {rate_hz} Hz seed 31\n"
    if stamp.exists() and stamp.read_text() == want:
        return
    root.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    drive = generate_drive(settings_for("synthetic_suburban", duration_s=duration_s,
                                        rate_hz=rate_hz, seed=31))
    export_rinex(drive, root / "long.obs", root / "long.nav")
    (root / "cat.yaml").write_text(CATALOG)
    stamp.write_text(want)
    print(f"drive written in {time.perf_counter() - t0:.1f} s")


def build_model(kind: str, out: Path) -> Path:
    """An artifact of ``kind`` with the shipped predictors' parameters, fitted on a short
    generated drive (its weights do not matter here, its size and layout do)."""
    from gnss_outliers.features.assemble import build_features
    from gnss_outliers.features.labels import make_labels
    from gnss_outliers.features.wls import solve_wls
    params = dict(go.load_config("pretrained").stages.train.params.get(kind, {}))
    if "max_epochs" in params:
        params.update(max_epochs=1, patience=1)
    drive = generate_drive(settings_for("synthetic_suburban", duration_s=600.0, rate_hz=1.0,
                                        seed=5))
    wls, obs = solve_wls(drive.observations)
    feats = build_features(obs, make_labels(obs, obs["true_pr_error_m"].to_numpy()), "gen",
                           positions=wls)
    return go.export(go.train(feats, kind, params), out)


def breakdown(root: Path, model: Path) -> None:
    """Each step of the predict command's work, timed in this process."""
    import numpy as np

    from gnss_outliers.estimation.predictor import ArtifactPredictor
    from gnss_outliers.features.ingest import IngestSettings, finish_ingest
    from gnss_outliers.features.invariant import invariant_features
    from gnss_outliers.features.preprocess import PreprocessSettings, preprocess_rinex
    from gnss_outliers.features.readers.rinex_nav import read_rinex_nav
    from gnss_outliers.features.readers.rinex_obs import read_rinex_obs
    from gnss_outliers.pipelines.localize import model_predictions
    settings = IngestSettings(preprocess=PreprocessSettings(constellations=CONSTELLATIONS))
    steps = {}

    def step(name, f, *a, **k):
        t0, c0 = time.perf_counter(), time.process_time()
        out = f(*a, **k)
        steps[name] = (time.perf_counter() - t0, time.process_time() - c0)
        return out

    raw = step("read observations", read_rinex_obs, root / "long.obs", CONSTELLATIONS)
    nav = step("read navigation", read_rinex_nav, [root / "long.nav"])
    obs, _ = step("satellites, first WLS, atmosphere", preprocess_rinex, raw, nav,
                  settings.preprocess, settings.wls)
    res = step("robust WLS, residuals", finish_ingest, obs, None, None, settings, {},
               raw.header.get("approx_xyz")).frames()
    del raw, obs
    ap = ArtifactPredictor(model)
    preds = step("model_predictions (features, model, frame)", model_predictions, model,
                 res.observations, online=False, positions=res.wls)
    sorted_obs = res.observations.sort_values(["time_gps_s", "sv_id"], kind="stable")
    inv = step("  of which the invariant features", invariant_features, sorted_obs, res.wls)
    feats = sorted_obs.assign(**inv)
    feats = feats[np.isfinite(feats[list(ap.feature_names)].to_numpy(np.float64)).all(axis=1)]
    step("  of which the model (ONNX)", ap.predict, feats)
    print(f"  {'step':46s} {'wall':>7s}   {'CPU':>7s}")
    for name, (w, c) in steps.items():
        print(f"  {name:46s} {w:7.2f} s {c:7.2f} s")
    print(f"  ({len(preds)} predictions; this process's peak memory "
          f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB)")


def in_child(f, *args) -> None:
    """``f(*args)`` in a fresh process (spawned, not forked)."""
    p = multiprocessing.get_context("spawn").Process(target=f, args=args)
    p.start()
    p.join()
    if p.exitcode:
        raise SystemExit(f"{f.__name__} failed (exit {p.exitcode})")


def timed(cmd: list[str]) -> tuple[float, float, float] | None:
    """Wall s, CPU s (user + system) and peak memory (MiB) of one run of ``cmd`` (its own
    resource usage); None, after printing its error output, when it fails."""
    with tempfile.TemporaryFile() as err:
        t0 = time.perf_counter()
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err)
        _, status, ru = os.wait4(p.pid, 0)
        wall = time.perf_counter() - t0
        p.returncode = os.waitstatus_to_exitcode(status)
        if p.returncode:
            err.seek(0)
            print(err.read().decode(errors="replace")[-2000:])
            return None
    return wall, ru.ru_utime + ru.ru_stime, ru.ru_maxrss / 1024


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=3600.0, help="drive length, s")
    ap.add_argument("--rate", type=float, default=10.0, help="epochs per second")
    ap.add_argument("--model", default="pretrained:default",
                    help="a model reference, or a model kind to fit first (module docstring)")
    ap.add_argument("--drive-dir", default=None, help="keep and reuse the generated RINEX")
    ap.add_argument("--runs", type=int, default=1, help="alternating runs with the peer")
    ap.add_argument("--breakdown", action="store_true", help="also time each step")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        root = Path(a.drive_dir) if a.drive_dir else tmp / "drive"
        # in another process: a child's peak memory counts the pages it shares with its
        # parent when it starts, so the parent must stay small
        in_child(write_drive, root, a.duration, a.rate)
        model = a.model
        if model in MODEL_KINDS:
            in_child(build_model, model, tmp / "model")
            model = str(tmp / "model")
        n_epochs = sum(1 for ln in open(root / "long.obs", "rb") if ln.startswith(b">"))
        print(f"drive: {a.duration:.0f} s at {a.rate:g} Hz, {n_epochs} epochs, RINEX "
              f"{(root / 'long.obs').stat().st_size / 2**20:.0f} MiB; model {a.model}")
        peer = shutil.which("rnx2rtkp")
        runs = {"predict": [], "rnx2rtkp": []}
        load0 = os.getloadavg()[0]
        for i in range(a.runs):
            r = timed([sys.executable, "-m", "gnss_outliers.pipelines.cli", "predict",
                       "--catalog", str(root / "cat.yaml"), "--data-dir", str(root),
                       "--dataset", "long_drive", "--model", model,
                       "--workspace", str(tmp / f"ws{i}"), "--out", str(tmp / f"pred{i}")])
            if r is None:
                return 1
            runs["predict"].append(r)
            if peer:
                rp = timed([peer, "-p", "0", "-sys", "G,E,C", "-o", str(tmp / "rtklib.pos"),
                            str(root / "long.obs"), str(root / "long.nav")])
                if rp is not None:
                    runs["rnx2rtkp"].append(rp)
        load1 = os.getloadavg()[0]
        for name, rs in runs.items():
            if not rs:
                print(f"{name}: not on the PATH (apt-get install rtklib): no peer figure")
                continue
            med = [statistics.median(x[k] for x in rs) for k in range(3)]
            print(f"{name}: {med[0]:.1f} s end to end, {med[1]:.1f} s CPU, peak memory "
                  f"{med[2]:.0f} MiB (median of {len(rs)}; wall per run "
                  f"{', '.join(f'{x[0]:.1f}' for x in rs)})")
        print(f"aim for predict: <= 30 s, <= 1024 MiB; load average {load0:.1f} before, "
              f"{load1:.1f} after, {os.cpu_count()} cores")
        if a.breakdown:
            breakdown(root, Path(model))
    return 0


if __name__ == "__main__":
    sys.exit(main())
