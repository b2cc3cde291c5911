"""The whole leaderboard on the shared data, the peers in the same run: prints both boards,
the wall time and the peak memory.

    python benchmarks/bench_leaderboard.py [--out DIR] [--workspace DIR] [--peers DIR]
                                           [--variants V,...] [--no-train]

Needs $GNSS_OUTLIERS_DATA. Unless ``--no-train``, it first trains and registers (cached, in
the workspace's MLflow registry) the models the board then finds there, with
``configs/leaderboard.yaml``:

- XGBoost [invariant] on the five Hong Kong 2021 datasets of Whampoa and Mongkok (unseen:
  the three Tsim Sha Tsui 2021 receivers and the three smartLoc Berlin datasets);
- XGBoost [invariant] on all eight Hong Kong 2021 datasets (unseen: Berlin only);
- XGBoost [invariant] on smartLoc Berlin (raw files) alone (unseen: every Hong Kong drive).

Then ``gnss_outliers.leaderboard`` with every pretrained and registered model, every labelled
dataset, every noise variant (or ``--variants``) on every dataset with ground truth, RTKLIB
(``rnx2rtkp`` on the PATH) and libRSF (the peers kit: ``--peers``, else
``$GNSS_OUTLIERS_PEERS``, else ``<data dir>/../peers`` when it holds ``librsf/run``).
Run it with ``nice -n 5``: about 450 localizer runs.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import resource
import sys
import time
from pathlib import Path

HK = {place: [f"urbannav_hk2021_{place}_{rx}" for rx in rxs] for place, rxs in
      (("tst", ("ublox", "xiaomi", "novatel")), ("wp", ("ublox", "xiaomi", "novatel")),
       ("mk", ("xiaomi", "novatel")))}
TRAIN_SETS = [HK["wp"] + HK["mk"], HK["tst"] + HK["wp"] + HK["mk"], ["smartloc_berlin_full"]]
CONFIG = "leaderboard"


def peak_mib() -> float:
    """Peak resident memory (MiB) of this process (the peers are separate processes)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="board folder (default: in the workspace)")
    ap.add_argument("--workspace", default="artifacts/leaderboard-bench")
    ap.add_argument("--peers", default=None)
    ap.add_argument("--variants", default=None, help="comma-separated noise variants")
    ap.add_argument("--no-train", action="store_true", help="use the registry as it is")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s",
                        stream=sys.stderr)
    data = os.environ.get("GNSS_OUTLIERS_DATA")
    if not data or not Path(data).is_dir():
        print("set GNSS_OUTLIERS_DATA to the real data directory", file=sys.stderr)
        return 2
    import gnss_outliers as go
    from gnss_outliers.pipelines.context import make_context
    from gnss_outliers.pipelines.leaderboard_report import report_sections
    from gnss_outliers.pipelines.localize import markdown_table
    from gnss_outliers.pipelines.training import train_model

    peers = a.peers or os.environ.get("GNSS_OUTLIERS_PEERS")
    if not peers and (Path(data).resolve().parent / "peers" / "librsf" / "run").is_file():
        peers = str(Path(data).resolve().parent / "peers")
    t0 = time.perf_counter()
    ctx = make_context(CONFIG, workspace=a.workspace)
    train_s = 0.0
    if not a.no_train:
        for names in TRAIN_SETS:
            s = train_model(ctx, names, "xgboost")
            print(f"trained xgboost on {'+'.join(names)}: {s['train_s']:.1f} s "
                  f"({'cached' if s['cached'] else 'fitted'})", flush=True)
        train_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    s = go.leaderboard(config=CONFIG, workspace=a.workspace, out=a.out, peers=peers,
                       variants=a.variants.split(",") if a.variants else None)
    board_s = time.perf_counter() - t1
    out = Path(s["out_dir"])
    data_json = json.loads((out / "leaderboard.json").read_text())
    for anchor, heading, df in report_sections(data_json):
        if anchor in ("predictor-cells", "localizer-rows"):
            continue
        print(f"\n## {heading}\n")
        print(markdown_table(df) if len(df) else "(none)")
    print("\nnotes:")
    for n in data_json["notes"]:
        print(f"- {n}")
    print(f"\ntraining {train_s:.0f} s, board {board_s:.0f} s, total "
          f"{time.perf_counter() - t0:.0f} s wall; peak memory {peak_mib():.0f} MiB")
    print(f"files: {', '.join(s['files'])} in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
