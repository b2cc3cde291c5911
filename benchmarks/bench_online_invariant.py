"""Online cost per epoch with the receiver-invariant features: features computed from the
epoch's observations, then the ONNX predictor, as the closed loop runs them.

Usage: python benchmarks/bench_online_invariant.py [--dataset smartloc_berlin_full]
           [--kinds xgboost,lstm,te_lstm] [--config real_labels] [--max-epochs 2]
The dataset's observations, WLS and features come from the experiment's cached stages (real
data needs GNSS_OUTLIERS_DATA). Each model is trained on the dataset's own features on both
feature sets (``--max-epochs`` caps the deep models: latency does not depend on the
weights), exported, loaded with onnxruntime alone (one thread) and run epoch by epoch over
the whole drive through ``OnlinePredictor.update_observations``. Prints, per model and
feature set, the median / p99 / max milliseconds per epoch of the whole step, of the
invariant features alone and of the predictor alone.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from gnss_outliers.estimation.predictor import ArtifactPredictor, OnlinePredictor
from gnss_outliers.features import schemas as S
from gnss_outliers.features.invariant import InvariantFeatureState
from gnss_outliers.features.splits import TimeSplit
from gnss_outliers.models.base import build_model
from gnss_outliers.pipelines.context import make_context
from gnss_outliers.pipelines.stages import dataset_context, features, ingest
from gnss_outliers.pipelines.training import model_params


def _ms(x) -> str:
    x = np.asarray(x) * 1e3
    return f"{np.median(x):7.3f} {np.percentile(x, 99):7.3f} {x.max():7.3f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", default="smartloc_berlin_full")
    ap.add_argument("--kinds", default="xgboost,lstm,te_lstm")
    ap.add_argument("--config", default="real_labels")
    ap.add_argument("--max-epochs", type=int, default=2)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    ctx = make_context(args.config)
    dctx = dataset_context(ctx, args.dataset)
    ing = ingest(dctx)
    obs = ing.table("observations", S.OBSERVATIONS).sort_values(["time_gps_s", "sv_id"])
    obs = obs.reset_index(drop=True)
    wls = ing.table("wls", S.WLS)
    feats = features(dctx).table("features", S.FEATURES)
    train, val, _ = TimeSplit.from_frames([feats]).split(feats).values()
    t = obs["time_gps_s"].to_numpy()
    bounds = np.flatnonzero(np.r_[True, t[1:] != t[:-1], True])
    cols = {c: obs[c].to_numpy() for c in obs.columns}
    epochs = [(float(t[a]), {c: v[a:b] for c, v in cols.items()}) for a, b in
              zip(bounds[:-1], bounds[1:])]
    okw = wls[wls["ok"].to_numpy(bool)]
    pos = dict(zip(okw["time_gps_s"].tolist(), okw[["x_m", "y_m", "z_m"]].to_numpy()))
    sats = np.mean([len(e["sv_id"]) for _, e in epochs])
    print(f"{args.dataset}: {len(epochs)} epochs, {sats:.1f} satellites per epoch; "
          f"onnxruntime 1 thread, torch 1 thread (shared 2-core machine)")

    # the invariant features alone
    st, lat_f = InvariantFeatureState(), []
    for tt, e in epochs:
        s = time.perf_counter()
        st.update(tt, e["sv_id"], e["gnss"], e["cn0_dbhz"], e["el_deg"], e["az_deg"],
                  e["residual_ls_m"], e["rss_ls_m"], e.get("freq_hz"), e["pseudorange_m"],
                  e.get("doppler_hz"), pos.get(tt))
        lat_f.append(time.perf_counter() - s)
    print(f"{'invariant features alone':34s} ms/epoch median p99 max: {_ms(lat_f)}")
    print(f"{'model [set]':22s} {'fit_s':>6s}   {'whole step med p99 max':>24s}   "
          f"{'predictor med p99 max':>24s}")
    tmp = Path(tempfile.mkdtemp(prefix="bench_online_"))
    for kind in args.kinds.split(","):
        for fs in ("paper", "invariant"):
            params = {**model_params(ctx.config, kind), "feature_set": fs}
            if kind in ("lstm", "te_lstm"):
                params["max_epochs"] = args.max_epochs
            t0 = time.perf_counter()
            m = build_model(kind, params).fit(train, val)
            fit_s = time.perf_counter() - t0
            ap_ = ArtifactPredictor(m.save(tmp / f"{kind}-{fs}"), intra_op_threads=1)
            online, lat = OnlinePredictor(ap_), []
            for tt, e in epochs:
                s = time.perf_counter()
                online.update_observations(tt, e, pos.get(tt))
                lat.append(time.perf_counter() - s)
            # the predictor alone, on the features the step computed
            bare, lat_p = OnlinePredictor(ap_), []
            inv = InvariantFeatureState()
            for tt, e in epochs:
                f = inv.update(tt, e["sv_id"], e["gnss"], e["cn0_dbhz"], e["el_deg"],
                               e["az_deg"], e["residual_ls_m"], e["rss_ls_m"], e.get("freq_hz"),
                               e["pseudorange_m"], e.get("doppler_hz"), pos.get(tt))
                x = np.column_stack([np.asarray({**e, **f}[c], np.float64)
                                     for c in ap_.feature_names])
                ok = np.isfinite(x).all(axis=1)
                sv = [s_ for s_, k in zip(e["sv_id"], ok) if k]
                s = time.perf_counter()
                if ok.any():
                    bare.update(tt, sv, x[ok])
                lat_p.append(time.perf_counter() - s)
            print(f"{kind + ' [' + fs + ']':22s} {fit_s:6.1f}   {_ms(lat):>24s}   "
                  f"{_ms(lat_p):>24s}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
