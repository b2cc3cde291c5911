"""Vectorised WGS-84 geometry: ECEF <-> geodetic, local ENU, elevation/azimuth and Sagnac.

Angles in radians unless the name says ``_deg``; positions in metres (ECEF).
"""

from __future__ import annotations

import numpy as np

from .constants import C_MPS, OMEGA_E_RADPS, WGS84_A_M, WGS84_B_M, WGS84_E2


def _as_n3(xyz) -> np.ndarray:
    a = np.asarray(xyz, dtype=np.float64)
    return a.reshape(1, 3) if a.ndim == 1 else a


def ecef_to_geodetic(xyz):
    """ECEF (N,3) or (3,) in m -> (lat_rad, lon_rad, h_m) arrays of shape (N,) (or scalars for (3,)).

    Bowring's initial guess refined by Newton-like iteration on latitude; sub-millimetre for
    |h| < 1e5 km.
    """
    a = np.asarray(xyz, dtype=np.float64)
    single = a.ndim == 1
    a = _as_n3(a)
    x, y, z = a[:, 0], a[:, 1], a[:, 2]
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    ep2 = (WGS84_A_M ** 2 - WGS84_B_M ** 2) / WGS84_B_M ** 2
    theta = np.arctan2(z * WGS84_A_M, p * WGS84_B_M)
    lat = np.arctan2(z + ep2 * WGS84_B_M * np.sin(theta) ** 3,
                     p - WGS84_E2 * WGS84_A_M * np.cos(theta) ** 3)
    for _ in range(2):
        sl = np.sin(lat)
        n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sl * sl)
        h = p * np.cos(lat) + z * sl - WGS84_A_M ** 2 / n
        lat = np.arctan2(z, p * (1.0 - WGS84_E2 * n / (n + h)))
    sl = np.sin(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sl * sl)
    # this form of h is stable at all latitudes (no division by cos(lat))
    h = p * np.cos(lat) + z * sl - WGS84_A_M ** 2 / n
    if single:
        return lat[0], lon[0], h[0]
    return lat, lon, h


def geodetic_to_ecef(lat_rad, lon_rad, h_m) -> np.ndarray:
    """Geodetic latitude, longitude (rad) and ellipsoidal height (m) -> ECEF (N,3) in m."""
    lat = np.atleast_1d(np.asarray(lat_rad, dtype=np.float64))
    lon = np.atleast_1d(np.asarray(lon_rad, dtype=np.float64))
    h = np.atleast_1d(np.asarray(h_m, dtype=np.float64))
    lat, lon, h = np.broadcast_arrays(lat, lon, h)
    sl, cl = np.sin(lat), np.cos(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sl * sl)
    return np.stack([(n + h) * cl * np.cos(lon), (n + h) * cl * np.sin(lon),
                     (n * (1.0 - WGS84_E2) + h) * sl], axis=-1)


def enu_rotation(lat_rad: float, lon_rad: float) -> np.ndarray:
    """(3,3) rotation ECEF -> local east, north, up (rows e, n, u) at a geodetic point."""
    sl, cl = np.sin(lat_rad), np.cos(lat_rad)
    so, co = np.sin(lon_rad), np.cos(lon_rad)
    return np.array([[-so, co, 0.0],
                     [-sl * co, -sl * so, cl],
                     [cl * co, cl * so, sl]])


def ecef_to_enu(xyz, ref_xyz) -> np.ndarray:
    """ECEF points (N,3) -> ENU (N,3) in m relative to ``ref_xyz`` (3,), axes at the reference."""
    ref = np.asarray(ref_xyz, dtype=np.float64).reshape(3)
    lat, lon, _ = ecef_to_geodetic(ref)
    return (_as_n3(xyz) - ref) @ enu_rotation(lat, lon).T


def elevation_azimuth(rx_xyz, sv_xyz):
    """Elevation and azimuth (deg) of satellites (N,3) seen from receiver(s) (3,) or (N,3).

    Azimuth from north, clockwise, in [0, 360); elevation in [-90, 90].
    """
    rx = _as_n3(rx_xyz)
    sv = _as_n3(sv_xyz)
    lat, lon, _ = ecef_to_geodetic(rx)
    lat, lon = np.atleast_1d(lat), np.atleast_1d(lon)
    d = sv - rx
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    e = -so * d[:, 0] + co * d[:, 1]
    n = -sl * co * d[:, 0] - sl * so * d[:, 1] + cl * d[:, 2]
    u = cl * co * d[:, 0] + cl * so * d[:, 1] + sl * d[:, 2]
    el = np.degrees(np.arctan2(u, np.hypot(e, n)))
    az = np.mod(np.degrees(np.arctan2(e, n)), 360.0)
    az = np.where(az >= 360.0, 0.0, az)
    return el, az


def sagnac_m(rx_xyz, sv_xyz) -> np.ndarray:
    """Sagnac (Earth rotation during flight) range term, m: OMEGA_E*(x_sv*y_rx - y_sv*x_rx)/c.

    Added to the geometric range |p_sv - p_rx| with satellites in the ECEF frame of transmit
    time, as GTSAM's PseudorangeFactor does.
    """
    rx = _as_n3(rx_xyz)
    sv = _as_n3(sv_xyz)
    return OMEGA_E_RADPS * (sv[:, 0] * rx[:, 1] - sv[:, 1] * rx[:, 0]) / C_MPS


def earth_rotation(xyz, angle_rad) -> np.ndarray:
    """ECEF points (N,3) turned about the z axis by ``angle_rad`` (N,) or scalar: the ECEF
    frame of an instant ``angle / OMEGA_E`` *earlier*. A satellite position given in the
    frame of reception, rotated by OMEGA_E * flight time, is in the frame of transmission."""
    p = _as_n3(xyz)
    a = np.broadcast_to(np.asarray(angle_rad, dtype=np.float64), (len(p),))
    c, s = np.cos(a), np.sin(a)
    return np.column_stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1], p[:, 2]])
