"""RINEX observations + broadcast navigation -> OBSERVATIONS table (satellite states,
satellite clock, broadcast ionosphere and troposphere, elevation/azimuth, masks)."""

from __future__ import annotations

from dataclasses import dataclass

import bisect

import numpy as np

from .columns import Columns, distinct_codes, str_array
from .constants import BAND_FREQUENCY_HZ, C_MPS, F_L1_HZ, GPS_BDS_OFFSET_S
from .corrections import black_eisner_mapping, klobuchar_iono_m, saastamoinen_zenith_m
from .ephemeris import SatelliteQueries
from .errors import InputFileError
from .geometry import ecef_to_geodetic
from .glonass import glonass_g1_hz
from .readers.rinex_nav import SUPPORTED, NavData
from .readers.rinex_obs import RinexObs
from .schemas import OBSERVATIONS
from .timescales import gps_span_text
from .wls import WlsSettings, pseudorange_variance_m2, solve_epochs



@dataclass(frozen=True)
class PreprocessSettings:
    """``elevation_mask_deg``: drop satellites below (default 10 deg, best WLS on TST of
    0/5/10/15); ``cn0_mask_dbhz``: drop below (None = keep all); ``constellations``: letters to
    keep (None = all with ephemerides); ``tx_iterations``: transmit-time iterations;
    ``max_eph_age_s``: per-letter override of the ephemeris age limit (default 4 h);
    ``max_height_jump_m``: first-WLS epochs whose height is farther than this from the
    median height of the first-WLS epochs up to them do not give geometry (the last
    plausible epoch before does). Every epoch's geometry reads epochs up to it only."""

    elevation_mask_deg: float = 10.0
    cn0_mask_dbhz: float | None = None
    constellations: tuple | None = None
    tx_iterations: int = 2
    max_eph_age_s: dict | None = None
    max_height_jump_m: float = 500.0


def _count(report, key, n):
    if n:
        report[key] = report.get(key, 0) + int(n)


def fill_positions(times: np.ndarray, xyz: np.ndarray, ok: np.ndarray, fallback=None):
    """Per-epoch receiver position for geometry, causal: the WLS where ok, else the last ok
    epoch before (held); before the first ok epoch ``fallback`` (3,) when given, else that
    first ok epoch's position (a receiver's first fix), else NaN."""
    out = np.array(xyz, dtype=np.float64, copy=True)
    good = np.flatnonzero(ok)
    if len(good) == 0:
        out[:] = np.nan if fallback is None else np.asarray(fallback, dtype=np.float64)
        return out
    j = np.searchsorted(times[good], times, side="right") - 1
    before = j < 0
    last = good[np.maximum(j, 0)]
    bad = ~np.asarray(ok, bool)
    out[bad] = xyz[last[bad]]
    lead = bad & before
    if lead.any() and fallback is not None:
        out[lead] = np.asarray(fallback, dtype=np.float64)
    return out


def causal_height_ok(height_m: np.ndarray, max_jump_m: float) -> np.ndarray:
    """True for epochs whose height lies within ``max_jump_m`` of the median height of the
    epochs up to and including them (a running median: nothing later is read)."""
    h = np.asarray(height_m, np.float64)
    return np.abs(h - running_median(h)) <= max_jump_m


def running_median(values: np.ndarray) -> np.ndarray:
    """The median of ``values[:k + 1]`` for every k (NaN skipped; NaN while none is finite)."""
    done: list[float] = []   # the finite values so far, sorted
    out: list[float] = []
    insort, append, nan = bisect.insort, out.append, float("nan")
    for v in np.asarray(values, np.float64).tolist():
        if v == v:
            insort(done, v)
        m = len(done)
        if not m:
            append(nan)
        elif m % 2:
            append(done[m // 2])
        else:
            append(0.5 * (done[m // 2] + done[m // 2 - 1]))
    return np.array(out, dtype=np.float64)


def carrier_frequency_hz(sv_ids: np.ndarray, codes: dict, nav: NavData) -> np.ndarray:
    """Carrier frequency (Hz) of the code read for each satellite (``codes``: system -> RINEX
    3 code, e.g. ``{"G": "C1C"}``; GLONASS G1 from the satellite's FDMA channel in ``nav``);
    NaN where unknown."""
    # once per distinct satellite, then per row
    sv, idx = distinct_codes(sv_ids)
    return _carrier_frequency(sv, codes, nav)[idx]


def _carrier_frequency(sv: np.ndarray, codes: dict, nav: NavData) -> np.ndarray:
    """:func:`carrier_frequency_hz` of distinct satellite ids ``sv``."""
    out = np.full(len(sv), np.nan)
    g = nav.glonass_records
    chan = dict(zip(g["sv_id"].tolist(), g["channel"].tolist()))   # the last record's
    for s, code in codes.items():
        m = np.array([x.startswith(s) for x in sv.tolist()], dtype=bool)   # few ids
        if s == "R" and code[1] == "1":
            out[m] = glonass_g1_hz([chan.get(x, np.nan) for x in sv[m]])
        else:
            out[m] = BAND_FREQUENCY_HZ.get(s, {}).get(code[1], np.nan)
    return out


def _elevation_azimuth(rx_epoch: np.ndarray, geo_epoch: np.ndarray, epoch: np.ndarray,
                       sv_xyz: np.ndarray):
    """``geometry.elevation_azimuth(rx_epoch[epoch], sv_xyz)`` (the same values) with the
    receiver's geodetic latitude and longitude (``geo_epoch``) and their sines and cosines
    once per epoch instead of once per satellite; rows in blocks of 4096 (arrays that stay in
    the cache and in the allocator's heap)."""
    lat, lon = geo_epoch[:, 0], geo_epoch[:, 1]
    trig = np.stack([np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)])
    el, az = np.empty(len(epoch)), np.empty(len(epoch))
    for lo in range(0, len(epoch), 4096):
        s = slice(lo, lo + 4096)
        ep = epoch[s]
        sl, cl, so, co = trig[:, ep]
        d = sv_xyz[s] - rx_epoch[ep]
        e = -so * d[:, 0] + co * d[:, 1]
        n = -sl * co * d[:, 0] - sl * so * d[:, 1] + cl * d[:, 2]
        u = cl * co * d[:, 0] + cl * so * d[:, 1] + sl * d[:, 2]
        el[s] = np.degrees(np.arctan2(u, np.hypot(e, n)))
        a = np.mod(np.degrees(np.arctan2(e, n)), 360.0)
        az[s] = np.where(a >= 360.0, 0.0, a)
    return el, az


def raise_uncovered(nav: NavData, t_rx: np.ndarray) -> None:
    """No observation has an ephemeris: an InputFileError naming the navigation files and
    both time spans (a navigation file of another day, typically)."""
    toe = np.concatenate([nav.kepler_records["toe_gps_s"].astype(np.float64),
                          nav.glonass_records["toe_gps_s"].astype(np.float64)])
    nav_span = (gps_span_text(toe.min(), toe.max()) if len(toe) else "no usable records")
    files = ", ".join(str(p) for p in nav.paths) or "the navigation data"
    raise InputFileError(files, f"the navigation does not cover the observations: "
                         f"ephemerides {nav_span}; observations "
                         f"{gps_span_text(t_rx.min(), t_rx.max())}: no satellite has an "
                         f"ephemeris valid at its transmission time")


def preprocess_rinex(raw: RinexObs, nav: NavData, settings: PreprocessSettings = PreprocessSettings(),
                     wls_settings: WlsSettings = WlsSettings()):
    """Turn raw RINEX observations into an OBSERVATIONS table; returns (observations as
    :class:`~.columns.Columns`, report).

    Steps: transmit time t_tx = t_rx - rho/c - dt_sv (iterated); satellite states at t_tx;
    clock_sv_m = c*dt_sv (polynomial + relativistic - TGD); a first WLS without atmosphere
    for the receiver position; el/az from it; Klobuchar (BeiDou: BDSA/BDSB when present, else
    GPS coefficients, scaled to B1I) and Saastamoinen; elevation and C/N0 masks. Rows lost at
    each step are counted in the report.
    """
    report: dict = {}
    df = raw.data
    want = set(settings.constellations) if settings.constellations else set(SUPPORTED)
    letters, letter_code = distinct_codes(df["gnss"])      # a few letters: isin on them
    keep = np.isin(letters, sorted(want & set(SUPPORTED)))[letter_code]
    _count(report, "unsupported_constellation", int((~keep).sum()))
    if not keep.all():
        df = df.where(keep)
    sv = df["sv_id"]
    t_rx = df["time_gps_s"].astype(np.float64)
    pr = df["pseudorange_m"].astype(np.float64)
    t_flight = t_rx - pr / C_MPS
    t_tx = t_flight                      # the first pass: no satellite clock yet
    # one ephemeris selection and one gather of the records' parameters for every iteration
    # (satellite_clocks / satellite_states at each t_tx: the same values)
    queries = SatelliteQueries(nav, sv, t_tx, settings.max_eph_age_s)
    for _ in range(max(settings.tx_iterations, 1) - 1):
        # the earlier iterations only give the clock: no orbits
        clk = queries.evaluate(t_tx, "clock")[2]
        t_tx = t_flight - np.nan_to_num(clk)
    # the rows with an ephemeris and their states (the others' NaN never made)
    rows, pos, vel, clk = queries.evaluate_selected(t_tx)
    finite = np.isfinite(pos).all(axis=1) & np.isfinite(clk)
    if not finite.all():
        rows, pos, vel, clk = rows[finite], pos[finite], vel[finite], clk[finite]
    if len(df) and not len(rows):
        raise_uncovered(nav, t_rx)
    _count(report, "no_ephemeris", len(df) - len(rows))
    if len(rows) < len(df):
        has = np.zeros(len(df), dtype=bool)
        has[rows] = True
        report["no_ephemeris_sv"] = sorted(set(sv[~has].tolist()))
        df = df.take(rows)
    gnss = str_array(df["gnss"])
    clock_sv_m = C_MPS * clk
    # satellites and systems as integer codes, once (the frequencies, the WLS clocks, the
    # ionosphere per system and the final order read them)
    sv_distinct, sv_code = distinct_codes(df["sv_id"])
    systems, cidx = distinct_codes(gnss)
    freq = _carrier_frequency(sv_distinct, raw.header.get("codes", {}), nav)[sv_code]
    _count(report, "unknown_frequency_iono_at_l1", int((~np.isfinite(freq)).sum()))
    freq_iono = np.where(np.isfinite(freq), freq, F_L1_HZ)

    # first WLS (no atmosphere, no mask) for the receiver position of each epoch
    times, epoch = distinct_codes(df["time_gps_s"].astype(np.float64, copy=False))
    x0 = raw.header.get("approx_xyz")
    # geometry only needs metres-level positions: a plain (non-robust) pass is enough, on
    # the C/N0 model's variances
    first = WlsSettings(**{**wls_settings.__dict__, "robust": "none",
                           "use_source_variance": False})
    var = pseudorange_variance_m2(df, first)
    wls_in = (epoch, cidx, pos, df["pseudorange_m"] + clock_sv_m, var)
    if len(epoch) and (epoch[1:] < epoch[:-1]).any():   # rows by epoch (a stable sort)
        order = np.argsort(epoch, kind="stable")
        wls_in = tuple(a[order] for a in wls_in)
    xyz, _, ok, _, _ = solve_epochs(times, wls_in[0], wls_in[1], len(systems), wls_in[2],
                                    wls_in[3], wls_in[4], first, x0)
    # geometry needs a plausible position: poorly conditioned epochs can be km off vertically
    if ok.any():
        h_first = ecef_to_geodetic(xyz[ok])[2]
        ok = ok.copy()
        ok[np.flatnonzero(ok)] = causal_height_ok(h_first, settings.max_height_jump_m)
    report["first_wls_ok_epochs"] = int(ok.sum())
    rx_epoch = fill_positions(times, xyz, ok, x0 if x0 is not None and np.linalg.norm(x0) > 1e6
                              else None)
    has_epoch = np.isfinite(rx_epoch).all(axis=1)
    has_rx = has_epoch[epoch]
    _count(report, "no_receiver_position", int((~has_rx).sum()))
    # the receiver's geodetic position once per epoch (row by row it is the same values)
    geo_epoch = np.full((len(times), 3), np.nan)
    if has_epoch.any():
        geo_epoch[has_epoch] = np.column_stack(ecef_to_geodetic(rx_epoch[has_epoch]))
    el, az = np.full(len(df), np.nan), np.full(len(df), np.nan)
    if has_rx.any():
        el[has_rx], az[has_rx] = _elevation_azimuth(rx_epoch, geo_epoch, epoch[has_rx],
                                                    pos[has_rx])

    # the rows kept (the masks' counts below, in the report's order): the corrections are
    # computed for them alone (the others' are never written)
    above = has_rx & (el >= settings.elevation_mask_deg)
    keep = above
    if settings.cn0_mask_dbhz is not None:
        low = above & (df["cn0_dbhz"].astype(np.float64) < settings.cn0_mask_dbhz)
        keep = above & ~low
    iono = np.zeros(len(df))
    gps_ab = (nav.iono.get("GPSA"), nav.iono.get("GPSB"))
    bds_ab = (nav.iono.get("BDSA"), nav.iono.get("BDSB"))
    # each system's coefficients and time offset, then every row in one evaluation
    coef, tow_offset = np.zeros((len(systems), 8)), np.zeros(len(systems))
    has_coef = np.zeros(len(systems), dtype=bool)
    for j, s in enumerate(systems):
        ab = bds_ab if s == "C" and bds_ab[0] is not None and bds_ab[1] is not None else gps_ab
        if ab[0] is None or ab[1] is None:
            _count(report, f"no_iono_coefficients_{s}", int(((cidx == j) & has_rx).sum()))
            continue
        coef[j, :4], coef[j, 4:] = np.ravel(ab[0]), np.ravel(ab[1])
        tow_offset[j] = GPS_BDS_OFFSET_S if s == "C" else 0.0
        has_coef[j] = True
    r = np.flatnonzero(keep & has_coef[cidx])
    if len(r):
        c, ep = cidx[r], epoch[r]
        ab = np.take(coef.T, c, axis=1)                  # (8, rows), contiguous rows
        iono[r] = klobuchar_iono_m(ab[:4], ab[4:], geo_epoch[ep, 0], geo_epoch[ep, 1],
                                   np.radians(el[r]), np.radians(az[r]),
                                   df["time_gps_s"][r] - tow_offset[c], freq_iono[r])
    tropo = np.zeros(len(df))
    # the zenith delay once per epoch, the mapping per satellite (saastamoinen_tropo_m's values)
    zenith = saastamoinen_zenith_m(geo_epoch[:, 0], geo_epoch[:, 2])
    tropo[keep] = zenith[epoch[keep]] * black_eisner_mapping(np.radians(el[keep]))

    out = Columns({
        "time_gps_s": df["time_gps_s"].astype(np.float64),
        "sv_id": df["sv_id"],
        "gnss": gnss,
        "pseudorange_m": df["pseudorange_m"].astype(np.float64),
        "cn0_dbhz": df["cn0_dbhz"].astype(np.float64),
        "doppler_hz": df["doppler_hz"].astype(np.float64),
        "x_sv_m": pos[:, 0], "y_sv_m": pos[:, 1], "z_sv_m": pos[:, 2],
        "vx_sv_mps": vel[:, 0], "vy_sv_mps": vel[:, 1], "vz_sv_mps": vel[:, 2],
        "clock_sv_m": clock_sv_m, "iono_m": iono, "tropo_m": tropo,
        "el_deg": el, "az_deg": az, "freq_hz": freq,
    })
    _count(report, "below_elevation_mask", int((has_rx & ~above).sum()))
    if settings.cn0_mask_dbhz is not None:
        _count(report, "below_cn0_mask", int(low.sum()))
    # rows by time, then satellite id (the order of sorted_by("time_gps_s", "sv_id"), from
    # the integer codes: one stable sort of epoch * n_satellites + satellite)
    rows = np.flatnonzero(keep)
    key = epoch[rows].astype(np.int64) * len(sv_distinct) + sv_code[rows]
    if len(key) and (key[1:] < key[:-1]).any():
        rows = rows[np.argsort(key, kind="stable")]
    out = out.take(rows)
    report["observations"] = len(out)
    return OBSERVATIONS.validate(out, "preprocess_rinex"), report
