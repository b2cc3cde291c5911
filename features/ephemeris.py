"""Broadcast-ephemeris satellite states (IS-GPS-200 / BDS-SIS-ICD / Galileo OS-SIS-ICD /
ICD GLONASS).

Positions are ECEF in the frame of the transmit instant (no Earth rotation during flight:
the pseudorange model adds the Sagnac term). Keplerian clock offsets include the
relativistic term and subtract the single-frequency group delay (``NavData.tgd_s``); GLONASS
states come from integrating the broadcast state vector (``features.glonass``), whose clock
already holds the relativistic term.
"""

from __future__ import annotations

import numpy as np

from .columns import str_array
from .constants import (F_REL_BDS, F_REL_GAL, F_REL_GPS, GM_BDS, GM_GAL, GM_GPS,
                        OMEGA_E_BDS_RADPS, OMEGA_E_RADPS)
from typing import TYPE_CHECKING

from .glonass import glonass_clock_s, integrate_glonass

if TYPE_CHECKING:      # the navigation reader screens its records with this module
    from .readers.rinex_nav import NavData

BDS_GEO_PRNS = frozenset([1, 2, 3, 4, 5, 59, 60, 61, 62, 63])
# GLONASS sends a state every 30 min for +-15 min around t_b; an hour away the integration
# is off by tens of metres, so a missing record may be bridged for 30 min at most
MAX_AGE_S = {"G": 4 * 3600.0, "J": 4 * 3600.0, "C": 4 * 3600.0, "E": 4 * 3600.0,
             "R": 1800.0}


def _per_satellite(sv_ids, test) -> np.ndarray:
    """``test(str(sv))`` for each satellite id, evaluated once per distinct id."""
    uniques, codes = np.unique(str_array(sv_ids), return_inverse=True)
    if not len(uniques):
        return np.zeros(len(codes), dtype=bool)
    return np.array([test(str(s)) for s in uniques], dtype=bool)[codes]


def is_bds_geo(sv_ids) -> np.ndarray:
    """True for BeiDou GEO satellites by PRN (C01-C05, C59-C63)."""
    return _per_satellite(sv_ids, lambda c: c[0] == "C" and int(c[1:]) in BDS_GEO_PRNS)


def _is_glonass(sv_ids: np.ndarray) -> np.ndarray:
    return _per_satellite(sv_ids, lambda s: s.startswith("R"))


def select_ephemeris(eph: NavData, sv_ids, t_gps_s, max_age_s: dict | None = None) -> np.ndarray:
    """Row index into ``eph.kepler_records`` (``eph.glonass_records`` for GLONASS satellites)
    of the healthy record with toe nearest ``t_gps_s`` per query; -1 where the satellite has
    none within ``max_age_s[gnss]`` (defaults in ``MAX_AGE_S``)."""
    sv_ids = str_array(sv_ids)
    t = np.asarray(t_gps_s, dtype=np.float64)
    out = np.full(len(sv_ids), -1, dtype=np.int64)
    is_r = _is_glonass(sv_ids)
    for tab, sel in ((eph.kepler_records, ~is_r), (eph.glonass_records, is_r)):
        if sel.any():
            out[sel] = _select_rows(tab, sv_ids[sel], t[sel], max_age_s)
    return out


def _select_rows(tab, sv_ids: np.ndarray, t: np.ndarray, max_age_s: dict | None) -> np.ndarray:
    ages = MAX_AGE_S if max_age_s is None else {**MAX_AGE_S, **max_age_s}
    out = np.full(len(sv_ids), -1, dtype=np.int64)
    if len(tab) == 0 or len(sv_ids) == 0:
        return out
    healthy = tab["healthy"]
    toe = tab["toe_gps_s"]
    tab_sv = tab["sv_id"]
    groups = {s: np.flatnonzero((tab_sv == s) & healthy) for s in np.unique(tab_sv)}
    q_codes, q_inv = np.unique(str_array(sv_ids), return_inverse=True)
    by_sv = np.argsort(q_inv, kind="stable")
    bounds = np.searchsorted(q_inv[by_sv], np.arange(len(q_codes) + 1))
    for k, s in enumerate(q_codes):
        rows = groups.get(s)
        if rows is None or len(rows) == 0:
            continue
        q = by_sv[bounds[k]:bounds[k + 1]]          # the queries of satellite s, in order
        d = np.abs(t[q, None] - toe[None, rows])
        j = np.argmin(d, axis=1)
        ok = d[np.arange(len(q)), j] <= ages.get(s[0], 4 * 3600.0)
        out[q[ok]] = rows[j[ok]]
    return out


def _kepler_states(p: dict, tk: np.ndarray, gnss: np.ndarray, geo: np.ndarray):
    """ECEF positions (N,3) and eccentric anomaly at ``tk`` s from toe for parameter arrays p."""
    gm = np.where(gnss == "C", GM_BDS, np.where(gnss == "E", GM_GAL, GM_GPS))
    we = np.where(gnss == "C", OMEGA_E_BDS_RADPS, OMEGA_E_RADPS)
    a = p["sqrt_a"] ** 2
    n = np.sqrt(gm / a ** 3) + p["delta_n"]
    mk = p["m0"] + n * tk
    e = p["e"]
    ek = mk.copy()
    for _ in range(30):
        d = (ek - e * np.sin(ek) - mk) / (1.0 - e * np.cos(ek))
        ek -= d
        if np.max(np.abs(d)) < 1e-14:
            break
    vk = np.arctan2(np.sqrt(1.0 - e * e) * np.sin(ek), np.cos(ek) - e)
    phi = vk + p["omega"]
    s2, c2 = np.sin(2 * phi), np.cos(2 * phi)
    uk = phi + p["cus"] * s2 + p["cuc"] * c2
    rk = a * (1.0 - e * np.cos(ek)) + p["crs"] * s2 + p["crc"] * c2
    ik = p["i0"] + p["idot"] * tk + p["cis"] * s2 + p["cic"] * c2
    xp, yp = rk * np.cos(uk), rk * np.sin(uk)
    toe_sow = p["toe_sow"]
    # MEO/IGSO: longitude of the node in ECEF; GEO: node in the inertial-like frame, then
    # rotate by -5 deg about x and by the Earth rotation since toe (BDS-SIS-ICD 5.2.4.12)
    om = np.where(geo, p["omega0"] + p["omega_dot"] * tk - we * toe_sow,
                  p["omega0"] + (p["omega_dot"] - we) * tk - we * toe_sow)
    co, so, ci, si = np.cos(om), np.sin(om), np.cos(ik), np.sin(ik)
    x = xp * co - yp * ci * so
    y = xp * so + yp * ci * co
    z = yp * si
    if geo.any():
        g = geo
        c5, s5 = np.cos(np.radians(-5.0)), np.sin(np.radians(-5.0))
        xg, yg, zg = x[g], y[g] * c5 + z[g] * s5, -y[g] * s5 + z[g] * c5
        ang = we[g] * tk[g]
        ca, sa = np.cos(ang), np.sin(ang)
        x[g], y[g], z[g] = ca * xg + sa * yg, -sa * xg + ca * yg, zg
    return np.stack([x, y, z], axis=1), ek


_GLONASS_STATE = ("x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps")
_GLONASS_ACC = ("ax_mps2", "ay_mps2", "az_mps2")
_PARAMS = ("sqrt_a", "delta_n", "m0", "e", "omega", "cus", "cuc", "crs", "crc", "i0", "idot",
           "cis", "cic", "omega0", "omega_dot", "toe_sow", "toe_gps_s", "toc_gps_s", "af0", "af1",
           "af2", "tgd_s")


def _agree_with_a_neighbour(sv: np.ndarray, toe: np.ndarray, window_s: float,
                            tolerance_m: float, position_at) -> np.ndarray:
    """Records kept by the neighbour check: ``position_at(i, t)`` gives record i's position
    at times t; record k passes when, at the reference time of some other record of its
    satellite within ``window_s``, it lies within ``tolerance_m`` of that record's own
    position, or when it has no such neighbour."""
    i, j = np.nonzero((sv[:, None] == sv[None, :]) & (np.abs(toe[:, None] - toe[None, :])
                                                      <= window_s) & ~np.eye(len(sv), dtype=bool))
    if not len(i):
        return np.ones(len(sv), dtype=bool)
    agree = np.linalg.norm(position_at(i, toe[j]) - position_at(j, toe[j]), axis=1) <= tolerance_m
    checked = np.bincount(i, minlength=len(sv)) > 0
    agreed = np.bincount(i, weights=agree, minlength=len(sv)) > 0
    return ~checked | agreed


def consistent_kepler_records(table, window_s: float = 4 * 3600.0,
                              tolerance_m: float = 1000.0) -> np.ndarray:
    """Which Keplerian records (rows of ``NavData.kepler_records``) fit their satellite's orbit as its
    neighbouring records give it (see :func:`_agree_with_a_neighbour`). Merged broadcast
    files carry strays: on 2016-06-06 a record labelled G14 with sqrt(A) = 6493 m^1/2 (a
    QZSS orbit), healthy; good neighbours agree to metres."""
    sv = np.asarray(table["sv_id"])
    p = {k: np.asarray(table[k], dtype=np.float64) for k in _PARAMS}
    gnss = np.asarray(table["gnss"])
    geo = is_bds_geo(sv)

    def position_at(rows, t):
        return _kepler_states({k: v[rows] for k, v in p.items()}, t - p["toe_gps_s"][rows],
                              gnss[rows], geo[rows])[0]

    return _agree_with_a_neighbour(sv, p["toe_gps_s"], window_s, tolerance_m, position_at)


def consistent_glonass_records(table, window_s: float = 3600.0,
                               tolerance_m: float = 1000.0) -> np.ndarray:
    """Which GLONASS records (rows of ``NavData.glonass_records``) fit their satellite's orbit: each
    state integrated to its neighbours' t_b (see :func:`_agree_with_a_neighbour`). Merged
    broadcast files carry copies of a state vector under a wrong epoch (17 s or 15 min off:
    tens to thousands of km); consecutive good records agree to tens of metres."""
    state = np.column_stack([np.asarray(table[k], dtype=np.float64) for k in _GLONASS_STATE])
    acc = np.column_stack([np.asarray(table[k], dtype=np.float64) for k in _GLONASS_ACC])
    toe = np.asarray(table["toe_gps_s"], dtype=np.float64)

    def position_at(rows, t):
        return integrate_glonass(state[rows], acc[rows], t - toe[rows])[:, :3]

    return _agree_with_a_neighbour(np.asarray(table["sv_id"]), toe, window_s, tolerance_m,
                                   position_at)


def satellite_states(eph: NavData, sv_ids, t_tx_gps_s, max_age_s: dict | None = None,
                     velocity: bool = True):
    """Satellite ECEF position (N,3) m, velocity (N,3) m/s and clock offset (N,) s at the
    transmit times ``t_tx_gps_s`` (continuous GPS s).

    Keplerian: clock_s = af0 + af1*dt + af2*dt^2 + F*e*sqrt(A)*sin(E) - tgd (dt from toc);
    GLONASS: -tau_n + gamma_n (t - t_b). Rows whose satellite has no healthy ephemeris within
    the maximum age are NaN. ``velocity=False`` leaves the Keplerian velocities NaN (two of
    the three orbit evaluations; positions and clocks are the same).
    """
    sv_ids = str_array(sv_ids)
    t = np.asarray(t_tx_gps_s, dtype=np.float64)
    n = len(sv_ids)
    pos = np.full((n, 3), np.nan)
    vel = np.full((n, 3), np.nan)
    clk = np.full(n, np.nan)
    idx = select_ephemeris(eph, sv_ids, t, max_age_s)
    is_r = _is_glonass(sv_ids)
    ok = (idx >= 0) & ~is_r
    if ok.any():
        pos[ok], vel[ok], clk[ok] = _kepler_satellite_states(eph, idx[ok], t[ok], velocity)
    ok_r = (idx >= 0) & is_r
    if ok_r.any():
        pos[ok_r], vel[ok_r], clk[ok_r] = _glonass_satellite_states(eph, idx[ok_r], t[ok_r])
    return pos, vel, clk


def _kepler_satellite_states(eph: NavData, rows: np.ndarray, tt: np.ndarray,
                             velocity: bool = True):
    tab = eph.kepler_records
    p = {k: tab[k].astype(np.float64)[rows] for k in _PARAMS}
    # per record first (a few hundred), then per query
    gnss = str_array(tab["gnss"])[rows]
    geo = is_bds_geo(tab["sv_id"])[rows]
    tk = tt - p["toe_gps_s"]
    r0, ek = _kepler_states(p, tk, gnss, geo)
    h = 0.5  # central difference; orbit curvature error ~ a*h^2/6, sub-mm/s
    if velocity:
        rp, _ = _kepler_states(p, tk + h, gnss, geo)
        rm, _ = _kepler_states(p, tk - h, gnss, geo)
        vel = (rp - rm) / (2 * h)
    else:
        vel = np.full_like(r0, np.nan)
    frel = np.where(gnss == "C", F_REL_BDS, np.where(gnss == "E", F_REL_GAL, F_REL_GPS))
    dt = tt - p["toc_gps_s"]
    clk = (p["af0"] + p["af1"] * dt + p["af2"] * dt * dt
           + frel * p["e"] * p["sqrt_a"] * np.sin(ek) - p["tgd_s"])
    return r0, vel, clk


def _glonass_satellite_states(eph: NavData, rows: np.ndarray, tt: np.ndarray):
    g = eph.glonass_records
    state0 = np.column_stack([g[k][rows] for k in _GLONASS_STATE]).astype(np.float64)
    acc = np.column_stack([g[k][rows] for k in _GLONASS_ACC]).astype(np.float64)
    dt = tt - g["toe_gps_s"].astype(np.float64)[rows]
    state = integrate_glonass(state0, acc, dt)
    clk = glonass_clock_s(g["clock_bias_s"].astype(np.float64)[rows],
                          g["rel_freq_bias"].astype(np.float64)[rows], dt)
    return state[:, :3], state[:, 3:], clk
