"""The smartLoc raw export (``raw_full/``) and the catalog reader ``smartloc_raw``.

Files (one drive, GPS week in the ``;``-separated ones only):

- ``RXM-RAWX_CLEANED.csv``: comma-separated, quoted header ``"","time","GNSS_ID","SV_ID",
  "C","C_std","L","L_std","D","D_std","S","NLOS"``: every u-blox raw measurement with its
  city-model label (``NLOS`` 1/0); ``time`` is seconds of the GPS week;
- ``NAV-POSLLH.csv``: ``;``-separated, the NovAtel ground truth per epoch (``GPSWeek``,
  ``GPSSecondsOfWeek``, ``Longitude (GT Lon)``, ``Latitude (GT Lat)``, ``Height above
  ellipsoid (GT Height)``, ...);
- ``VELOCITY.csv`` / ``YAWRATE.csv``: ``;``-separated vehicle odometry at 50 Hz.

The catalog reader takes the drive's RINEX observation and navigation files for the
satellite states (the raw table has no navigation data) and copies each measurement's label
onto the RINEX observation of the same time (within 5 ms) and satellite; the pseudoranges of
the two must agree (they are the same measurement: to the millimetre on Potsdamer Platz).
libRSF files of the drive take the labels through :func:`join_smartloc_labels` (time offset
found by matching pseudoranges).

Error policy: a line with more or fewer fields than the header, an unreadable or non-finite
number, a non-integer week or satellite number, an unknown ``GNSS_ID``, a ground-truth
latitude/longitude/height out of range or an NLOS label other than 0/1 raises
``InputFileError`` naming the line; so do labels that match no observation of the drive
("labels of another drive"). A repeated (time, satellite) keeps the first and is counted in
``attrs['report']['duplicate_observations']``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..constants import SECONDS_PER_WEEK
from ..errors import InputFileError
from ..ingest import IngestResult, IngestSettings, ingest_rinex
from ..schemas import ODOMETRY
from .rinex_nav import read_rinex_nav
from .rinex_obs import read_rinex_obs
from .text_table import column_index, delimited_rows, numeric_column
from .truth_table import geodetic_truth

GNSS_NAME_LETTER = {"GPS": "G", "GLONASS": "R", "SBAS": "S", "GALILEO": "E", "BEIDOU": "C",
                    "QZSS": "J"}
MATCH_TOLERANCE_S = 0.005
PSEUDORANGE_TOLERANCE_M = 1.0


def _drop_repeats(obs: pd.DataFrame) -> pd.DataFrame:
    report: dict = {}
    dup = obs.duplicated(["time_gps_s", "sv_id"], keep="first").to_numpy()
    if dup.any():
        report["duplicate_observations"] = int(dup.sum())
    obs = obs[~dup].sort_values(["time_gps_s", "sv_id"], kind="stable").reset_index(drop=True)
    obs.attrs["report"] = report
    return obs


def read_rawx(path, gps_week: int) -> pd.DataFrame:
    """Read ``RXM-RAWX_CLEANED.csv``: time_gps_s (``gps_week`` + TOW, rounded to the ms),
    sv_id, gnss, pseudorange_m, pr_var_m2 (C_std^2), cn0_dbhz, doppler_hz, nlos (int8, 1/0).
    GLONASS satellites are numbered by slot (u-blox svId 1-24; 255, slot unknown, is dropped
    and counted in ``attrs['report']['unknown_glonass_slot']``), SBAS by PRN - 100."""
    path = Path(path)
    header, line_no, df = delimited_rows(path, ",")
    col = {k: column_index(header, k, path) for k in ("time", "GNSS_ID", "SV_ID", "C", "C_std",
                                                 "D", "S", "NLOS")}
    tow = numeric_column(df, col["time"], "time", line_no, path)
    if ((tow < 0) | (tow >= SECONDS_PER_WEEK)).any():
        k = int(np.flatnonzero((tow < 0) | (tow >= SECONDS_PER_WEEK))[0])
        raise InputFileError(path, "time of week out of range", line=int(line_no[k]),
                             field="time")
    names = df[col["GNSS_ID"]].str.strip().str.upper()
    letters = names.map(GNSS_NAME_LETTER)
    if letters.isna().any():
        k = int(np.flatnonzero(letters.isna().to_numpy())[0])
        raise InputFileError(path, f"unknown GNSS_ID '{names.iloc[k]}'", line=int(line_no[k]),
                             field="GNSS_ID")
    letters = letters.to_numpy().astype(object)
    svn = numeric_column(df, col["SV_ID"], "SV_ID", line_no, path, integer=True)
    svn = np.where(letters == "S", svn - 100, svn)
    unknown_slot = (letters == "R") & (svn == 255)
    if ((svn < 0) | (svn > 99))[~unknown_slot].any():   # before the cast: 1e30 is an integer
        k = int(np.flatnonzero(((svn < 0) | (svn > 99)) & ~unknown_slot)[0])
        raise InputFileError(path, "satellite number out of range", line=int(line_no[k]),
                             field="SV_ID")
    lab = df[col["NLOS"]].str.strip()
    if not lab.isin(["0", "1"]).all():
        k = int(np.flatnonzero(~lab.isin(["0", "1"]).to_numpy())[0])
        raise InputFileError(path, f"NLOS label '{lab.iloc[k]}' is not 0 or 1",
                             line=int(line_no[k]), field="NLOS")
    keep = ~unknown_slot
    sv = [f"{a}{int(b):02d}" for a, b in zip(letters[keep], svn[keep])]
    obs = pd.DataFrame({
        "time_gps_s": np.round(gps_week * SECONDS_PER_WEEK + tow[keep], 3),
        "sv_id": np.array(sv, dtype=object), "gnss": letters[keep],
        "pseudorange_m": numeric_column(df, col["C"], "C", line_no, path)[keep],
        "pr_var_m2": numeric_column(df, col["C_std"], "C_std", line_no, path)[keep] ** 2,
        "cn0_dbhz": numeric_column(df, col["S"], "S", line_no, path)[keep],
        "doppler_hz": numeric_column(df, col["D"], "D", line_no, path)[keep],
        "nlos": (lab.to_numpy()[keep] == "1").astype(np.int8)})
    obs = _drop_repeats(obs)
    if unknown_slot.any():
        obs.attrs["report"]["unknown_glonass_slot"] = int(unknown_slot.sum())
    return obs


def _gps_time(df, header, line_no, path) -> np.ndarray:
    week = numeric_column(df, column_index(header, "GPSWeek", path), "GPSWeek", line_no, path,
                    integer=True)
    tow = numeric_column(df, column_index(header, "GPSSecondsOfWeek", path), "GPSSecondsOfWeek",
                   line_no, path)
    bad = (week < 0) | (week > 1e5) | (tow < 0) | (tow >= SECONDS_PER_WEEK)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InputFileError(path, "GPS week/time of week out of range", line=int(line_no[k]))
    return np.round(week * SECONDS_PER_WEEK + tow, 3)


def read_posllh(path) -> pd.DataFrame:
    """Read ``NAV-POSLLH.csv`` into a GROUND_TRUTH table (ECEF of the NovAtel GT latitude,
    longitude and ellipsoidal height); a repeated time raises InputFileError naming it."""
    path = Path(path)
    header, line_no, df = delimited_rows(path, ";")
    t = _gps_time(df, header, line_no, path)
    lat, lon, h = (numeric_column(df, column_index(header, key, path), key, line_no, path)
                   for key in ("GT Lat", "GT Lon", "GT Height"))
    return geodetic_truth(path, t, lat, lon, h, line_no)


def read_odometry(velocity_path, yaw_rate_path, speed_sigma_mps: float,
                  yaw_rate_sigma_radps: float) -> pd.DataFrame:
    """``VELOCITY.csv`` and ``YAWRATE.csv`` -> an ODOMETRY table on the velocity file's times
    (the yaw rate taken at the nearest time within 10 ms; rows without one are dropped)."""
    out = []
    for path, key in ((velocity_path, "Velocity"), (yaw_rate_path, "Yaw-Rate")):
        path = Path(path)
        header, line_no, df = delimited_rows(path, ";")
        t = _gps_time(df, header, line_no, path)
        v = numeric_column(df, column_index(header, key, path), key, line_no, path)
        repeated = pd.Series(t).duplicated().to_numpy()
        if repeated.any():
            raise InputFileError(path, "repeated time",
                                 line=int(line_no[np.flatnonzero(repeated)[0]]))
        out.append(pd.DataFrame({"time_gps_s": t, key: v}).sort_values("time_gps_s"))
    od = pd.merge_asof(out[0], out[1], on="time_gps_s", direction="nearest", tolerance=0.01)
    od = od.dropna()
    return ODOMETRY.validate(pd.DataFrame({
        "time_gps_s": od["time_gps_s"].to_numpy(), "v_fwd_mps": od["Velocity"].to_numpy(),
        "yaw_rate_radps": od["Yaw-Rate"].to_numpy(),
        "var_v_fwd_m2ps2": speed_sigma_mps ** 2,
        "var_yaw_rate_rad2ps2": yaw_rate_sigma_radps ** 2}).reset_index(drop=True),
        str(velocity_path))


def match_labels(observations: pd.DataFrame, labels: pd.DataFrame, labels_path,
                 tolerance_s: float = MATCH_TOLERANCE_S,
                 pr_tolerance_m: float = PSEUDORANGE_TOLERANCE_M) -> tuple[pd.DataFrame, dict]:
    """Copy ``labels['nlos']`` onto the observations of the same satellite whose time lies
    within ``tolerance_s`` and whose pseudorange agrees within ``pr_tolerance_m`` (the same
    raw measurement); ``nlos`` -1 elsewhere. Returns (observations, report). Raises
    InputFileError naming ``labels_path`` when under half of the observations find their
    label row: the labels belong to another drive."""
    obs = observations.drop(columns=["nlos"], errors="ignore").reset_index(drop=True)
    lab = labels[["time_gps_s", "sv_id", "pseudorange_m", "nlos"]].rename(
        columns={"time_gps_s": "t_label", "pseudorange_m": "pr_label"}).sort_values("t_label")
    left = obs[["time_gps_s", "sv_id", "pseudorange_m"]].assign(_row=np.arange(len(obs)))
    lab["sv_id"] = lab["sv_id"].astype(object)
    left["sv_id"] = left["sv_id"].astype(object)
    m = pd.merge_asof(left.sort_values("time_gps_s"), lab, left_on="time_gps_s",
                      right_on="t_label", by="sv_id", direction="nearest",
                      tolerance=tolerance_s)
    same = (m["pr_label"] - m["pseudorange_m"]).abs().to_numpy() <= pr_tolerance_m
    nlos = np.full(len(obs), -1, dtype=np.int8)
    rows = m["_row"].to_numpy()
    nlos[rows[same]] = m["nlos"].to_numpy()[same].astype(np.int8)
    matched = int(same.sum())
    report = {"label_rows": int(len(labels)), "labelled": matched,
              "label_pseudorange_mismatch": int((m["pr_label"].notna().to_numpy() & ~same).sum()),
              "observations_without_label": int(len(obs) - matched)}
    if len(obs) and matched < 0.5 * len(obs):
        raise InputFileError(labels_path, f"labels of another drive? only {matched} of "
                                          f"{len(obs)} observations find a label row of the "
                                          "same time, satellite and pseudorange")
    obs["nlos"] = nlos
    return obs, report


def estimate_time_offset(librsf_obs: pd.DataFrame, raw_obs: pd.DataFrame,
                         search_s: float = 2.0) -> tuple[float, dict]:
    """Offset (s) to add to libRSF epoch times so that they land on the raw epochs that hold
    the same measurements.

    For a candidate pairing of epochs, the difference libRSF minus raw pseudorange of each
    satellite is its satellite clock and atmosphere (libRSF removed them): nearly constant in
    time. A wrong pairing adds range rate x time error. The candidate shifts are the lags
    between libRSF and raw epoch times within +-``search_s``; the one with the smallest median
    over satellites of the std of that difference wins. Returns (offset_s, details); the
    offset is NaN when no lag pairs enough measurements.
    """
    lt = np.unique(librsf_obs["time_gps_s"].to_numpy())
    rt = np.unique(raw_obs["time_gps_s"].to_numpy())
    # lags between nearby epochs only (both files run at ~5 Hz over the same drive)
    j = np.searchsorted(rt, lt)
    cand = np.concatenate([rt[np.clip(j + d, 0, len(rt) - 1)] - lt
                           for d in range(-12, 13)]) if len(rt) else np.empty(0)
    lags = np.unique(np.round(cand, 3))
    lags = lags[np.abs(lags) <= search_s]
    best = (np.inf, np.nan)
    scores = {}
    lib = librsf_obs[["time_gps_s", "sv_id", "pseudorange_m"]]
    raw = raw_obs[["time_gps_s", "sv_id", "pseudorange_m"]]
    for lag in lags:
        shifted = lib.assign(time_gps_s=np.round(lib["time_gps_s"] + lag, 3))
        m = shifted.merge(raw, on=["time_gps_s", "sv_id"], suffixes=("_lib", "_raw"))
        if len(m) < 20 or m["time_gps_s"].nunique() < 3:
            continue
        d = m["pseudorange_m_lib"] - m["pseudorange_m_raw"]
        per_sv = d.groupby(m["sv_id"]).std().dropna()
        if len(per_sv) < 4:
            continue
        score = float(per_sv.median())
        scores[float(lag)] = score
        if score < best[0]:
            best = (score, float(lag))
    return best[1], {"median_std_m": best[0], "scores": scores}


def join_smartloc_labels(librsf_obs: pd.DataFrame, raw_obs: pd.DataFrame, labels_path,
                         offset_s: float | None = None) -> pd.DataFrame:
    """Copy the raw file's NLOS labels onto libRSF observations (``nlos`` int8, -1 where the
    raw file has no matching measurement). Epochs are aligned by ``estimate_time_offset``
    unless ``offset_s`` is given; the offset is stored in ``attrs['label_time_offset_s']``.
    Raises InputFileError naming ``labels_path`` when no time lag pairs the two files'
    pseudoranges (labels of another drive)."""
    if offset_s is None:
        offset_s, det = estimate_time_offset(librsf_obs, raw_obs)
        if not np.isfinite(offset_s) or det["median_std_m"] > PSEUDORANGE_TOLERANCE_M:
            raise InputFileError(labels_path, "labels of another drive? no time lag within "
                                              "2 s pairs their pseudoranges with the input's")
    key = np.round(librsf_obs["time_gps_s"].to_numpy() + offset_s, 3)
    lab = raw_obs[["time_gps_s", "sv_id", "nlos"]].rename(columns={"time_gps_s": "_k"})
    out = librsf_obs.assign(_k=key).drop(columns=["nlos"], errors="ignore")
    out = out.merge(lab, on=["_k", "sv_id"], how="left").drop(columns="_k")
    out["nlos"] = out["nlos"].fillna(-1).astype(np.int8)
    out.attrs = dict(librsf_obs.attrs)
    out.attrs["label_time_offset_s"] = float(offset_s)
    return out


def read(files: dict, options: dict, settings: IngestSettings) -> IngestResult:
    """Catalog reader ``smartloc_raw``: RINEX observations + navigation for the satellite
    states, NAV-POSLLH truth, VELOCITY/YAWRATE odometry and RXM-RAWX labels."""
    raw = read_rinex_obs(files["obs"], settings.constellations)
    nav = read_rinex_nav(files["nav"])
    gt = read_posllh(files["ground_truth"])
    odo = read_odometry(files["velocity"], files["yaw_rate"], options["speed_sigma_mps"],
                        options["yaw_rate_sigma_radps"])
    result = ingest_rinex(raw, nav, gt, odo, settings).frames()
    if "labels" in files:
        week = int(result.observations["time_gps_s"].min() // SECONDS_PER_WEEK)
        labels = read_rawx(files["labels"], week)
        obs, label_report = match_labels(result.observations, labels, files["labels"])
        result.observations = obs
        result.report["labels"] = {**labels.attrs.get("report", {}), **label_report}
    return result
