"""Training time per outlier model on a ~100k-row synthetic features table, and ONNX
inference latency per epoch (all visible satellites) through the online predictor.

Prints one line per model: fit seconds, test NLOS F1 / RMSE, artifact size, and the median
and p99 latency (ms) of one epoch through ``OnlinePredictor.update`` (history bookkeeping
included, features given) and of the bare ``session.run``, single-threaded. The models read
``--feature-set`` (default: the package default); ``benchmarks/bench_online_invariant.py``
times the invariant features computed online from real observations.

    python benchmarks/bench_models.py [--epochs-per-seq 3600] [--sats 15] [--kinds a,b]
        [--feature-set paper]
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "models"))
from _synth_features import make_features  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--epochs-per-seq", type=int, default=3600)
    ap.add_argument("--sequences", type=int, default=2)
    ap.add_argument("--sats", type=int, default=15)
    ap.add_argument("--kinds", default="")
    ap.add_argument("--max-epochs", type=int, default=0, help="override deep max_epochs")
    ap.add_argument("--latency-epochs", type=int, default=500)
    ap.add_argument("--feature-set", default="", help="default: each model's own")
    args = ap.parse_args()

    import torch
    torch.set_num_threads(1)
    from gnss_outliers.estimation.predictor import ArtifactPredictor, OnlinePredictor
    from gnss_outliers.features.schemas import FEATURES
    from gnss_outliers.features.splits import TimeSplit
    from gnss_outliers.models.base import build_model
    from gnss_outliers.models.registry import MODEL_KINDS
    from gnss_outliers.models.metrics import evaluate

    kinds = [k for k in args.kinds.split(",") if k] or list(MODEL_KINDS)
    df = FEATURES.validate(make_features(args.epochs_per_seq, args.sats, seed=0,
                                         n_sequences=args.sequences))
    train, val, test = TimeSplit.from_frames([df]).split(df).values()
    print(f"table: {len(df)} rows ({len(train)} train, {len(val)} val, {len(test)} test), "
          f"{df.is_nlos.mean():.1%} NLOS, {args.sats} satellites; torch threads 1")
    seq = test[test.sequence == test.sequence.iloc[0]].sort_values(["time_gps_s", "sv_id"])
    groups = [(t, g) for t, g in seq.groupby("time_gps_s", sort=True)][: args.latency_epochs]
    sats = np.mean([len(g) for _, g in groups])
    tmp = Path(tempfile.mkdtemp(prefix="bench_models_"))
    print(f"{'model':20s} {'fit_s':>7s} {'F1':>5s} {'rmse_m':>7s} {'art_kB':>7s} "
          f"{'online_med_ms':>13s} {'online_p99_ms':>13s} {'run_med_ms':>10s} {'run_p99_ms':>10s}")
    for kind in kinds:
        params = {"feature_set": args.feature_set} if args.feature_set else {}
        if args.max_epochs and kind in ("lstm", "te_lstm"):
            params["max_epochs"] = args.max_epochs
        t0 = time.perf_counter()
        m = build_model(kind, params).fit(train, val)
        fit_s = time.perf_counter() - t0
        p, e = m.predict_outputs(test)
        r = evaluate(test.is_nlos, p, test.pr_error_m, e, m.threshold_)
        path = m.save(tmp / kind)
        size = sum(f.stat().st_size for f in path.iterdir()) / 1024
        pred = ArtifactPredictor(path, intra_op_threads=1)
        online = OnlinePredictor(pred)
        epochs = [(t, g.sv_id.tolist(), g[list(pred.feature_names)].to_numpy())
                  for t, g in groups]
        lat = []
        for t, sv, x in epochs:
            s = time.perf_counter()
            online.update(t, sv, x)
            lat.append(time.perf_counter() - s)
        # bare session cost on the last epoch's encoded input
        if pred.layout == "table":
            feed = {"features": epochs[-1][2].astype(np.float32)}
        else:
            n = len(epochs[-1][1])
            shp = (n, pred.window_length) if pred.layout == "track_window" else \
                (1, n, pred.window_length)
            nf = len(pred.feature_names)
            feed = {"x": np.random.default_rng(0).normal(size=(*shp, nf)).astype(np.float32),
                    "mask": np.ones(shp, bool)}
        run = []
        for _ in range(len(epochs)):
            s = time.perf_counter()
            pred.run(feed)
            run.append(time.perf_counter() - s)
        lat, run = np.array(lat) * 1e3, np.array(run) * 1e3
        extra = f" (epochs {m.epochs_run_}, best {m.best_epoch_})" if hasattr(m, "epochs_run_") \
            else ""
        print(f"{kind:20s} {fit_s:7.1f} {r['nlos_f1']:5.2f} {r['rmse_m']:7.2f} {size:7.0f} "
              f"{np.median(lat):13.3f} {np.percentile(lat, 99):13.3f} {np.median(run):10.3f} "
              f"{np.percentile(run, 99):10.3f}{extra}", flush=True)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"latency over {len(epochs)} epochs, {sats:.1f} satellites per epoch; "
          f"peak RSS {peak:.0f} MiB")


if __name__ == "__main__":
    main()
