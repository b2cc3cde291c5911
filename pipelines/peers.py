"""The peers the localizer board runs beside our own rows, in the same run, on the same files.

- **RTKLIB** ``rnx2rtkp`` single point (``-p 0``, its defaults otherwise) on every dataset read
  from RINEX observations and broadcast navigation (readers ``rinex``, ``smartloc_raw``,
  ``gsdc``), with the dataset's constellations (``-sys``).
- **libRSF**'s GNSS application (its ``default`` configuration: max-sum-mixture tuned by
  variational Bayes, a 60 s sliding window, an online estimate at every epoch) on every
  dataset read from libRSF-format files (reader ``librsf``), through the peers kit's
  ``librsf/run CONFIG INPUT GT OUT``.

Where they are is configurable, never fixed in the code: ``rnx2rtkp`` is looked up as given
(``rnx2rtkp=``, else ``$GNSS_OUTLIERS_RNX2RTKP``, else the ``PATH``); the peers kit (the folder
holding ``librsf/run``) as given (``peers_dir=``, ``--peers``), else ``$GNSS_OUTLIERS_PEERS``.
A peer that is absent is skipped with a line saying so.

Both are scored by our own code against the dataset's ground truth as our localizer is
(``estimation.evaluation.add_errors``: 2-D error in ENU at the first truth point): mean and p95
2-D error over the truth epochs the peer solved, availability = truth epochs solved / truth
epochs of the dataset, ms per epoch = the process's wall time / the dataset's epochs (start-up
and file parsing included).
"""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from gnss_outliers.features import schemas as S
from gnss_outliers.features.lazy import lazy_module

from .stages import dataset_context, ingest

# the estimator's scoring (GTSAM) loads with the first peer scored
evaluation = lazy_module("gnss_outliers.estimation.evaluation")

log = logging.getLogger("gnss_outliers")

PEERS_ENV = "GNSS_OUTLIERS_PEERS"
RTKLIB_ENV = "GNSS_OUTLIERS_RNX2RTKP"
#: readers whose files are RINEX observations + broadcast navigation (RTKLIB reads them)
RINEX_READERS = ("rinex", "smartloc_raw", "gsdc")
#: readers of libRSF-format files (libRSF's own application reads them)
LIBRSF_READERS = ("librsf",)
LIBRSF_CONFIG = "default"
RTKLIB_LABEL = "RTKLIB rnx2rtkp single point (peer)"
LIBRSF_LABEL = f"libRSF {LIBRSF_CONFIG} (peer)"
#: an epoch of a peer's output matches a dataset epoch within this (s)
MATCH_TOL_S = 0.05
TIMEOUT_S = 900
GPS_WEEK_S = 604800.0


@dataclass(frozen=True)
class PeerKit:
    """Where the peers are: ``rnx2rtkp`` (None: absent) and libRSF's ``run`` (None: absent),
    and why each absent one is."""

    rnx2rtkp: str | None
    librsf_run: str | None
    notes: tuple[str, ...] = ()


def find_peers(peers_dir: str | Path | None = None, rnx2rtkp: str | None = None) -> PeerKit:
    """The peers available here (see the module doc for where they are looked up)."""
    notes = []
    exe = rnx2rtkp or os.environ.get(RTKLIB_ENV) or "rnx2rtkp"
    found = shutil.which(exe)
    if found is None:
        notes.append(f"RTKLIB skipped: '{exe}' not found (apt-get install rtklib, or set "
                     f"${RTKLIB_ENV})")
    kit = peers_dir or os.environ.get(PEERS_ENV)
    run = None
    if not kit:
        notes.append(f"libRSF skipped: no peers kit given (--peers DIR or ${PEERS_ENV}: the "
                     f"folder holding librsf/run)")
    else:
        cand = Path(kit) / "librsf" / "run"
        if cand.is_file() and os.access(cand, os.X_OK):
            run = str(cand)
        else:
            notes.append(f"libRSF skipped: {cand} is not an executable file")
    return PeerKit(found, run, tuple(notes))


def entry_files(ctx, dataset: str) -> dict[str, Path | list[Path]]:
    """The dataset's files by role, under the data directory."""
    e = ctx.catalog.entry(dataset)
    return {role: ctx.data_dir / rel if isinstance(rel, str) else [ctx.data_dir / r for r in rel]
            for role, rel in e.files.items()}


def peer_jobs(ctx, datasets, kit: PeerKit) -> list[tuple[str, str]]:
    """``(peer, dataset)`` for every dataset a present peer reads."""
    out = []
    for d in datasets:
        reader = ctx.catalog.entry(d).reader
        if reader in RINEX_READERS and kit.rnx2rtkp:
            out.append(("rtklib", d))
        if reader in LIBRSF_READERS and kit.librsf_run:
            out.append(("librsf", d))
    return out


def _read_rtklib(path: Path) -> pd.DataFrame:
    """rnx2rtkp output with ``-e`` (GPS week, time of week, ECEF x y z, ...)."""
    rows = [ln.split() for ln in path.read_text().splitlines() if ln.strip() and
            not ln.startswith("%")]
    a = np.array([[float(v) for v in r[:5]] for r in rows], np.float64).reshape(-1, 5)
    return pd.DataFrame({"time_gps_s": a[:, 0] * GPS_WEEK_S + a[:, 1], "x_m": a[:, 2],
                         "y_m": a[:, 3], "z_m": a[:, 4]})


def _read_librsf(path: Path, t0_gps_s: float) -> pd.DataFrame:
    """libRSF's ``point3 t X Y Z ...`` lines (t relative to the files' t = 0)."""
    rows = [ln.split() for ln in path.read_text().splitlines() if ln.startswith("point3")]
    a = np.array([[float(v) for v in r[1:5]] for r in rows], np.float64).reshape(-1, 4)
    return pd.DataFrame({"time_gps_s": t0_gps_s + a[:, 0], "x_m": a[:, 1], "y_m": a[:, 2],
                         "z_m": a[:, 3]})


def _command(ctx, peer: str, dataset: str, kit: PeerKit, out: Path) -> list[str]:
    e = ctx.catalog.entry(dataset)
    files = entry_files(ctx, dataset)
    if peer == "rtklib":
        navs = files["nav"] if isinstance(files["nav"], list) else [files["nav"]]
        return [kit.rnx2rtkp, "-p", "0", "-sys", ",".join(e.constellations), "-e", "-o",
                str(out), str(files["obs"]), *map(str, navs)]
    return [kit.librsf_run, LIBRSF_CONFIG, str(files["input"]), str(files["ground_truth"]),
            str(out)]


def score_peer(solution: pd.DataFrame, epochs: np.ndarray, truth: pd.DataFrame) -> dict:
    """Mean / p95 2-D error and availability of a peer's ``solution`` (time_gps_s, ECEF) over
    the dataset's ``epochs`` that ``truth`` covers."""
    epochs = np.unique(np.asarray(epochs, np.float64))
    covered = epochs[np.isfinite(evaluation.ground_truth_at(truth, epochs)).all(axis=1)]
    sol = solution.dropna().sort_values("time_gps_s")
    grid = pd.DataFrame({"time_gps_s": covered})
    m = pd.merge_asof(grid, sol.rename(columns={"time_gps_s": "t_sol"}), left_on="time_gps_s",
                      right_on="t_sol", direction="nearest", tolerance=MATCH_TOL_S).dropna()
    e = evaluation.add_errors(m, truth)["err2d_m"].to_numpy(np.float64) if len(m) else np.array([])
    e = e[np.isfinite(e)]
    return {"err2d_mean_m": float(e.mean()) if len(e) else float("nan"),
            "err2d_p95_m": float(np.percentile(e, 95)) if len(e) else float("nan"),
            "availability": len(e) / len(covered) if len(covered) else float("nan"),
            "scored_epochs": int(len(e)), "truth_epochs": int(len(covered))}


def run_peer(ctx, peer: str, dataset: str, kit: PeerKit) -> dict:
    """One peer on one dataset: its row (``status`` ok or failed, with the reason)."""
    dctx = dataset_context(ctx, dataset)
    ing = ingest(dctx)
    label = RTKLIB_LABEL if peer == "rtklib" else LIBRSF_LABEL
    row = {"dataset": dataset, "variant": label, "peer": peer, "status": "ok", "note": ""}
    if "ground_truth.parquet" not in ing.manifest["outputs"]:
        return {**row, "status": "failed", "note": "the dataset has no ground truth"}
    truth = ing.table("ground_truth", S.GROUND_TRUTH)
    epochs = ing.table("wls", S.WLS)["time_gps_s"].to_numpy(np.float64)
    with tempfile.TemporaryDirectory(prefix="gnss-outliers-peer-") as tmp:
        out = Path(tmp) / "out.txt"
        cmd = _command(ctx, peer, dataset, kit, out)
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT_S)
        except (OSError, subprocess.TimeoutExpired) as exc:
            return {**row, "status": "failed", "note": f"{Path(cmd[0]).name}: {exc}"}
        wall = time.perf_counter() - t0
        if proc.returncode != 0 or not out.is_file():
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
            return {**row, "status": "failed",
                    "note": f"{Path(cmd[0]).name} exited {proc.returncode}: {tail[0][:200]}"}
        if peer == "rtklib":
            sol = _read_rtklib(out)
        else:
            t0_gps = float(ctx.catalog.entry(dataset).reader_options()["t0_gps_s"])
            sol = _read_librsf(out, t0_gps)
    stats = score_peer(sol, epochs, truth)
    n_epochs = len(np.unique(epochs))
    log.info("peer %s on %s: %.2f m mean 2-D over %d of %d truth epochs, %.1f s", peer,
             dataset, stats["err2d_mean_m"], stats["scored_epochs"], stats["truth_epochs"], wall)
    return {**row, **stats, "ms_per_epoch": 1e3 * wall / max(n_epochs, 1),
            "wall_s": wall, "command": _shown(peer, ctx.catalog.entry(dataset))}


def _shown(peer: str, entry) -> str:
    """The peer's command line as a table shows it (no paths)."""
    if peer == "rtklib":
        return f"rnx2rtkp -p 0 -sys {','.join(entry.constellations)} -e OBS NAV..."
    return f"librsf/run {LIBRSF_CONFIG} INPUT GT OUT"
