"""Synthetic urban drives: a vehicle on the streets of a synthetic city, GNSS observations with
their exact truth (NLOS flag and pseudorange error), ground truth and odometry.

Measurement model (the one the preprocessing inverts, see ``features/schemas.py``)::

    pseudorange_m = |p_sv - p| + sagnac_m(p, p_sv) + c*dt_rx + isb[gnss] - clock_sv_m
                    + iono_m + tropo_m + true_pr_error_m

with ``p_sv`` at the true transmit time in the ECEF frame of that instant, ``iono_m`` and
``tropo_m`` from the very models the preprocessing removes (Klobuchar, Saastamoinen), and
``true_pr_error_m`` everything it does not model: NLOS extra path (facade reflection or roof
edge diffraction), LOS multipath off nearby walls, thermal noise. ``time_gps_s`` is the true
GPS time of reception (the receiver clock error is in the pseudoranges only).

A satellite whose direct ray is blocked is received (``true_nlos``) by its best facade
reflection or, failing that, diffracted over a roof edge when the knife-edge loss is at most
``diffraction_max_loss_db`` (0 turns diffraction off); otherwise, or when its C/N0 falls under
``cn0_min_dbhz``, it is absent. ``nlos`` is -1 (unknown) as from a real receiver.
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass, field, fields

import numpy as np
import pandas as pd
from scipy.signal import lfilter

from ..constants import C_MPS, F_B1I_HZ, F_L1_HZ, SECONDS_PER_WEEK
from ..corrections import klobuchar_iono_m, saastamoinen_tropo_m
from ..geometry import ecef_to_geodetic, elevation_azimuth, enu_rotation, geodetic_to_ecef, sagnac_m
from ..schemas import GROUND_TRUTH, OBSERVATIONS, ODOMETRY
from ..readers.rinex_write import NAV_FIELDS, write_rinex_nav, write_rinex_obs
from .city import City, build_city
from .orbits import broadcast_elements, build_constellations, sv_clock_m, sv_position_ecef
from .raytrace import knife_edge_loss_db, reflect, trace

_MS_M = 1e-3 * C_MPS                       # one millisecond of clock, m
_FREQ_HZ = {"G": F_L1_HZ, "E": F_L1_HZ, "C": F_B1I_HZ}
_HK_START_GPS_S = 2051 * SECONDS_PER_WEEK + 12 * 3600 + 44 * 60    # 2019-04-28 12:44 GPST
_BERLIN_START_GPS_S = 2051 * SECONDS_PER_WEEK + 126600.0            # 2019-04-29 11:10 GPST


@dataclass(frozen=True)
class SyntheticSettings:
    """Everything a synthetic drive depends on (SI units as named). Build with
    ``settings_for(preset, **overrides)``; every random draw derives from ``seed``."""

    preset: str = "synthetic_dense"
    seed: int = 0
    duration_s: float = 300.0
    rate_hz: float = 1.0
    # place and time
    lat_deg: float = 22.2988
    lon_deg: float = 114.1722
    h_m: float = 5.0
    start_gps_s: float = _HK_START_GPS_S
    # city
    n_blocks_x: int = 8
    n_blocks_y: int = 8
    block_m: float = 60.0
    street_m: float = 18.0
    avenue_m: float | None = 32.0               # every avenue_every-th street this wide
    avenue_every: int = 3
    closed_street_fraction: float = 0.0         # side-street segments built over (T-junctions)
    height_median_m: float = 30.0
    height_sigma: float = 0.5
    height_min_m: float = 12.0
    height_max_m: float = 200.0
    tall_fraction: float = 0.2
    lots_max: int = 3
    setback_max_m: float = 1.5
    empty_lot_fraction: float = 0.03
    city_rotation_deg: float = 25.0
    cell_m: float = 20.0
    # vehicle
    antenna_height_m: float = 1.8
    cruise_speed_mps: float = 11.0
    accel_mps2: float = 1.5
    decel_mps2: float = 2.5
    lateral_accel_mps2: float = 2.0
    turn_radius_m: float = 8.0
    lane_offset_m: float = 3.0
    stop_probability: float = 0.35
    stop_min_s: float = 5.0
    stop_max_s: float = 35.0
    p_straight: float = 0.6
    # odometry
    odo_speed_sigma_mps: float = 0.05
    odo_speed_scale_error: float = 0.005
    odo_yaw_rate_sigma_radps: float = 0.004
    odo_yaw_rate_bias_radps: float = 0.001
    # GNSS
    constellations: tuple = ("G", "C")
    elevation_mask_deg: float = 5.0
    klobuchar_alpha: tuple = (9.3132e-09, 1.4901e-08, -5.9605e-08, -1.1921e-07)
    klobuchar_beta: tuple = (8.8064e04, 4.9152e04, -1.3107e05, -3.2768e05)
    isb_m: tuple = (("G", 0.0), ("E", 1.5), ("C", -4.9))
    clock_bias0_m: float | None = None          # None: drawn in [-0.5, 0.5] ms
    clock_drift0_mps: float = 64.0
    clock_q_bias_m2ps: float = 0.05
    clock_q_drift_m2ps3: float = 0.02
    clock_jumps: bool = True                    # millisecond resets at |bias| > 0.5 ms
    # signal
    cn0_zenith_dbhz: float = 40.0
    cn0_el_slope_db: float = 18.0               # dB per decade of sin(elevation)
    cn0_sat_sigma_db: float = 1.5
    cn0_fading_sigma_db: float = 1.5
    cn0_fading_tau_s: float = 3.0
    cn0_noise_sigma_db: float = 1.0
    cn0_min_dbhz: float = 12.0                  # tracking threshold
    reflection_loss_mean_db: float = 6.0
    reflection_loss_sigma_db: float = 4.0
    reflection_loss_slope_db: float = 0.0       # extra loss per decade of (1 + extra path/10 m)
    nlos_fading_factor: float = 2.0
    diffraction_max_loss_db: float = 12.0
    thermal_floor_m: float = 1.2                # code noise floor + unmodelled residual
    thermal_k_m2: float = 2.5e3                 # sigma^2 = floor^2 + k * 10^(-cn0/10)
    multipath_cap_m: float = 20.0
    max_reflect_distance_m: float = 400.0
    doppler_sigma_hz: float = 0.05


_CITY_KEYS = ("n_blocks_x", "n_blocks_y", "block_m", "street_m", "height_median_m",
              "height_sigma", "height_min_m", "height_max_m", "tall_fraction", "lots_max",
              "setback_max_m", "empty_lot_fraction", "city_rotation_deg", "cell_m")

PRESETS: dict[str, dict] = {
    # deep urban, Hong Kong Tsim Sha Tsui-like: tall dense blocks, GPS + BeiDou
    "synthetic_dense": {},
    # Berlin-like suburb: mid-rise, gaps between buildings, wider streets
    "synthetic_suburban": dict(
        lat_deg=52.5096, lon_deg=13.3762, h_m=35.0, start_gps_s=_BERLIN_START_GPS_S,
        n_blocks_x=6, n_blocks_y=6, block_m=80.0, street_m=26.0, height_median_m=16.0,
        height_sigma=0.35, height_min_m=6.0, height_max_m=45.0,
        empty_lot_fraction=0.25, setback_max_m=4.0, city_rotation_deg=-12.0, cell_m=25.0,
        avenue_m=36.0, tall_fraction=0.03,
        cruise_speed_mps=13.0, constellations=("G", "E", "C"), clock_drift0_mps=-50.0,
        stop_probability=0.25),
    # open sky with a few low buildings
    "synthetic_open": dict(
        lat_deg=52.5096, lon_deg=13.3762, h_m=35.0, start_gps_s=_BERLIN_START_GPS_S,
        n_blocks_x=4, n_blocks_y=4, block_m=120.0, street_m=40.0, height_median_m=6.0,
        height_sigma=0.3, height_min_m=3.0, height_max_m=15.0, tall_fraction=0.0,
        empty_lot_fraction=0.6, setback_max_m=8.0, city_rotation_deg=5.0, cell_m=30.0,
        avenue_m=None,
        cruise_speed_mps=14.0, constellations=("G", "E", "C"), clock_drift0_mps=-50.0,
        stop_probability=0.15),
}

_FIELDS = {f.name: f for f in fields(SyntheticSettings)}


def _check(s: SyntheticSettings) -> None:
    def bad(name, why):
        raise ValueError(f"synthetic settings: field '{name}' = {getattr(s, name)!r}: {why}")
    if s.preset not in PRESETS:
        bad("preset", f"unknown (choose from {sorted(PRESETS)})")
    if not (s.duration_s > 0):
        bad("duration_s", "must be > 0")
    if not (0.1 <= s.rate_hz <= 50.0):
        bad("rate_hz", "must be in [0.1, 50] Hz")
    if not (-85.0 <= s.lat_deg <= 85.0):
        bad("lat_deg", "must be in [-85, 85]")
    if not s.constellations or not set(s.constellations) <= {"G", "E", "C"}:
        bad("constellations", "must be a non-empty subset of ('G', 'E', 'C')")
    for name in ("n_blocks_x", "n_blocks_y"):
        if int(getattr(s, name)) < 1:
            bad(name, "must be >= 1")
    for name in ("block_m", "street_m", "cell_m", "cruise_speed_mps", "accel_mps2",
                 "decel_mps2", "lateral_accel_mps2", "turn_radius_m", "height_median_m"):
        if not (getattr(s, name) > 0):
            bad(name, "must be > 0")
    if s.height_min_m > s.height_max_m:
        bad("height_min_m", "must not exceed height_max_m")
    if not (0 < s.lane_offset_m < s.street_m / 2):
        bad("lane_offset_m", "must be in (0, street_m / 2)")
    if 2 * s.turn_radius_m + 2 * s.lane_offset_m >= s.block_m + s.street_m:
        bad("turn_radius_m", "too large for the block pitch")
    for name in ("stop_probability", "p_straight", "empty_lot_fraction", "tall_fraction",
                 "closed_street_fraction"):
        if not (0.0 <= getattr(s, name) <= 1.0):
            bad(name, "must be in [0, 1]")
    if not (0.0 <= s.elevation_mask_deg < 90.0):
        bad("elevation_mask_deg", "must be in [0, 90)")


def settings_for(preset: str = "synthetic_dense", **overrides) -> SyntheticSettings:
    """Settings of a preset with overrides; ValueError names an unknown preset or field, or a
    field with a bad value."""
    if preset not in PRESETS:
        raise ValueError(f"synthetic settings: field 'preset' = {preset!r}: unknown "
                         f"(choose from {sorted(PRESETS)})")
    for k in overrides:
        if k not in _FIELDS or k == "preset":
            raise ValueError(f"synthetic settings: unknown field '{k}'")
    vals = {**PRESETS[preset], **overrides}
    for k in ("constellations",):
        if k in vals:
            vals[k] = tuple(vals[k])
    if "isb_m" in vals and isinstance(vals["isb_m"], dict):
        vals["isb_m"] = tuple(sorted(vals["isb_m"].items()))
    s = SyntheticSettings(preset=preset, **vals)
    _check(s)
    return s


@dataclass(frozen=True)
class SyntheticDrive:
    """Tables of one synthetic drive (OBSERVATIONS, GROUND_TRUTH, ODOMETRY schemas) and a
    report of how it was made (settings, counts, timings, the receiver clock truth)."""

    observations: pd.DataFrame
    ground_truth: pd.DataFrame
    odometry: pd.DataFrame
    report: dict = field(default_factory=dict)
    city: City | None = None
    receiver_clock: pd.DataFrame | None = None


def _rng(seed: int, tag: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), int(tag)])


# ---------------------------------------------------------------------------------------
# route and vehicle motion
# ---------------------------------------------------------------------------------------

def _walk_nodes(s: SyntheticSettings, city: City, n_edges: int, rng
                ) -> tuple[np.ndarray, np.ndarray]:
    """Random walk over street intersections (grid indices) on open street segments, no
    U-turns but at dead ends; interior streets only when the city has at least 3 blocks
    each way."""
    nx, ny = s.n_blocks_x + 1, s.n_blocks_y + 1
    lo_x, hi_x = (1, nx - 2) if nx >= 4 else (0, nx - 1)
    lo_y, hi_y = (1, ny - 2) if ny >= 4 else (0, ny - 1)
    dirs = np.array([(1, 0), (0, 1), (-1, 0), (0, -1)])
    i, j = (lo_x + hi_x) // 2, (lo_y + hi_y) // 2
    d = int(rng.integers(4))
    nodes = [(i, j)]
    dseq = []
    for _ in range(n_edges):
        opts, w = [], []
        for k, wk in ((d, s.p_straight), ((d + 1) % 4, (1 - s.p_straight) / 2),
                      ((d + 3) % 4, (1 - s.p_straight) / 2)):
            ni, nj = i + dirs[k][0], j + dirs[k][1]
            if lo_x <= ni <= hi_x and lo_y <= nj <= hi_y and city.edge_open((i, j), (ni, nj)):
                opts.append(k)
                w.append(wk + 1e-9)
        if not opts:                    # dead end: turn back (at the start: any open way)
            back = [k for k in range(4) if lo_x <= i + dirs[k][0] <= hi_x
                    and lo_y <= j + dirs[k][1] <= hi_y
                    and city.edge_open((i, j), (i + dirs[k][0], j + dirs[k][1]))]
            if not back:
                raise ValueError("synthetic settings: field 'closed_street_fraction' = "
                                 f"{s.closed_street_fraction}: the start has no open street")
            opts, w = ([(d + 2) % 4] if (d + 2) % 4 in back else back[:1]), [1.0]
        w = np.asarray(w) / np.sum(w)
        d = opts[int(rng.choice(len(opts), p=w))]
        i, j = i + dirs[d][0], j + dirs[d][1]
        nodes.append((i, j))
        dseq.append(d)
    return np.asarray(nodes), np.asarray(dseq)


def _path(s: SyntheticSettings, city: City, nodes, dseq, ds: float):
    """Dense path samples along the walk: x, y (m, city frame), heading (rad), curvature
    (1/m), speed limit (m/s), arc length (m) and the indices of the stop lines."""
    dvec = np.array([(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)])
    pts = np.stack([city.street_x_m[nodes[:, 0]], city.street_y_m[nodes[:, 1]]], axis=1)
    rng = _rng(s.seed, 11)
    off = s.lane_offset_m

    def right(d):
        return np.array([d[1], -d[0]])

    pieces = []        # (kind, start, heading, length, curvature, v_cruise, stop_at_end)
    cur = pts[0] + off * right(dvec[dseq[0]])
    v_edge = s.cruise_speed_mps * rng.uniform(0.6, 1.0, len(dseq))
    stops = rng.random(len(dseq)) < s.stop_probability
    for k in range(len(dseq)):
        d_in = dvec[dseq[k]]
        psi_in = np.arctan2(d_in[1], d_in[0])
        last = k == len(dseq) - 1
        if last or dseq[k + 1] == dseq[k]:
            end = pts[k + 1] + off * right(d_in)
            if last:
                pieces.append(("line", cur, psi_in, float(np.dot(end - cur, d_in)), 0.0,
                               v_edge[k], False))
                break
            # straight through: split at the stop line before the intersection
            stop_pt = end - (city.street_m / 2 + 2.0) * d_in
            pieces.append(("line", cur, psi_in, float(np.dot(stop_pt - cur, d_in)), 0.0,
                           v_edge[k], bool(stops[k])))
            cur = stop_pt
            continue
        d_out = dvec[dseq[k + 1]]
        if dseq[k + 1] == (dseq[k] + 2) % 4:
            # dead end: U-turn to the left on a half circle about the street centre line
            centre = pts[k + 1] - (city.street_m / 2 + 2.0) * d_in
            p1 = centre + off * right(d_in)
            pieces.append(("line", cur, psi_in, float(np.dot(p1 - cur, d_in)), 0.0, v_edge[k],
                           bool(stops[k])))
            v_turn = min(v_edge[k], np.sqrt(s.lateral_accel_mps2 * off))
            pieces.append(("arc", p1, psi_in, np.pi * off, 1.0 / off, v_turn, False))
            cur = centre + off * right(d_out)
            continue
        left = (d_in[0] * d_out[1] - d_in[1] * d_out[0]) > 0
        corner = pts[k + 1] + off * right(d_in) + off * right(d_out)
        r = s.turn_radius_m + (2 * off if left else 0.0)
        p1 = corner - r * d_in
        stop_len = max(city.street_m / 2 + 2.0 - r + off, 0.0)
        stop_pt = p1 - stop_len * d_in
        pieces.append(("line", cur, psi_in, float(np.dot(stop_pt - cur, d_in)), 0.0,
                       v_edge[k], bool(stops[k])))
        if stop_len > 0:
            pieces.append(("line", stop_pt, psi_in, stop_len, 0.0, v_edge[k], False))
        kappa = (1.0 if left else -1.0) / r
        v_turn = min(v_edge[k], np.sqrt(s.lateral_accel_mps2 * r))
        pieces.append(("arc", p1, psi_in, r * np.pi / 2, kappa, v_turn, False))
        cur = corner + r * d_out
    xs, ys, hs, ks, vs, stop_idx = [], [], [], [], [], []
    n_done = 0
    for kind, start, psi0, length, kappa, vcr, stop in pieces:
        m = max(int(np.ceil(max(length, 0.0) / ds)), 1)
        u = np.arange(m) * (max(length, 0.0) / m)
        if kind == "line":
            x = start[0] + u * np.cos(psi0)
            y = start[1] + u * np.sin(psi0)
            h = np.full(m, psi0)
        else:
            h = psi0 + kappa * u
            x = start[0] + (np.sin(h) - np.sin(psi0)) / kappa
            y = start[1] - (np.cos(h) - np.cos(psi0)) / kappa
        xs.append(x)
        ys.append(y)
        hs.append(h)
        ks.append(np.full(m, kappa))
        vs.append(np.full(m, vcr))
        n_done += m
        if stop:
            stop_idx.append(n_done)       # first sample of the next piece: the stop line
    x, y = np.concatenate(xs), np.concatenate(ys)
    head = np.unwrap(np.concatenate(hs))
    kap, vlim = np.concatenate(ks), np.concatenate(vs)
    seg = np.hypot(np.diff(x), np.diff(y))
    sarc = np.concatenate([[0.0], np.cumsum(seg)])
    stop_idx = np.asarray([i for i in stop_idx if i < len(x)], dtype=int)
    return x, y, head, kap, vlim, sarc, stop_idx


def _speed_profile(vlim, sarc, stop_idx, s: SyntheticSettings):
    """Speed (m/s) at path samples under speed limits, stops and accel/decel limits.

    In squared speed w the forward pass w[i] = min(L[i], w[i-1] + 2 a ds) is a running
    minimum: w[i] = 2 a S[i] + min_{j<=i} (L[j] - 2 a S[j]); the backward pass likewise."""
    lim = vlim.astype(np.float64).copy()
    lim[0] = 0.0
    lim[stop_idx] = 0.0
    w = lim ** 2
    fa, fd = 2.0 * s.accel_mps2, 2.0 * s.decel_mps2
    w = np.minimum(w, fa * sarc + np.minimum.accumulate(w - fa * sarc))
    rs = sarc[-1] - sarc[::-1]
    w = np.minimum(w, (fd * rs + np.minimum.accumulate(w[::-1] - fd * rs))[::-1])
    return np.sqrt(np.maximum(w, 0.0))


def _motion(s: SyntheticSettings, city: City):
    """Vehicle state at the epochs: city-frame position (T,3), velocity (T,3), heading (T,),
    speed (T,), yaw rate (T,), route length (m), number of stops."""
    n_ep = int(round(s.duration_s * s.rate_hz))
    t = np.arange(n_ep) / s.rate_hz
    pitch = s.block_m + max(s.street_m, s.avenue_m or 0.0)
    n_edges = int(np.ceil(s.duration_s * s.cruise_speed_mps / pitch)) + 4
    for _ in range(12):
        nodes, dseq = _walk_nodes(s, city, n_edges, _rng(s.seed, 10))
        x, y, head, kap, vlim, sarc, stop_idx = _path(s, city, nodes, dseq, ds=0.2)
        v = _speed_profile(vlim, sarc, stop_idx, s)
        dt = 2.0 * np.diff(sarc) / np.maximum(v[:-1] + v[1:], 1e-3)
        t_arr = np.concatenate([[0.0], np.cumsum(dt)])
        dwell = np.zeros(len(x))
        dwell[stop_idx] = _rng(s.seed, 12).uniform(s.stop_min_s, s.stop_max_s, len(stop_idx))
        t_arr = t_arr + np.concatenate([[0.0], np.cumsum(dwell)[:-1]])
        t_dep = t_arr + dwell
        if t_dep[-1] >= t[-1] + 1.0:
            break
        n_edges *= 2
    else:
        raise ValueError("synthetic settings: field 'duration_s' too long for the route walk")
    # constant acceleration between path samples (dwell intervals have v = 0 at both ends)
    tk = np.stack([t_arr, t_dep], axis=1).ravel()
    sk = np.repeat(sarc, 2)
    vk = np.repeat(v, 2)
    k = np.clip(np.searchsorted(tk, t, side="right") - 1, 0, len(tk) - 2)
    span = tk[k + 1] - tk[k]
    acc = np.where(span > 0, (vk[k + 1] - vk[k]) / np.where(span > 0, span, 1.0), 0.0)
    tau = t - tk[k]
    s_t = sk[k] + vk[k] * tau + 0.5 * acc * tau ** 2
    v_t = vk[k] + acc * tau
    px, py = np.interp(s_t, sarc, x), np.interp(s_t, sarc, y)
    psi = np.interp(s_t, sarc, head)
    yaw_rate = np.interp(s_t, sarc, kap) * v_t
    pos = np.stack([px, py, np.full(n_ep, s.antenna_height_m)], axis=1)
    vel = np.stack([v_t * np.cos(psi), v_t * np.sin(psi), np.zeros(n_ep)], axis=1)
    n_stops = int((dwell[:np.searchsorted(t_dep, t[-1])] > 0).sum())
    return t, pos, vel, psi, v_t, yaw_rate, float(s_t[-1]), n_stops


# ---------------------------------------------------------------------------------------
# receiver clock
# ---------------------------------------------------------------------------------------

def _receiver_clock(s: SyntheticSettings, n_ep: int):
    """Bias (m) and drift (m/s) at the epochs: integrated random-walk drift plus white
    frequency noise; with ``clock_jumps`` the bias is reset by 1 ms whenever it passes 0.5 ms."""
    rng = _rng(s.seed, 20)
    dt = 1.0 / s.rate_hz
    b0 = rng.uniform(-0.5, 0.5) * _MS_M if s.clock_bias0_m is None else float(s.clock_bias0_m)
    wd = rng.normal(0.0, np.sqrt(s.clock_q_drift_m2ps3 * dt), n_ep)
    wb = rng.normal(0.0, np.sqrt(s.clock_q_bias_m2ps * dt), n_ep)
    wd[0] = wb[0] = 0.0
    drift = s.clock_drift0_mps + np.cumsum(wd)
    bias = b0 + np.concatenate([[0.0], np.cumsum(drift[:-1] * dt + wb[1:])])
    jumps = np.zeros(n_ep)
    if s.clock_jumps:
        jumps = -np.floor((bias + 0.5 * _MS_M) / _MS_M) * _MS_M
    return bias + jumps, drift, int(np.count_nonzero(np.diff(jumps)))


# ---------------------------------------------------------------------------------------
# the drive
# ---------------------------------------------------------------------------------------

def _ar1(rng, n_t: int, n_s: int, sigma: float, tau_s: float, dt: float) -> np.ndarray:
    """(n_t, n_s) stationary AR(1) series along time with std ``sigma`` and time constant tau."""
    phi = float(np.exp(-dt / max(tau_s, 1e-9)))
    w = rng.standard_normal((n_t, n_s)) * sigma * np.sqrt(1.0 - phi * phi)
    w[0] = rng.standard_normal(n_s) * sigma
    return lfilter([1.0], [1.0, -phi], w, axis=0)


def generate_drive(settings: SyntheticSettings | None = None, chunk_rays: int = 200_000
                   ) -> SyntheticDrive:
    """Generate one drive: observations (with ``true_nlos`` and ``true_pr_error_m``), ground
    truth (ECEF position and velocity), odometry; ``report`` holds counts and timings."""
    s = settings or settings_for()
    _check(s)
    t_start = _time.perf_counter()
    city = build_city(s.n_blocks_x, s.n_blocks_y, s.block_m, s.street_m, s.height_median_m,
                      s.height_sigma, s.height_min_m, s.height_max_m, lots_max=s.lots_max,
                      setback_max_m=s.setback_max_m, empty_lot_fraction=s.empty_lot_fraction,
                      tall_fraction=s.tall_fraction, rotation_deg=s.city_rotation_deg,
                      cell_m=s.cell_m, avenue_m=s.avenue_m, avenue_every=s.avenue_every,
                      closed_street_fraction=s.closed_street_fraction, seed=s.seed)
    t_rel, pos_c, vel_c, psi, speed, yaw_rate, route_m, n_stops = _motion(s, city)
    n_ep = len(t_rel)
    t_gps = s.start_gps_s + t_rel

    # city frame -> ENU -> ECEF (tangent plane at the reference point)
    lat0, lon0 = np.radians(s.lat_deg), np.radians(s.lon_deg)
    ref = geodetic_to_ecef(lat0, lon0, s.h_m)[0]
    r_e2n = enu_rotation(lat0, lon0)                 # ECEF -> ENU
    r_n2c = city.enu_to_city()                       # ENU -> city
    r_e2c = r_n2c @ r_e2n
    rx = ref + pos_c @ r_e2c                         # (T,3): rows are r_e2c^T @ p
    vrx = vel_c @ r_e2c

    const = build_constellations(s.constellations, seed=s.seed, clock_ref_gps_s=s.start_gps_s)
    n_sv = const.n_sats
    # coarse visibility at t - 72 ms against the local up direction
    p0, _ = sv_position_ecef(const, (t_gps - 0.072)[:, None])
    up = r_e2n[2]
    los0 = p0 - rx[:, None, :]
    sin_el0 = (los0 @ up) / np.linalg.norm(los0, axis=2)
    ti, si = np.nonzero(sin_el0 > np.sin(np.radians(s.elevation_mask_deg - 1.0)))

    # transmit time by iteration on the travel time (range + Sagnac) / c
    rxi = rx[ti]
    tau = np.full(len(ti), 0.072)
    for _ in range(3):
        psv, ecc = sv_position_ecef(const, t_gps[ti] - tau, si)
        tau = (np.linalg.norm(psv - rxi, axis=1) + sagnac_m(rxi, psv)) / C_MPS
    t_tx = t_gps[ti] - tau
    psv, ecc = sv_position_ecef(const, t_tx, si)
    el, az = elevation_azimuth(rxi, psv)
    keep = el > s.elevation_mask_deg
    ti, si, rxi, psv, ecc, t_tx, el, az = (a[keep] for a in (ti, si, rxi, psv, ecc, t_tx, el, az))
    n_cand = len(ti)

    # ray tests in the city frame
    d_ecef = psv - rxi
    rng_geo = np.linalg.norm(d_ecef, axis=1)
    u_ecef = d_ecef / rng_geo[:, None]
    u_city = u_ecef @ r_e2c.T
    o_city = pos_c[ti]
    blocked = np.zeros(n_cand, dtype=bool)
    edge_v = np.full(n_cand, -np.inf)
    refl_ok = np.zeros(n_cand, dtype=bool)
    refl_extra = np.full(n_cand, np.inf)
    refl_bld = np.full(n_cand, -1, dtype=np.int64)
    arr_dir = u_city.copy()
    for a in range(0, n_cand, chunk_rays):
        sl = slice(a, a + chunk_rays)
        tr = trace(city, o_city[sl], u_city[sl])
        blocked[sl], edge_v[sl] = tr.blocked, tr.edge_v
        rf = reflect(city, o_city[sl], u_city[sl], max_reflect_s_m=s.max_reflect_distance_m)
        refl_ok[sl], refl_extra[sl], refl_bld[sl], arr_dir[sl] = (rf.valid, rf.extra_m,
                                                                 rf.building, rf.arrival_dir)

    # C/N0: elevation pattern + per-satellite offset + slow fading + white noise
    dt = 1.0 / s.rate_hz
    r_cn0 = _rng(s.seed, 30)
    sat_off = r_cn0.normal(0.0, s.cn0_sat_sigma_db, n_sv)
    fading = _ar1(r_cn0, n_ep, n_sv, s.cn0_fading_sigma_db, s.cn0_fading_tau_s, dt)[ti, si]
    white = r_cn0.normal(0.0, s.cn0_noise_sigma_db, n_cand)
    sin_el = np.sin(np.radians(el))
    cn0_direct = (s.cn0_zenith_dbhz + s.cn0_el_slope_db * np.log10(sin_el) + sat_off[si])
    bld_loss = np.maximum(r_cn0.normal(s.reflection_loss_mean_db, s.reflection_loss_sigma_db,
                                       max(city.n_buildings, 1)), 2.0)
    # far reflectors (long extra paths) return weaker, more diffuse echoes
    refl_loss = np.where(refl_ok, bld_loss[np.maximum(refl_bld, 0)] + s.reflection_loss_slope_db
                         * np.log10(1.0 + np.where(refl_ok, refl_extra, 0.0) / 10.0), np.inf)
    diff_loss = knife_edge_loss_db(edge_v)
    cn0_los = cn0_direct - diff_loss                        # LOS grazing a roof edge
    cn0_refl = cn0_direct - refl_loss
    cn0_diff = np.where(diff_loss <= s.diffraction_max_loss_db, cn0_direct - diff_loss, -np.inf)
    use_refl = blocked & (cn0_refl >= cn0_diff)
    use_diff = blocked & ~use_refl & np.isfinite(cn0_diff)
    cn0 = np.where(blocked, np.where(use_refl, cn0_refl, cn0_diff), cn0_los)
    fade_scale = np.where(blocked, s.nlos_fading_factor, 1.0)
    cn0 = cn0 + fading * fade_scale + white
    present = np.isfinite(cn0) & (cn0 >= s.cn0_min_dbhz)

    # errors the preprocessing does not model
    r_err = _rng(s.seed, 40)
    sigma_th = np.sqrt(s.thermal_floor_m ** 2 + s.thermal_k_m2 * 10.0 ** (-np.where(
        np.isfinite(cn0), cn0, 0.0) / 10.0))
    thermal = r_err.standard_normal(n_cand) * sigma_th
    phase0 = r_err.uniform(0.0, 2 * np.pi, n_sv)[si]
    lam = C_MPS / np.array([_FREQ_HZ[g] for g in const.gnss])[si]
    with np.errstate(invalid="ignore"):
        # code multipath of a direct + one reflected ray: relative amplitude a (capped: the
        # out-of-phase a/(1 - a) blow-up is bounded by the correlator in real receivers),
        # error ~ a cos(phase) times the delay, saturating at multipath_cap_m
        amp = np.where(refl_ok, np.minimum(10.0 ** (-refl_loss / 20.0), 0.6), 0.0)
        ph = np.cos(2 * np.pi * np.where(refl_ok, refl_extra, 0.0) / lam + phase0)
        mp = amp * ph * np.minimum(np.where(refl_ok, refl_extra, 0.0), s.multipath_cap_m)
    extra_diff = np.maximum(edge_v, 0.0) ** 2 * lam / 4.0
    err = np.where(blocked, np.where(use_refl, refl_extra, extra_diff), mp) + thermal
    err = np.where(present, err, 0.0)

    # keep what the receiver tracks
    (ti, si, rxi, psv, ecc, t_tx, el, az, cn0, err, blocked, use_refl, use_diff, sigma_th,
     u_city, arr_dir, refl_ok, lam) = (a[present] for a in (
        ti, si, rxi, psv, ecc, t_tx, el, az, cn0, err, blocked, use_refl, use_diff, sigma_th,
        u_city, arr_dir, refl_ok, lam))
    n_obs = len(ti)
    gnss = const.gnss[si]

    bias, drift, n_jumps = _receiver_clock(s, n_ep)
    isb = dict(s.isb_m)
    isb_obs = np.array([isb.get(g, 0.0) for g in const.gnss])[si]
    clk_sv = sv_clock_m(const, t_tx, ecc, si)
    lat_r, lon_r, h_r = ecef_to_geodetic(rx)
    el_r, az_r = np.radians(el), np.radians(az)
    freq = np.array([_FREQ_HZ[g] for g in const.gnss])[si]
    tow = np.mod(t_gps[ti], SECONDS_PER_WEEK)
    iono = np.empty(n_obs)
    for f in np.unique(freq):
        m = freq == f
        iono[m] = klobuchar_iono_m(s.klobuchar_alpha, s.klobuchar_beta, lat_r[ti][m],
                                   lon_r[ti][m], el_r[m], az_r[m], tow[m], freq_hz=float(f))
    tropo = saastamoinen_tropo_m(lat_r[ti], h_r[ti], el_r)
    geo = np.linalg.norm(psv - rxi, axis=1) + sagnac_m(rxi, psv)
    model = geo + bias[ti] + isb_obs - clk_sv + iono + tropo
    pr = model + err
    true_err = pr - model

    # Doppler: satellite velocity (ECEF) by central difference; the receiver term uses the
    # direction the signal arrives from (mirrored for a reflection)
    p_a, _ = sv_position_ecef(const, t_tx + 0.01, si)
    p_b, _ = sv_position_ecef(const, t_tx - 0.01, si)
    vsv = (p_a - p_b) / 0.02
    u_e = (psv - rxi) / np.linalg.norm(psv - rxi, axis=1)[:, None]
    u_arr_e = np.where((blocked & use_refl)[:, None], arr_dir @ r_e2c, u_e)
    dclk_sv = C_MPS * (const.clock_a1[si]
                       + 2 * const.clock_a2_per_s[si] * (t_tx - const.clock_ref_gps_s))
    rate = np.sum(vsv * u_e, axis=1) - np.sum(vrx[ti] * u_arr_e, axis=1) + drift[ti] - dclk_sv
    dop = -rate / lam + _rng(s.seed, 50).normal(0.0, s.doppler_sigma_hz, n_obs)

    obs = pd.DataFrame({
        "time_gps_s": t_gps[ti], "sv_id": const.sv_id[si], "gnss": gnss,
        "pseudorange_m": pr, "cn0_dbhz": cn0, "doppler_hz": dop, "pr_var_m2": sigma_th ** 2,
        "x_sv_m": psv[:, 0], "y_sv_m": psv[:, 1], "z_sv_m": psv[:, 2],
        "clock_sv_m": clk_sv, "iono_m": iono, "tropo_m": tropo, "el_deg": el, "az_deg": az,
        "nlos": np.full(n_obs, -1, dtype=np.int8), "true_nlos": blocked,
        "true_pr_error_m": true_err,
    })
    obs = OBSERVATIONS.validate(obs, where="synthetic drive")

    gt = GROUND_TRUTH.validate(pd.DataFrame({
        "time_gps_s": t_gps, "x_m": rx[:, 0], "y_m": rx[:, 1], "z_m": rx[:, 2],
        "vx_mps": vrx[:, 0], "vy_mps": vrx[:, 1], "vz_mps": vrx[:, 2]}), where="synthetic drive")

    r_odo = _rng(s.seed, 60)
    scale = 1.0 + r_odo.normal(0.0, s.odo_speed_scale_error)
    gyro_bias = r_odo.normal(0.0, s.odo_yaw_rate_bias_radps)
    odo = ODOMETRY.validate(pd.DataFrame({
        "time_gps_s": t_gps,
        "v_fwd_mps": speed * scale + r_odo.normal(0.0, s.odo_speed_sigma_mps, n_ep),
        "yaw_rate_radps": (yaw_rate + gyro_bias
                           + r_odo.normal(0.0, s.odo_yaw_rate_sigma_radps, n_ep)),
        "var_v_fwd_m2ps2": np.full(n_ep, s.odo_speed_sigma_mps ** 2),
        "var_yaw_rate_rad2ps2": np.full(n_ep, s.odo_yaw_rate_sigma_radps ** 2)}),
        where="synthetic drive")

    clock = pd.DataFrame({"time_gps_s": t_gps, "clock_bias_m": bias, "clock_drift_mps": drift})
    gen_s = _time.perf_counter() - t_start
    report = {
        "preset": s.preset, "seed": s.seed, "duration_s": s.duration_s, "rate_hz": s.rate_hz,
        "n_epochs": n_ep, "n_observations": n_obs, "n_candidates_above_mask": n_cand,
        "n_los": int((~blocked).sum()), "n_nlos_reflected": int((blocked & use_refl).sum()),
        "n_nlos_diffracted": int((blocked & ~use_refl).sum()),
        "n_los_with_multipath": int((~blocked & refl_ok).sum()),
        "n_dropped": int(n_cand - n_obs),
        "nlos_fraction": float(blocked.mean()) if n_obs else float("nan"),
        "n_buildings": city.n_buildings, "route_m": route_m, "n_stops": n_stops,
        "clock_jumps": n_jumps, "isb_m": dict(s.isb_m),
        "klobuchar_alpha": list(s.klobuchar_alpha), "klobuchar_beta": list(s.klobuchar_beta),
        "constellations": list(s.constellations), "start_gps_s": s.start_gps_s,
        "generation_s": gen_s,
        "sat_epochs_per_s": n_cand / gen_s if gen_s > 0 else float("nan"),
    }
    return SyntheticDrive(obs, gt, odo, report, city, clock)


# ---------------------------------------------------------------------------------------
# statistics (for comparing with real drives)
# ---------------------------------------------------------------------------------------

def drive_statistics(observations: pd.DataFrame, error_col: str = "true_pr_error_m",
                     nlos_col: str = "true_nlos") -> dict:
    """Summary of an observations table: satellites per epoch, NLOS fraction, C/N0
    (median, p10, p90; all, LOS, NLOS), |error| percentiles, fractions beyond 10/30/50 m and
    mean |error| per 5 dB-Hz C/N0 bin. Columns missing from the table give NaN entries."""
    o = observations
    out: dict = {"n_observations": int(len(o)), "n_epochs": int(o["time_gps_s"].nunique())}
    per = o.groupby("time_gps_s").size()
    out["sats_per_epoch_mean"] = float(per.mean()) if len(per) else float("nan")
    out["sats_per_epoch_median"] = float(per.median()) if len(per) else float("nan")
    for g, grp in o.groupby("gnss"):
        out[f"sats_per_epoch_{g}"] = float(len(grp) / max(out["n_epochs"], 1))

    def q(x):
        x = np.asarray(x, dtype=float)
        x = x[np.isfinite(x)]
        if not len(x):
            return {"median": float("nan"), "p10": float("nan"), "p90": float("nan")}
        p = np.percentile(x, [50, 10, 90])
        return {"median": float(p[0]), "p10": float(p[1]), "p90": float(p[2])}

    out["cn0_all"] = q(o["cn0_dbhz"])
    if nlos_col in o:
        nl = o[nlos_col].to_numpy().astype(bool)
        out["nlos_fraction"] = float(nl.mean()) if len(nl) else float("nan")
        out["cn0_los"] = q(o["cn0_dbhz"][~nl])
        out["cn0_nlos"] = q(o["cn0_dbhz"][nl])
    else:
        out["nlos_fraction"] = float("nan")
    if error_col in o:
        e = np.abs(o[error_col].to_numpy(dtype=float))
        e = e[np.isfinite(e)]
        if len(e):
            p = np.percentile(e, [50, 90, 95, 99])
            out["abs_error_m"] = {"p50": float(p[0]), "p90": float(p[1]), "p95": float(p[2]),
                                  "p99": float(p[3]), "mean": float(e.mean())}
            for thr in (10, 30, 50):
                out[f"frac_abs_error_gt_{thr}m"] = float((e > thr).mean())
        cn = o["cn0_dbhz"].to_numpy(dtype=float)
        ae = np.abs(o[error_col].to_numpy(dtype=float))
        bins = {}
        for lo in range(10, 50, 5):
            m = (cn >= lo) & (cn < lo + 5)
            if m.any():
                bins[f"{lo}-{lo + 5}"] = {"mean_abs_error_m": float(np.nanmean(ae[m])),
                                          "n": int(m.sum())}
        out["abs_error_by_cn0"] = bins
    return out


# ---------------------------------------------------------------------------------------
# RINEX export (the writer lives beside the readers: features/readers/rinex_write.py)
# ---------------------------------------------------------------------------------------

def _broadcast_records(drive: SyntheticDrive) -> dict[str, list]:
    """Navigation records reproducing the drive's orbits and satellite clocks exactly: one per
    satellite every 2 h over the drive (toe on even GPS hours)."""
    rep = drive.report
    const = build_constellations(tuple(rep["constellations"]), seed=rep["seed"],
                                 clock_ref_gps_s=rep["start_gps_s"])
    t0 = drive.observations["time_gps_s"].min() if len(drive.observations) else rep["start_gps_s"]
    t1 = drive.observations["time_gps_s"].max() if len(drive.observations) else t0
    out: dict[str, list] = {k: [] for k in NAV_FIELDS}
    for toe in np.arange(np.floor(t0 / 7200.0) * 7200.0, t1 + 7200.0, 7200.0):
        el = broadcast_elements(const, float(toe))
        for k, sv in enumerate(const.sv_id):
            out["sv_id"].append(sv)
            out["iod"].append(int(toe // 7200.0) % 256)
            for f in NAV_FIELDS[2:]:
                out[f].append(el[f][k])
    return out


def export_rinex(drive: SyntheticDrive, obs_path, nav_path=None, marker: str = "SYNTHETIC",
                 receiver_time_tags: bool = False) -> None:
    """Write the drive's observations as a RINEX 3.03 mixed observation file (code, Doppler,
    C/N0: C1C/D1C/S1C for GPS and Galileo, C2I/D2I/S2I for BeiDou; no carrier phase) and,
    with ``nav_path``, a RINEX 3.03 navigation file whose broadcast ephemerides reproduce the
    synthetic orbits and satellite clocks exactly (no harmonic terms needed: the orbits are
    Keplerian). Epochs are the true GPS reception times; with ``receiver_time_tags`` they
    are the receiver's clock readings (true time + bias/c), as a real receiver writes them,
    so that t_rx - pseudorange/c + dt_sv is the exact transmit time."""
    if nav_path is not None:
        write_rinex_nav(nav_path, _broadcast_records(drive), drive.report["klobuchar_alpha"],
                        drive.report["klobuchar_beta"])
    o = drive.observations
    tags = None
    if receiver_time_tags and drive.receiver_clock is not None:
        t = o["time_gps_s"].to_numpy()
        t_ep = t[np.concatenate([[0], np.nonzero(np.diff(t))[0] + 1])]
        clk = drive.receiver_clock.set_index("time_gps_s")["clock_bias_m"]
        tags = t_ep + clk.reindex(t_ep).to_numpy() / C_MPS
    write_rinex_obs(obs_path, o, drive.ground_truth[["x_m", "y_m", "z_m"]].iloc[0].to_numpy(),
                    marker, tags)
