"""libRSF text files (smartLoc as preprocessed by libRSF): pseudoranges, odometry, ground truth.

Input lines: ``pseudorange3``/``range3 t rho var x y z sat_id system el_deg cn0_dbhz`` and
``odom3 t vx vy vz wx wy wz`` + six variances; GT lines ``point3 t X Y Z`` + 9 covariances.
Times are relative (t = 0 at the start): ``time_gps_s = t0_gps_s + round(t, 3)`` (the files
store times as float32-like decimals, e.g. 0.29999995; rounding to the millisecond keeps
pseudorange, odometry and GT epochs on the same keys at 5 Hz).

Pseudoranges come with satellite clock and atmosphere removed, so ``clock_sv_m``, ``iono_m``
and ``tropo_m`` are zero; ``pr_var_m2`` is the file's variance; ``el_deg`` is the file's;
``az_deg`` is computed from a receiver position (the argument, else a per-epoch WLS).
Satellite positions are taken as given (the frame of transmit time, as the model expects).

Error policy: a line with the wrong number of fields, an unreadable or non-finite number or a
satellite id / system code that is not an integer in 0..1000 raises ``InputFileError`` with
its line number; an unknown record type is counted in
``report['unknown_records']``; a repeated (time, satellite) is counted and dropped.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..constants import SECONDS_PER_WEEK
from ..errors import InputFileError
from ..geometry import elevation_azimuth
from ..ingest import IngestResult, IngestSettings, finish_ingest
from ..preprocess import fill_positions
from ..schemas import GROUND_TRUTH, OBSERVATIONS, ODOMETRY
from ..wls import WlsSettings, solve_wls
from .smartloc_raw import join_smartloc_labels, read_rawx

SYSTEM_LETTER = {1: "G", 2: "S", 4: "R", 8: "E", 16: "J", 32: "C"}
# libRSF numbers satellites across systems: GLONASS as 300 + slot (checked against the raw
# smartLoc file, whose pseudoranges pair up with these ids), the others by PRN.
_SV_OFFSET = {"R": 300, "S": 100}


def _records(path) -> tuple[dict, dict]:
    path = Path(path)
    text = path.read_text(encoding="ascii", errors="replace")
    if not text.strip():
        raise InputFileError(path, "empty file")
    by_type: dict[str, list] = {}
    report: dict = {}
    for i, line in enumerate(text.splitlines()):
        parts = line.split()
        if not parts:
            continue
        by_type.setdefault(parts[0], []).append((i + 1, parts[1:]))
    return by_type, report


def _matrix(path, rows, n_min, kind) -> tuple[np.ndarray, np.ndarray]:
    lines = np.array([r[0] for r in rows], dtype=np.int64)
    out = np.empty((len(rows), n_min))
    for k, (ln, vals) in enumerate(rows):
        if len(vals) < n_min:
            raise InputFileError(path, f"{kind} line has {len(vals)} values, expected {n_min}",
                                 line=ln, field=kind)
        try:
            out[k] = [float(v) for v in vals[:n_min]]
        except ValueError:
            raise InputFileError(path, f"unreadable number in {kind} line", line=ln,
                                 field=kind) from None
    if not np.isfinite(out).all():
        k = int(np.flatnonzero(~np.isfinite(out).all(axis=1))[0])
        raise InputFileError(path, f"non-finite value in {kind} line", line=int(lines[k]),
                             field=kind)
    return out, lines


def librsf_sv_id(sat_id: np.ndarray, system: np.ndarray) -> np.ndarray:
    """libRSF satellite id + system code -> RINEX-style sv_id ('G12', 'R02')."""
    pairs = np.stack([np.asarray(sat_id).astype(int), np.asarray(system).astype(int)], axis=1)
    codes, inv = np.unique(pairs, axis=0, return_inverse=True)
    names = []
    for s, sy in codes:
        letter = SYSTEM_LETTER.get(int(sy), "X")
        off = _SV_OFFSET.get(letter, 0)
        names.append(f"{letter}{(s - off if s > off else s):02d}")
    return np.array(names, dtype=object)[inv.ravel()]


def read_librsf_input(path, t0_gps_s: float, rx_xyz=None, wls_settings=None):
    """Read a libRSF ``*_Input.txt``: returns (observations, odometry) tables.

    ``rx_xyz``: (3,) or per-row (N,3) receiver position for azimuths; None: a per-epoch WLS
    (``features.wls.solve_wls``) supplies it, the nearest solved epoch filling the rest.
    Report of counted skips in ``observations.attrs['report']``.
    """
    path = Path(path)
    by_type, report = _records(path)
    pr_rows = by_type.pop("pseudorange3", []) + by_type.pop("range3", [])
    od_rows = by_type.pop("odom3", [])
    for k, v in by_type.items():
        report["unknown_records"] = report.get("unknown_records", 0) + len(v)
    if not pr_rows:
        raise InputFileError(path, "no pseudorange3/range3 lines")
    pr_rows.sort(key=lambda r: r[0])
    m, pr_lines = _matrix(path, pr_rows, 10, "pseudorange3")
    ids = m[:, 6:8]
    bad = ((ids != np.round(ids)) | (ids < 0) | (ids > 1000)).any(axis=1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InputFileError(path, "satellite id or system code is not an integer in 0..1000",
                             line=int(pr_lines[k]), field="pseudorange3")
    sys_code = m[:, 7].astype(int)
    sv = librsf_sv_id(m[:, 6], sys_code)
    obs = pd.DataFrame({
        "time_gps_s": t0_gps_s + np.round(m[:, 0], 3),
        "sv_id": sv,
        "gnss": np.array([s[0] for s in sv], dtype=object),
        "pseudorange_m": m[:, 1], "cn0_dbhz": m[:, 9], "pr_var_m2": m[:, 2],
        "x_sv_m": m[:, 3], "y_sv_m": m[:, 4], "z_sv_m": m[:, 5],
        "clock_sv_m": 0.0, "iono_m": 0.0, "tropo_m": 0.0,
        "el_deg": m[:, 8], "az_deg": np.nan,
    })
    dup = obs.duplicated(["time_gps_s", "sv_id"], keep="first")
    if dup.any():
        report["duplicate_observations"] = int(dup.sum())
        obs = obs[~dup]
    obs = obs.sort_values(["time_gps_s", "sv_id"], kind="stable").reset_index(drop=True)
    sv_xyz = obs[["x_sv_m", "y_sv_m", "z_sv_m"]].to_numpy()
    if rx_xyz is None:
        wls, _ = solve_wls(obs, wls_settings or WlsSettings())
        t = wls["time_gps_s"].to_numpy()
        pos = fill_positions(t, wls[["x_m", "y_m", "z_m"]].to_numpy(), wls["ok"].to_numpy())
        rx = pos[np.searchsorted(t, obs["time_gps_s"].to_numpy())]
    else:
        rx = np.broadcast_to(np.asarray(rx_xyz, dtype=np.float64), sv_xyz.shape)
    good = np.isfinite(rx).all(axis=1)
    az = np.full(len(obs), np.nan)
    if good.any():
        az[good] = elevation_azimuth(rx[good], sv_xyz[good])[1]
    obs["az_deg"] = az
    if od_rows:
        o, _ = _matrix(path, od_rows, 13, "odom3")
        odo = pd.DataFrame({"time_gps_s": t0_gps_s + np.round(o[:, 0], 3),
                            "v_fwd_mps": o[:, 1], "yaw_rate_radps": o[:, 6],
                            "var_v_fwd_m2ps2": o[:, 7], "var_yaw_rate_rad2ps2": o[:, 12]})
        d = odo.duplicated("time_gps_s", keep="first")
        if d.any():
            report["duplicate_odometry"] = int(d.sum())
            odo = odo[~d]
        odo = ODOMETRY.validate(odo.sort_values("time_gps_s").reset_index(drop=True), str(path))
    else:
        odo = ODOMETRY.validate(pd.DataFrame({c: pd.Series(dtype=float)
                                              for c in ODOMETRY.names}), str(path))
    obs = OBSERVATIONS.validate(obs, str(path))
    obs.attrs["report"] = report
    return obs, odo


def read_librsf_gt(path, t0_gps_s: float) -> pd.DataFrame:
    """Read a libRSF ``*_GT.txt`` (``point3 t X Y Z ...``) into a GROUND_TRUTH table."""
    path = Path(path)
    by_type, _ = _records(path)
    rows = by_type.get("point3", [])
    if not rows:
        raise InputFileError(path, "no point3 lines")
    m, _ = _matrix(path, rows, 4, "point3")
    gt = pd.DataFrame({"time_gps_s": t0_gps_s + np.round(m[:, 0], 3),
                       "x_m": m[:, 1], "y_m": m[:, 2], "z_m": m[:, 3]})
    gt = gt[~gt.duplicated("time_gps_s", keep="first")]
    return GROUND_TRUTH.validate(gt.sort_values("time_gps_s").reset_index(drop=True), str(path))


def read(files: dict, options: dict, settings: IngestSettings) -> IngestResult:
    """Catalog reader ``librsf``: the input file (+ truth, + smartLoc NLOS labels joined by
    time and satellite, ``nlos``: 1/0, -1 unknown; the time offset that aligns the label
    file's epochs goes to ``report['label_time_offset_s']``)."""
    t0 = float(options["t0_gps_s"])
    obs, odo = read_librsf_input(files["input"], t0, wls_settings=settings.wls)
    report = {"reader": dict(obs.attrs.get("report", {}))}
    keep = settings.constellations
    if keep:
        obs = obs[obs["gnss"].isin(keep)].reset_index(drop=True)
    if "labels" in files:
        raw = read_rawx(files["labels"], int(t0 // SECONDS_PER_WEEK))
        obs = join_smartloc_labels(obs, raw, files["labels"], options["label_time_offset_s"])
        report["label_time_offset_s"] = obs.attrs["label_time_offset_s"]
        report["labelled"] = int((obs["nlos"] >= 0).sum())
    gt = read_librsf_gt(files["ground_truth"], t0) if "ground_truth" in files else None
    return finish_ingest(obs, gt, odo, settings, report)
