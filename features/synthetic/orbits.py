"""Nominal GNSS constellations (GPS, Galileo, BeiDou MEO/IGSO/GEO) as Keplerian orbits.

Satellite positions in ECEF (m) at any GPS time; satellite clock offsets as small seeded
polynomials plus the relativistic term. GPS and BeiDou MEO/IGSO slots are the mean
Keplerian elements of the broadcast orbits of GPS week 2051 (late April 2019), referred to
the start of that week; Galileo is the nominal Walker 24/3/1; BeiDou GEO satellites sit at
their nominal longitudes. No perturbations beyond J2 nodal regression: good for sky
geometry (a few km along-track after weeks), not for precise orbits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..constants import (C_MPS, GM_BDS, GM_GAL, GM_GPS, GPS_BDS_OFFSET_S, OMEGA_E_BDS_RADPS,
                         OMEGA_E_RADPS, SECONDS_PER_WEEK)

T_REF_GPS_S = 2051 * SECONDS_PER_WEEK   # epoch of the elements: GPS week 2051, TOW 0
_J2 = 1.08263e-3
_RE_M = 6378137.0

# (sv_id, a_km, e, i_deg, longitude of ascending node at T_REF_GPS_S in the ECEF frame of
#  that instant deg, argument of perigee deg, mean anomaly at T_REF_GPS_S deg)
_GPS_SLOTS = (
    ("G01", 26560.2, 0.0087, 55.88, 225.28, 39.71, 113.54),
    ("G02", 26560.6, 0.0189, 54.68, 221.40, 259.94, 129.93),
    ("G03", 26561.7, 0.0021, 55.14, 277.84, 33.30, 75.42),
    ("G05", 26560.4, 0.0056, 54.39, 283.50, 40.35, 283.32),
    ("G06", 26559.3, 0.0016, 55.86, 224.81, 296.57, 124.10),
    ("G07", 26559.5, 0.0125, 54.77, 45.82, 218.63, 79.52),
    ("G08", 26561.0, 0.0044, 55.60, 164.19, 345.59, 250.03),
    ("G09", 26560.5, 0.0013, 54.59, 344.17, 100.95, 255.20),
    ("G10", 26560.3, 0.0045, 55.14, 277.65, 205.51, 8.45),
    ("G11", 26560.6, 0.0166, 52.10, 199.59, 107.72, 72.72),
    ("G12", 26560.2, 0.0077, 56.32, 101.65, 61.31, 49.33),
    ("G13", 26560.2, 0.0036, 55.48, 352.00, 75.62, 178.04),
    ("G14", 26560.5, 0.0105, 55.05, 342.29, 248.63, 238.30),
    ("G15", 26560.4, 0.0113, 53.18, 339.63, 44.23, 187.63),
    ("G16", 26559.2, 0.0108, 56.34, 102.73, 32.68, 301.71),
    ("G17", 26561.0, 0.0128, 56.40, 168.04, 261.87, 233.85),
    ("G18", 26560.7, 0.0152, 54.65, 214.98, 79.37, 113.27),
    ("G19", 26560.0, 0.0096, 56.27, 170.68, 79.29, 34.92),
    ("G20", 26560.5, 0.0044, 53.29, 270.92, 134.54, 106.79),
    ("G21", 26561.1, 0.0247, 54.32, 214.47, 276.99, 23.29),
    ("G22", 26561.9, 0.0073, 53.11, 273.72, 281.91, 207.50),
    ("G23", 26559.6, 0.0131, 54.06, 343.89, 229.96, 157.21),
    ("G24", 26560.8, 0.0083, 53.80, 34.88, 34.76, 143.18),
    ("G25", 26560.9, 0.0084, 55.60, 97.98, 50.91, 30.07),
    ("G26", 26559.6, 0.0037, 54.53, 96.38, 9.51, 354.13),
    ("G27", 26560.0, 0.0071, 56.08, 164.83, 27.13, 236.97),
    ("G28", 26560.7, 0.0191, 56.28, 110.14, 275.90, 285.01),
    ("G29", 26561.3, 0.0010, 56.48, 161.50, 92.85, 289.43),
    ("G30", 26559.5, 0.0039, 53.93, 47.46, 188.55, 78.90),
    ("G31", 26559.6, 0.0092, 55.03, 46.61, 0.13, 56.59),
    ("G32", 26559.4, 0.0030, 54.84, 337.37, 215.39, 288.87),
)

_BDS_MEO_IGSO_SLOTS = (
    ("C06", 42162.4, 0.0080, 54.17, 338.22, 233.07, 267.99),
    ("C07", 42160.8, 0.0065, 52.13, 94.56, 202.24, 181.99),
    ("C08", 42165.1, 0.0039, 58.72, 217.15, 206.49, 56.37),
    ("C09", 42168.4, 0.0061, 54.47, 340.63, 222.43, 251.20),
    ("C10", 42166.6, 0.0057, 52.21, 94.11, 205.89, 155.44),
    ("C11", 27906.0, 0.0019, 56.62, 182.94, 237.23, 274.82),
    ("C12", 27906.0, 0.0024, 56.56, 182.33, 231.74, 348.14),
    ("C13", 42168.0, 0.0032, 56.47, 216.28, 198.22, 40.60),
    ("C14", 27906.1, 0.0022, 54.93, 301.82, 246.46, 171.20),
    ("C16", 42158.5, 0.0024, 55.06, 337.38, 194.90, 298.31),
    ("C18", 42162.6, 0.0048, 53.21, 87.27, 178.28, 190.96),
    ("C19", 27906.1, 0.0010, 55.08, 301.66, 285.97, 263.78),
    ("C20", 27906.1, 0.0010, 55.08, 301.70, 306.38, 287.78),
    ("C21", 27906.1, 0.0009, 55.04, 301.82, 297.02, 162.83),
    ("C22", 27906.1, 0.0007, 55.04, 301.82, 324.58, 180.06),
    ("C23", 27906.1, 0.0001, 54.81, 62.91, 159.26, 45.56),
    ("C24", 27906.1, 0.0004, 54.81, 62.90, 35.85, 259.43),
    ("C25", 27906.1, 0.0003, 54.87, 61.39, 26.88, 222.71),
    ("C26", 27906.1, 0.0005, 54.87, 61.42, 13.66, 325.27),
    ("C27", 27906.1, 0.0006, 55.25, 183.34, 37.18, 2.78),
    ("C28", 27906.1, 0.0001, 55.24, 183.33, 223.40, 221.62),
    ("C29", 27906.1, 0.0002, 55.21, 181.16, 45.93, 263.85),
    ("C30", 27906.1, 0.0005, 55.21, 181.20, 355.42, 359.90),
)

# BeiDou GEO: (sv_id, longitude deg east)
_BDS_GEO = (("C01", 140.0), ("C02", 80.0), ("C03", 110.5), ("C04", 160.0), ("C05", 58.75))

_GAL_IDS = ("E01", "E02", "E03", "E04", "E05", "E07", "E08", "E09", "E11", "E12", "E13", "E14",
            "E15", "E19", "E21", "E24", "E25", "E26", "E27", "E30", "E31", "E33", "E36", "E18")


@dataclass(frozen=True)
class Constellation:
    """Keplerian elements of a set of satellites (arrays of shape (S,), angles in rad).

    ``raan_rad`` is the longitude of the ascending node at ``T_REF_GPS_S`` in the ECEF frame
    of that instant; ``clock_*`` are the satellite clock polynomial (s, s/s, s/s^2) about
    ``clock_ref_gps_s`` and a group delay ``tgd_s``.
    """

    sv_id: np.ndarray
    gnss: np.ndarray
    a_m: np.ndarray
    e: np.ndarray
    i_rad: np.ndarray
    raan_rad: np.ndarray
    argp_rad: np.ndarray
    m0_rad: np.ndarray
    gm: np.ndarray
    clock_a0_s: np.ndarray
    clock_a1: np.ndarray
    clock_a2_per_s: np.ndarray
    tgd_s: np.ndarray
    clock_ref_gps_s: float

    @property
    def n_sats(self) -> int:
        return len(self.sv_id)

    @property
    def is_geo(self) -> np.ndarray:
        """Geostationary satellites (near-equatorial orbits of sidereal period)."""
        return (self.a_m > 4.0e7) & (self.i_rad < np.radians(3.0))

    @property
    def raan_rate_radps(self) -> np.ndarray:
        """J2 nodal regression, rad/s (none for GEO, kept fixed in longitude)."""
        n = np.sqrt(self.gm / self.a_m ** 3)
        rate = (-1.5 * n * _J2 * (_RE_M / self.a_m) ** 2 * np.cos(self.i_rad)
                / (1 - self.e ** 2) ** 2)
        return np.where(self.is_geo, 0.0, rate)


def _walker_galileo() -> list[tuple]:
    """Galileo nominal Walker 24/3/1: a = 29,600.3 km, i = 56 deg, 8 slots per plane."""
    rows = []
    for k, sv in enumerate(_GAL_IDS):
        plane, slot = divmod(k, 8)
        rows.append((sv, 29600.3, 0.0002, 56.0, 25.0 + 120.0 * plane, 0.0,
                     (45.0 * slot + 15.0 * plane) % 360.0))
    return rows


def _geo_rows() -> list[tuple]:
    # with the elements in the ECEF frame of T_REF, a circular equatorial orbit of
    # sidereal period stays at the longitude it starts at
    a_km = (GM_BDS / OMEGA_E_RADPS ** 2) ** (1.0 / 3.0) / 1e3
    return [(sv, a_km, 0.0002, 0.8, lon, 0.0, 0.0) for sv, lon in _BDS_GEO]


def build_constellations(systems=("G", "E", "C"), seed: int = 0,
                         clock_ref_gps_s: float = T_REF_GPS_S) -> Constellation:
    """Satellites of the given systems ('G', 'E', 'C') with seeded clock polynomials."""
    rows: list[tuple] = []
    for s in systems:
        if s == "G":
            rows += list(_GPS_SLOTS)
        elif s == "E":
            rows += _walker_galileo()
        elif s == "C":
            rows += _geo_rows() + list(_BDS_MEO_IGSO_SLOTS)
        else:
            raise ValueError(f"constellations: unknown system '{s}' (use 'G', 'E', 'C')")
    rows.sort(key=lambda r: r[0])
    if not rows:
        raise ValueError("constellations: empty")
    sv = np.array([r[0] for r in rows], dtype=object)
    gnss = np.array([r[0][0] for r in rows], dtype=object)
    el = np.array([r[1:] for r in rows], dtype=np.float64)
    gm = np.array([{"G": GM_GPS, "E": GM_GAL, "C": GM_BDS}[g] for g in gnss])
    rng = np.random.default_rng([int(seed), 0x0B17])
    n = len(rows)
    return Constellation(
        sv_id=sv, gnss=gnss, a_m=el[:, 0] * 1e3, e=el[:, 1], i_rad=np.radians(el[:, 2]),
        raan_rad=np.radians(el[:, 3]), argp_rad=np.radians(el[:, 4]),
        m0_rad=np.radians(el[:, 5]), gm=gm,
        clock_a0_s=rng.uniform(-4e-4, 4e-4, n), clock_a1=rng.normal(0.0, 3e-12, n),
        clock_a2_per_s=np.zeros(n), tgd_s=rng.normal(0.0, 5e-9, n),
        clock_ref_gps_s=float(clock_ref_gps_s))


def _eccentric_anomaly(m, e):
    ecc = m.copy()
    for _ in range(6):
        ecc = ecc - (ecc - e * np.sin(ecc) - m) / (1.0 - e * np.cos(ecc))
    return ecc


def sv_position_ecef(const: Constellation, t_gps_s, sv_index=None):
    """ECEF positions (m) of satellites at GPS times in the ECEF frame of those instants.

    ``t_gps_s`` broadcasts against ``sv_index`` (indices into ``const``; all satellites when
    None, then ``t_gps_s`` of shape (T,1) gives (T,S,3)). Returns (pos (...,3), E (...)),
    E the eccentric anomaly (rad) for the relativistic clock term.
    """
    idx = np.arange(const.n_sats) if sv_index is None else np.asarray(sv_index)
    t = np.asarray(t_gps_s, dtype=np.float64)
    dt = t - T_REF_GPS_S
    a, e, inc = const.a_m[idx], const.e[idx], const.i_rad[idx]
    n = np.sqrt(const.gm[idx] / a ** 3)
    m = const.m0_rad[idx] + n * dt
    ecc = _eccentric_anomaly(np.broadcast_to(m, np.broadcast_shapes(m.shape, e.shape)).copy(), e)
    nu = np.arctan2(np.sqrt(1.0 - e * e) * np.sin(ecc), np.cos(ecc) - e)
    r = a * (1.0 - e * np.cos(ecc))
    u = const.argp_rad[idx] + nu
    xp, yp = r * np.cos(u), r * np.sin(u)
    om = const.raan_rad[idx] + (const.raan_rate_radps[idx] - OMEGA_E_RADPS) * dt
    co, so, ci, si = np.cos(om), np.sin(om), np.cos(inc), np.sin(inc)
    pos = np.stack([xp * co - yp * ci * so, xp * so + yp * ci * co, yp * si], axis=-1)
    return pos, ecc


def sv_clock_m(const: Constellation, t_gps_s, ecc, sv_index=None) -> np.ndarray:
    """c * satellite clock offset (m): polynomial + relativistic - group delay."""
    idx = np.arange(const.n_sats) if sv_index is None else np.asarray(sv_index)
    dt = np.asarray(t_gps_s, dtype=np.float64) - const.clock_ref_gps_s
    rel = -2.0 * np.sqrt(const.gm[idx] * const.a_m[idx]) / C_MPS ** 2 * const.e[idx] * np.sin(ecc)
    poly = const.clock_a0_s[idx] + const.clock_a1[idx] * dt + const.clock_a2_per_s[idx] * dt * dt
    return C_MPS * (poly + rel - const.tgd_s[idx])


def _perifocal(raan, inc, argp):
    """Unit vectors P (perigee), Q (90 deg ahead in the plane), W (orbit normal), each (S,3)."""
    co, so, ci, si, cw, sw = (np.cos(raan), np.sin(raan), np.cos(inc), np.sin(inc),
                              np.cos(argp), np.sin(argp))
    p = np.stack([co * cw - so * sw * ci, so * cw + co * sw * ci, sw * si], axis=-1)
    q = np.stack([-co * sw - so * cw * ci, -so * sw + co * cw * ci, cw * si], axis=-1)
    w = np.stack([so * si, -co * si, ci], axis=-1)
    return p, q, w


def broadcast_elements(const: Constellation, toe_gps_s: float) -> dict:
    """Elements of every satellite in the broadcast-ephemeris convention at ``toe_gps_s``
    (GPS s): arrays sqrt_a, e, i0, omega0, omega, m0, omega_dot, toe_sow (in the satellite's
    own time scale: BDT = GPST - 14 s) and the clock terms af0, af1, af2 about toc = toe.

    MEO/IGSO: the node longitude follows Omega0 + (Omega_dot - w_e) tk - w_e toe. BeiDou GEO
    (BDS-SIS-ICD): the orbit is given in a frame turned by +5 deg about x and by the Earth
    rotation, so the elements are those of the orbit plane carried into that frame.
    """
    is_c = const.gnss == "C"
    we_sys = np.where(is_c, OMEGA_E_BDS_RADPS, OMEGA_E_RADPS)
    toe_sys = toe_gps_s - np.where(is_c, GPS_BDS_OFFSET_S, 0.0)
    toe_sow = np.mod(toe_sys, SECONDS_PER_WEEK)
    dt = toe_gps_s - T_REF_GPS_S
    n = np.sqrt(const.gm / const.a_m ** 3)
    m0 = np.mod(const.m0_rad + n * dt, 2 * np.pi)
    rate = const.raan_rate_radps
    omega0 = const.raan_rad + (rate - OMEGA_E_RADPS) * dt + we_sys * toe_sow
    omega_dot = rate - OMEGA_E_RADPS + we_sys
    inc, argp = const.i_rad.copy(), const.argp_rad.copy()
    geo = const.is_geo & is_c
    if geo.any():
        # X_GK = Rx(-5 deg) Rz(w_e (T_REF - toe)) P_inertial (vector rotations)
        ang = OMEGA_E_RADPS * (T_REF_GPS_S - toe_gps_s)
        ca, sa = np.cos(ang), np.sin(ang)
        rz = np.array([[ca, -sa, 0.0], [sa, ca, 0.0], [0.0, 0.0, 1.0]])
        c5, s5 = np.cos(np.radians(-5.0)), np.sin(np.radians(-5.0))
        rx = np.array([[1.0, 0.0, 0.0], [0.0, c5, -s5], [0.0, s5, c5]])
        rot = rx @ rz
        pv, _, wv = _perifocal(const.raan_rad[geo], const.i_rad[geo], const.argp_rad[geo])
        pv, wv = pv @ rot.T, wv @ rot.T
        i_g = np.arccos(np.clip(wv[:, 2], -1.0, 1.0))
        om_g = np.arctan2(wv[:, 0], -wv[:, 1])
        node = np.stack([np.cos(om_g), np.sin(om_g), np.zeros_like(om_g)], axis=-1)
        w_g = np.arctan2(np.sum(pv * np.cross(wv, node), axis=1), np.sum(pv * node, axis=1))
        inc[geo], argp[geo] = i_g, w_g
        omega0[geo] = om_g + we_sys[geo] * toe_sow[geo]
        omega_dot[geo] = 0.0
    dtc = toe_gps_s - const.clock_ref_gps_s
    return {
        "sqrt_a": np.sqrt(const.a_m), "e": const.e, "i0": inc,
        "omega0": np.mod(omega0 + np.pi, 2 * np.pi) - np.pi, "omega": argp, "m0": m0,
        "omega_dot": omega_dot, "toe_sow": toe_sow, "toe_sys_s": toe_sys,
        "af0": const.clock_a0_s + const.clock_a1 * dtc + const.clock_a2_per_s * dtc ** 2,
        "af1": const.clock_a1 + 2 * const.clock_a2_per_s * dtc, "af2": const.clock_a2_per_s,
        "tgd_s": const.tgd_s,
    }
