"""smartLoc raw CSV (``;``-separated, header names every column) and NLOS-label joining.

The raw file holds u-blox measurements (``prMes``, ``cno``, ``prStdev``, ``gnssId``,
``svId``), the NovAtel ground truth per epoch and an NLOS label per measurement (0/1, ``#``
unknown). It carries no navigation data, so satellite positions, ``clock_sv_m``, ``iono_m``,
``tropo_m``, ``el_deg`` and ``az_deg`` are NaN: the table is used for its NLOS labels, joined
onto the libRSF observations of the same drive (``join_smartloc_labels``), and for its
pseudoranges in time alignment.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..constants import SECONDS_PER_WEEK
from ..errors import InputFileError
from ..geometry import geodetic_to_ecef
from ..schemas import GROUND_TRUTH
from .urbannav_gt import check_geodetic

GNSS_NAME_LETTER = {"GPS": "G", "GLONASS": "R", "SBAS": "S", "GALILEO": "E", "BEIDOU": "C",
                    "QZSS": "J"}
_COLS = {"week": "GPSWeek", "tow": "GPSSecondsOfWeek", "lon": "Longitude (GT Lon)",
         "lat": "Latitude (GT Lat)", "h": "Height above ellipsoid (GT Height)",
         "pr": "prMes", "cno": "cno", "prstd": "prStdev", "gnss": "gnssId", "sv": "svId",
         "nlos": "NLOS"}


def _find(columns, key: str, path) -> str:
    for c in columns:
        if c.startswith(key + " ") or c == key or f"({key})" in c:
            return c
    raise InputFileError(path, f"no column for '{key}' in the header", line=1, field=key)


def read_smartloc_raw(path):
    """Read the smartLoc raw CSV -> (observations, ground_truth).

    observations: time_gps_s (week*604800 + TOW), sv_id, gnss, pseudorange_m, cn0_dbhz,
    pr_var_m2 (prStdev^2), nlos int8 (1 NLOS, 0 LOS, -1 for '#'), and NaN for the columns that
    need navigation data (x/y/z_sv_m, clock_sv_m, iono_m, tropo_m, el_deg, az_deg).
    ground_truth: one ECEF row per epoch from the GT latitude/longitude/height.

    Error policy: a line with more or fewer fields than the header, an unreadable or
    non-finite number, a non-integer week or satellite number, an unknown ``gnssId``, a
    ground-truth latitude/longitude/height out of range or an NLOS label other than 0/1/#
    raises ``InputFileError`` naming the line. A repeated (time, satellite) keeps the first
    and is counted in ``observations.attrs['report']['duplicate_observations']``.
    """
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputFileError(path, f"not UTF-8 text ({exc.reason})") from None
    if not text.strip():
        raise InputFileError(path, "empty file")
    # split by hand, not with a CSV parser: no quoting (a stray '"' must not join lines), and
    # a line with more or fewer fields than the header is named, not padded or refused vaguely
    lines = [ln[:-1] if ln.endswith("\r") else ln for ln in text.split("\n")]
    header = lines[0].split(";")
    if len(header) < 2:
        raise InputFileError(path, "first line is not a ';'-separated header", line=1)
    body = [(i + 1, ln.split(";")) for i, ln in enumerate(lines[1:], 1) if ln.strip()]
    for ln_no, parts in body:
        if len(parts) != len(header):
            raise InputFileError(path, f"line has {len(parts)} fields, the header "
                                       f"{len(header)}", line=ln_no)
    line_no = np.array([r[0] for r in body], dtype=np.int64)
    df = pd.DataFrame([r[1] for r in body], columns=header, dtype=object)
    if df.empty:
        raise InputFileError(path, "no data rows")
    cols = {k: _find(df.columns, v, path) for k, v in _COLS.items()}

    def num(key, integer=False):
        raw = df[cols[key]]
        s = pd.to_numeric(raw.str.strip(), errors="coerce").to_numpy(dtype=np.float64)
        bad = ~np.isfinite(s)
        if integer:
            bad |= np.isfinite(s) & (s != np.round(s))
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            what = "an integer" if integer and np.isfinite(s[k]) else "a finite number"
            raise InputFileError(path, f"'{raw.iloc[k]}' is not {what}", line=int(line_no[k]),
                                 field=cols[key])
        return s

    t = num("week", integer=True) * SECONDS_PER_WEEK + num("tow")
    t = np.round(t, 3)
    names = df[cols["gnss"]].str.strip().str.upper()
    letters = names.map(GNSS_NAME_LETTER)
    if letters.isna().any():
        k = int(np.flatnonzero(letters.isna().to_numpy())[0])
        raise InputFileError(path, f"unknown gnssId '{names.iloc[k]}'", line=int(line_no[k]),
                             field=cols["gnss"])
    svn = num("sv", integer=True)
    svn = np.where(letters.to_numpy() == "S", svn - 100, svn)
    if ((svn < 0) | (svn > 99)).any():          # before the cast: 1e30 is an integer too
        k = int(np.flatnonzero((svn < 0) | (svn > 99))[0])
        raise InputFileError(path, "satellite number out of range", line=int(line_no[k]),
                             field=cols["sv"])
    sv = [f"{a}{b:02d}" for a, b in zip(letters.to_numpy(), svn.astype(np.int64))]
    lab = df[cols["nlos"]].str.strip()
    if not lab.isin(["0", "1", "#"]).all():
        k = int(np.flatnonzero(~lab.isin(["0", "1", "#"]).to_numpy())[0])
        raise InputFileError(path, f"NLOS label '{lab.iloc[k]}' is not 0, 1 or #",
                             line=int(line_no[k]), field=cols["nlos"])
    nlos = np.where(lab == "1", 1, np.where(lab == "0", 0, -1)).astype(np.int8)
    nan = np.full(len(df), np.nan)
    obs = pd.DataFrame({"time_gps_s": t, "sv_id": np.array(sv, dtype=object),
                        "gnss": letters.to_numpy().astype(object),
                        "pseudorange_m": num("pr"), "cn0_dbhz": num("cno"),
                        "pr_var_m2": num("prstd") ** 2,
                        "x_sv_m": nan, "y_sv_m": nan, "z_sv_m": nan, "clock_sv_m": nan,
                        "iono_m": nan, "tropo_m": nan, "el_deg": nan, "az_deg": nan,
                        "nlos": nlos})
    report: dict = {}
    dup = obs.duplicated(["time_gps_s", "sv_id"], keep="first").to_numpy()
    if dup.any():
        report["duplicate_observations"] = int(dup.sum())
    obs = obs[~dup].sort_values(["time_gps_s", "sv_id"], kind="stable").reset_index(drop=True)
    lat, lon, h = num("lat"), num("lon"), num("h")
    check_geodetic(path, lat, lon, h, line_no)
    ep = pd.DataFrame({"time_gps_s": t, "lat": lat, "lon": lon, "h": h})
    ep = ep.drop_duplicates("time_gps_s").sort_values("time_gps_s")
    xyz = geodetic_to_ecef(np.radians(ep["lat"].to_numpy()), np.radians(ep["lon"].to_numpy()),
                           ep["h"].to_numpy())
    gt = pd.DataFrame({"time_gps_s": ep["time_gps_s"].to_numpy(), "x_m": xyz[:, 0],
                       "y_m": xyz[:, 1], "z_m": xyz[:, 2]})
    obs.attrs["report"] = report
    return obs, GROUND_TRUTH.validate(gt, str(path))


def estimate_time_offset(librsf_obs: pd.DataFrame, raw_obs: pd.DataFrame, t0_gps_s: float,
                         search_s: float = 2.0) -> tuple[float, dict]:
    """Offset (s) to add to ``t0_gps_s + t`` so that libRSF epochs land on the raw epochs that
    hold the same measurements.

    For a candidate pairing of epochs, the difference libRSF minus raw pseudorange of each
    satellite is its satellite clock and atmosphere (libRSF removed them): nearly constant in
    time. A wrong pairing adds range rate x time error. The candidate shifts are the lags
    between libRSF and raw epoch times within +-``search_s``; the one with the smallest median
    over satellites of the std of that difference wins. Returns (offset_s, details).
    """
    lt = np.unique(librsf_obs["time_gps_s"].to_numpy())
    rt = np.unique(raw_obs["time_gps_s"].to_numpy())
    lags = np.unique(np.round((rt[:, None] - lt[None, :]).ravel(), 3))
    lags = lags[np.abs(lags) <= search_s]
    best = (np.inf, 0.0)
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


def join_smartloc_labels(librsf_obs: pd.DataFrame, raw_obs: pd.DataFrame, t0_gps_s: float,
                         offset_s: float | None = None) -> pd.DataFrame:
    """Copy the raw file's NLOS labels onto libRSF observations (``nlos`` int8, -1 where the
    raw file has no label or no matching measurement). Epochs are aligned by
    ``estimate_time_offset`` unless ``offset_s`` is given; the offset is stored in
    ``attrs['label_time_offset_s']``."""
    if offset_s is None:
        offset_s, _ = estimate_time_offset(librsf_obs, raw_obs, t0_gps_s)
    key = np.round(librsf_obs["time_gps_s"].to_numpy() + offset_s, 3)
    lab = raw_obs[["time_gps_s", "sv_id", "nlos"]].rename(columns={"time_gps_s": "_k"})
    out = librsf_obs.assign(_k=key).drop(columns=["nlos"], errors="ignore")
    out = out.merge(lab, on=["_k", "sv_id"], how="left").drop(columns="_k")
    out["nlos"] = out["nlos"].fillna(-1).astype(np.int8)
    out.attrs = dict(librsf_obs.attrs)
    out.attrs["label_time_offset_s"] = float(offset_s)
    return out
