"""Broadcast-ephemeris satellite states (IS-GPS-200 / BDS-SIS-ICD / Galileo OS-SIS-ICD).

Positions are ECEF in the frame of the transmit instant (no Earth rotation during flight:
the pseudorange model adds the Sagnac term). Clock offsets include the relativistic term and
subtract the single-frequency group delay (``NavData.tgd_s``).
"""

from __future__ import annotations

import numpy as np

from .constants import (F_REL_BDS, F_REL_GAL, F_REL_GPS, GM_BDS, GM_GAL, GM_GPS,
                        OMEGA_E_BDS_RADPS, OMEGA_E_RADPS)
from .readers.rinex_nav import NavData

BDS_GEO_PRNS = frozenset([1, 2, 3, 4, 5, 59, 60, 61, 62, 63])
MAX_AGE_S = {"G": 4 * 3600.0, "J": 4 * 3600.0, "C": 4 * 3600.0, "E": 4 * 3600.0}


def is_bds_geo(sv_ids) -> np.ndarray:
    """True for BeiDou GEO satellites by PRN (C01-C05, C59-C63)."""
    codes, inv = np.unique(np.asarray(sv_ids, dtype=object).astype(str), return_inverse=True)
    geo = np.array([c[0] == "C" and int(c[1:]) in BDS_GEO_PRNS for c in codes], dtype=bool)
    return geo[inv] if len(codes) else np.zeros(0, dtype=bool)


def select_ephemeris(eph: NavData, sv_ids, t_gps_s, max_age_s: dict | None = None) -> np.ndarray:
    """Row index into ``eph.table`` of the healthy record with toe nearest ``t_gps_s`` per query;
    -1 where the satellite has none within ``max_age_s[gnss]`` (default 4 h)."""
    ages = MAX_AGE_S if max_age_s is None else {**MAX_AGE_S, **max_age_s}
    sv_ids = np.asarray(sv_ids, dtype=object)
    t = np.asarray(t_gps_s, dtype=np.float64)
    out = np.full(len(sv_ids), -1, dtype=np.int64)
    tab = eph.table
    if len(tab) == 0 or len(sv_ids) == 0:
        return out
    healthy = tab["healthy"].to_numpy()
    toe = tab["toe_gps_s"].to_numpy()
    tab_sv = tab["sv_id"].to_numpy()
    groups = {s: np.flatnonzero((tab_sv == s) & healthy) for s in np.unique(tab_sv)}
    q_codes, q_inv = np.unique(sv_ids, return_inverse=True)
    for k, s in enumerate(q_codes):
        rows = groups.get(s)
        if rows is None or len(rows) == 0:
            continue
        q = np.flatnonzero(q_inv == k)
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


_PARAMS = ("sqrt_a", "delta_n", "m0", "e", "omega", "cus", "cuc", "crs", "crc", "i0", "idot",
           "cis", "cic", "omega0", "omega_dot", "toe_sow", "toe_gps_s", "toc_gps_s", "af0", "af1",
           "af2", "tgd_s")


def satellite_states(eph: NavData, sv_ids, t_tx_gps_s, max_age_s: dict | None = None):
    """Satellite ECEF position (N,3) m, velocity (N,3) m/s and clock offset (N,) s at the
    transmit times ``t_tx_gps_s`` (continuous GPS s).

    clock_s = af0 + af1*dt + af2*dt^2 + F*e*sqrt(A)*sin(E) - tgd (dt from toc). Rows whose
    satellite has no healthy ephemeris within the maximum age are NaN.
    """
    sv_ids = np.asarray(sv_ids, dtype=object)
    t = np.asarray(t_tx_gps_s, dtype=np.float64)
    n = len(sv_ids)
    pos = np.full((n, 3), np.nan)
    vel = np.full((n, 3), np.nan)
    clk = np.full(n, np.nan)
    idx = select_ephemeris(eph, sv_ids, t, max_age_s)
    ok = idx >= 0
    if not ok.any():
        return pos, vel, clk
    rows = idx[ok]
    p = {k: eph.table[k].to_numpy(dtype=np.float64)[rows] for k in _PARAMS}
    gnss = eph.table["gnss"].to_numpy()[rows]
    geo = is_bds_geo(eph.table["sv_id"].to_numpy()[rows])
    tt = t[ok]
    tk = tt - p["toe_gps_s"]
    r0, ek = _kepler_states(p, tk, gnss, geo)
    h = 0.5  # central difference; orbit curvature error ~ a*h^2/6, sub-mm/s
    rp, _ = _kepler_states(p, tk + h, gnss, geo)
    rm, _ = _kepler_states(p, tk - h, gnss, geo)
    frel = np.where(gnss == "C", F_REL_BDS, np.where(gnss == "E", F_REL_GAL, F_REL_GPS))
    dt = tt - p["toc_gps_s"]
    clk[ok] = (p["af0"] + p["af1"] * dt + p["af2"] * dt * dt
               + frel * p["e"] * p["sqrt_a"] * np.sin(ek) - p["tgd_s"])
    pos[ok] = r0
    vel[ok] = (rp - rm) / (2 * h)
    return pos, vel, clk
