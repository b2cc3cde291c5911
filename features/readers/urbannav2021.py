"""UrbanNav Hong Kong 2021 labelled tables (``csv/<PLACE>_<receiver>.csv``) and the catalog
reader ``urbannav2021``.

One row per satellite and epoch: ``gps_tow_s`` (seconds of a GPS week the file does not
carry: the ``gps_week`` option), the receiver's own fix and its error, the truth
``gt_x_m, gt_y_m, gt_z_m`` (ECEF; fix minus error), ``sat_idx_rtklib``, ``pseudorange_m``
(satellite clock removed), ``sat_x_m, sat_y_m, sat_z_m`` (ECEF in the frame of *reception*:
Earth rotation during the flight applied, see :func:`to_transmit_frame`), ``elev_deg,
azim_deg`` (from the receiver's own fix, so usable as features), ``cn0_dbhz`` and
``label_1_LOS_0_NLOS``.

Checked on the shared files (``docs/datasets.md``):

- satellite numbers: 1-32 are GPS PRNs; BeiDou is number - 86 (87-91 are the five GEO
  satellites over 58.7-160 E at 0 deg latitude, 92-96, 99 and 102 IGSO orbits of 42,000 km,
  97, 98, 100 and 107-114 MEO orbits of 27,900 km: C01-C05, C06-C10, C13, C16, C11, C12,
  C14, C21-C28). Other numbers raise InputFileError;
- label polarity: 1 = LOS (``nlos`` = 1 - label): C/N0 and elevation are higher, and the
  pseudorange error against the truth lower, for label 1;
- truth: the ``gt_*`` columns are the truth by default; the optional ``span_truth`` file
  (the official SPAN-CPT trajectory of TST / Whampoa) is compared with them and the
  differences go to ``report['truth_check']``; ``truth: span`` takes that file instead (at
  the table's epochs). The columns differ from SPAN by more than 1 m at 35-47 % of the
  u-blox / Xiaomi epochs and 97-100 % of the NovAtel ones (NovAtel: about 9 m in height),
  and LOS residuals are smaller against SPAN in every file: the catalog uses SPAN where a
  place has it.

Observations get ``clock_sv_m`` = 0 (removed in the file) and ``iono_m`` = ``tropo_m`` = 0:
once the satellite frame is right, the LOS residuals against the truth show no atmosphere
left (median |residual| 0.6-3 m, no rise at low elevation), and Saastamoinen on top makes
them larger in all eight files; ``tropo: saastamoinen`` applies it anyway (at the WLS
position, no truth used). No broadcast ionosphere coefficients exist for these drives.

Error policy: a line with more or fewer fields than the header, a missing column, a value
that is not a finite number (the truth may be 'nan': that epoch has no truth, counted in
``epochs_without_truth``), an unknown satellite number or a label other than 0/1 raises
``InputFileError`` naming the file, line and column. A repeated (time, satellite) keeps its
first row (``duplicate_observations``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..constants import C_MPS, OMEGA_E_RADPS, SECONDS_PER_WEEK
from ..corrections import saastamoinen_tropo_m
from ..errors import InputFileError
from ..geometry import earth_rotation, ecef_to_enu, ecef_to_geodetic
from ..ingest import IngestResult, IngestSettings, finish_ingest
from ..preprocess import fill_positions
from ..schemas import GROUND_TRUTH, OBSERVATIONS
from ..wls import solve_wls
from .text_table import column_index, delimited_rows, numeric_column
from .truth_table import check_geodetic
from .urbannav_gt import read_urbannav_span

BEIDOU_OFFSET = 86                  # RTKLIB satellite number of C01 minus 1 in these files
GPS_MAX = 32
BEIDOU_MAX_PRN = 63
COLUMNS = ("gps_tow_s", "gt_x_m", "gt_y_m", "gt_z_m", "sat_idx_rtklib", "pseudorange_m",
           "sat_x_m", "sat_y_m", "sat_z_m", "elev_deg", "azim_deg", "cn0_dbhz",
           "label_1_LOS_0_NLOS")


def rtklib_sv_id(sat_idx: np.ndarray) -> np.ndarray:
    """RTKLIB satellite numbers of these files -> sv_id ('G05', 'C14'); '' where unknown."""
    idx = np.asarray(sat_idx, dtype=np.int64)
    out = np.full(len(idx), "", dtype=object)
    gps = (idx >= 1) & (idx <= GPS_MAX)
    bds = (idx > BEIDOU_OFFSET) & (idx <= BEIDOU_OFFSET + BEIDOU_MAX_PRN)
    out[gps] = [f"G{i:02d}" for i in idx[gps]]
    out[bds] = [f"C{i - BEIDOU_OFFSET:02d}" for i in idx[bds]]
    return out


def read_urbannav2021(path, gps_week: int) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Read one labelled table -> (observations, ground truth of the ``gt_*`` columns).

    observations: time_gps_s, sv_id, gnss, pseudorange_m, cn0_dbhz, x/y/z_sv_m, el_deg,
    az_deg, nlos (int8: 1 NLOS, 0 LOS), clock_sv_m/iono_m/tropo_m = 0; report in
    ``attrs['report']``.
    """
    path = Path(path)
    header, line_no, df = delimited_rows(path, ",")
    col = {k: column_index(header, k, path) for k in COLUMNS}

    def num(key, **kw):
        return numeric_column(df, col[key], key, line_no, path, **kw)

    tow = num("gps_tow_s")
    if ((tow < 0) | (tow >= SECONDS_PER_WEEK)).any():
        k = int(np.flatnonzero((tow < 0) | (tow >= SECONDS_PER_WEEK))[0])
        raise InputFileError(path, "time of week out of range", line=int(line_no[k]),
                             field="gps_tow_s")
    idx = num("sat_idx_rtklib", integer=True)
    sv = rtklib_sv_id(np.clip(idx, -1, 1e6))
    if (sv == "").any():
        k = int(np.flatnonzero(sv == "")[0])
        raise InputFileError(path, f"RTKLIB satellite number {idx[k]:g} is neither GPS "
                                   f"(1-{GPS_MAX}) nor BeiDou ({BEIDOU_OFFSET + 1}-"
                                   f"{BEIDOU_OFFSET + BEIDOU_MAX_PRN})", line=int(line_no[k]),
                             field="sat_idx_rtklib")
    label = num("label_1_LOS_0_NLOS")
    if not np.isin(label, (0.0, 1.0)).all():
        k = int(np.flatnonzero(~np.isin(label, (0.0, 1.0)))[0])
        raise InputFileError(path, f"label {label[k]!r} is not 0 or 1", line=int(line_no[k]),
                             field="label_1_LOS_0_NLOS")
    t = np.round(gps_week * SECONDS_PER_WEEK + tow, 3)
    gt = np.column_stack([num(k, allow_nan=True) for k in ("gt_x_m", "gt_y_m", "gt_z_m")])
    sat = np.column_stack([num(k) for k in ("sat_x_m", "sat_y_m", "sat_z_m")])
    obs = pd.DataFrame({
        "time_gps_s": t, "sv_id": sv, "gnss": np.array([s[0] for s in sv], dtype=object),
        "pseudorange_m": num("pseudorange_m"), "cn0_dbhz": num("cn0_dbhz"),
        "x_sv_m": sat[:, 0], "y_sv_m": sat[:, 1], "z_sv_m": sat[:, 2],
        "clock_sv_m": 0.0, "iono_m": 0.0, "tropo_m": 0.0,
        "el_deg": num("elev_deg"), "az_deg": num("azim_deg"),
        "nlos": (1 - label).astype(np.int8)})
    report: dict = {}
    dup = obs.duplicated(["time_gps_s", "sv_id"], keep="first").to_numpy()
    if dup.any():
        report["duplicate_observations"] = int(dup.sum())
    has_truth = np.isfinite(gt).all(axis=1)
    if has_truth.any():
        lat, lon, h = ecef_to_geodetic(gt[has_truth])
        check_geodetic(path, np.degrees(lat), np.degrees(lon), h, line_no[has_truth])
    first = ~pd.Series(t).duplicated().to_numpy() & has_truth
    truth = pd.DataFrame({"time_gps_s": t[first], "x_m": gt[first, 0], "y_m": gt[first, 1],
                          "z_m": gt[first, 2]}).sort_values("time_gps_s")
    n_epochs = len(np.unique(t))
    if len(truth) < n_epochs:
        report["epochs_without_truth"] = int(n_epochs - len(truth))
    obs = obs[~dup].sort_values(["time_gps_s", "sv_id"], kind="stable").reset_index(drop=True)
    obs = OBSERVATIONS.validate(obs, str(path))
    obs.attrs["report"] = report
    return obs, GROUND_TRUTH.validate(truth.reset_index(drop=True), str(path))


def truth_difference(truth: pd.DataFrame, reference: pd.DataFrame) -> dict:
    """How far ``truth`` lies from ``reference`` (GROUND_TRUTH tables) at their common times:
    horizontal and vertical quantiles (m, local ENU) and the fraction beyond 1 m."""
    m = truth.merge(reference, on="time_gps_s", suffixes=("", "_ref"))
    if not len(m):
        return {"epochs": 0}
    a = m[["x_m", "y_m", "z_m"]].to_numpy()
    b = m[["x_m_ref", "y_m_ref", "z_m_ref"]].to_numpy()
    e = ecef_to_enu(a, b[0]) - ecef_to_enu(b, b[0])
    h, u = np.hypot(e[:, 0], e[:, 1]), np.abs(e[:, 2])
    q = lambda v, p: float(np.percentile(v, p))  # noqa: E731
    return {"epochs": int(len(m)), "h_p50_m": q(h, 50), "h_p90_m": q(h, 90), "h_max_m": q(h, 100),
            "up_p50_m": q(u, 50), "up_p90_m": q(u, 90), "up_max_m": q(u, 100),
            "fraction_3d_beyond_1m": float(np.mean(np.hypot(h, u) > 1.0))}


def wls_positions(obs: pd.DataFrame, settings: IngestSettings) -> np.ndarray:
    """Receiver position per observation row from a per-epoch WLS (the nearest solved epoch
    where one did not solve; NaN if none did)."""
    wls, _ = solve_wls(obs, settings.wls)
    t = wls["time_gps_s"].to_numpy()
    pos = fill_positions(t, wls[["x_m", "y_m", "z_m"]].to_numpy(), wls["ok"].to_numpy())
    return pos[np.searchsorted(t, obs["time_gps_s"].to_numpy())]


def to_transmit_frame(obs: pd.DataFrame, settings: IngestSettings) -> pd.DataFrame:
    """Satellite positions given in the ECEF frame of reception (as these tables hold them)
    turned into the frame of transmission, which the pseudorange model (with its Sagnac
    term) expects. The flight time is the range to the receiver over c; the receiver comes
    from a WLS on positions turned by the pseudorange's flight time (u-blox clocks are off by
    up to 4 ms, i.e. 8 m of rotation), then the rotation is redone with the range to it."""
    rx_frame = obs[["x_sv_m", "y_sv_m", "z_sv_m"]].to_numpy()
    first = earth_rotation(rx_frame, OMEGA_E_RADPS * obs["pseudorange_m"].to_numpy() / C_MPS)
    rx = wls_positions(obs.assign(x_sv_m=first[:, 0], y_sv_m=first[:, 1], z_sv_m=first[:, 2]),
                       settings)
    tau = np.linalg.norm(rx_frame - rx, axis=1) / C_MPS
    tau = np.where(np.isfinite(tau), tau, obs["pseudorange_m"].to_numpy() / C_MPS)
    tx = earth_rotation(rx_frame, OMEGA_E_RADPS * tau)
    return obs.assign(x_sv_m=tx[:, 0], y_sv_m=tx[:, 1], z_sv_m=tx[:, 2])


def read(files: dict, options: dict, settings: IngestSettings) -> IngestResult:
    """Catalog reader ``urbannav2021``: the labelled table (satellites turned to the frame of
    transmission), its truth or SPAN's (``truth``), the check of one against the other."""
    obs, truth = read_urbannav2021(files["table"], int(options["gps_week"]))
    report = {"reader": dict(obs.attrs.get("report", {}))}
    keep = settings.constellations
    if keep:
        obs = obs[obs["gnss"].isin(keep)].reset_index(drop=True)
    if "span_truth" in files:
        span = read_urbannav_span(files["span_truth"])
        report["truth_check"] = truth_difference(truth, span)
        if options["truth"] == "span":
            # the table's own epochs: the SPAN file spans the whole drive of the place
            truth = span[span["time_gps_s"].isin(obs["time_gps_s"].unique())].reset_index(
                drop=True)
    elif options["truth"] == "span":
        raise InputFileError(files["table"], "option truth: span needs the span_truth file",
                             field="truth")
    obs = to_transmit_frame(obs, settings)
    if options["tropo"] == "saastamoinen":
        rx = wls_positions(obs, settings)
        good = np.isfinite(rx).all(axis=1)
        lat, _, h = ecef_to_geodetic(rx[good])
        tropo = np.zeros(len(obs))
        tropo[good] = saastamoinen_tropo_m(lat, h, np.radians(obs["el_deg"].to_numpy()[good]))
        obs["tropo_m"] = tropo
    return finish_ingest(obs, truth, None, settings, report)
