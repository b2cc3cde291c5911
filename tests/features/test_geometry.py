"""Geometry and corrections: hand-worked cases, round trips, and GTSAM's Sagnac convention."""

import numpy as np
import pytest

from gnss_outliers.features.constants import C_MPS, F_B1I_HZ, F_L1_HZ, WGS84_A_M
from gnss_outliers.features.corrections import klobuchar_iono_m, saastamoinen_tropo_m
from gnss_outliers.features.geometry import (ecef_to_enu, ecef_to_geodetic, elevation_azimuth,
                                             enu_rotation, geodetic_to_ecef, sagnac_m)


def test_geodetic_round_trip(rng):
    lat = rng.uniform(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3, 500)
    lon = rng.uniform(-np.pi, np.pi, 500)
    h = rng.uniform(-500, 3e4, 500)
    xyz = geodetic_to_ecef(lat, lon, h)
    la, lo, hh = ecef_to_geodetic(xyz)
    assert np.allclose(la, lat, atol=1e-11) and np.allclose(lo, lon, atol=1e-11)
    assert np.allclose(hh, h, atol=1e-4)


def test_equator_hand_worked():
    rx = np.array([WGS84_A_M, 0.0, 0.0])
    sv = np.array([[WGS84_A_M + 1000.0, 0.0, 1000.0],     # up 1 km, north 1 km: el 45, az 0
                   [WGS84_A_M, 1000.0, 0.0],              # due east on the horizon
                   [WGS84_A_M + 1000.0, -1000.0, 0.0]])   # up and west: el 45, az 270
    el, az = elevation_azimuth(rx, sv)
    assert np.allclose(el, [45.0, 0.0, 45.0], atol=1e-9)
    assert np.allclose(az, [0.0, 90.0, 270.0], atol=1e-9)
    assert np.allclose(ecef_to_enu(sv, rx), [[0, 1000, 1000], [1000, 0, 0], [-1000, 0, 1000]],
                       atol=1e-6)


def test_elevation_azimuth_matches_independent_formula(rng):
    """Against angles from the ellipsoid normal and a north vector built by finite difference
    of geodetic_to_ecef (no ENU rotation involved), to 0.1 deg (in fact far better)."""
    lat, lon, h = np.radians(22.3), np.radians(114.18), 10.0
    rx = geodetic_to_ecef(lat, lon, h)[0]
    sv = rng.normal(size=(200, 3))
    sv = 2.6e7 * sv / np.linalg.norm(sv, axis=1, keepdims=True)
    el, az = elevation_azimuth(rx, sv)
    up = np.array([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)])
    north = geodetic_to_ecef(lat + 1e-7, lon, h)[0] - rx
    north /= np.linalg.norm(north)
    east = np.cross(north, up)
    los = (sv - rx) / np.linalg.norm(sv - rx, axis=1, keepdims=True)
    el2 = np.degrees(np.arcsin(los @ up))
    az2 = np.degrees(np.arctan2(los @ east, los @ north)) % 360
    assert np.max(np.abs(el - el2)) < 0.1
    daz = (az - az2 + 180) % 360 - 180
    assert np.max(np.abs(daz[el2 > -89])) < 0.1
    assert np.all((az >= 0) & (az < 360))
    R = enu_rotation(lat, lon)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)


def test_sagnac_matches_gtsam_pseudorange_factor():
    gtsam = pytest.importorskip("gtsam")
    rx = np.array([-2419215.9, 5385498.6, 2405403.6])
    sv = np.array([15.0e6, 10.0e6, 20.0e6])
    rho = 2.0e7
    f = gtsam.PseudorangeFactor(gtsam.symbol("x", 0), gtsam.symbol("c", 0), rho, sv, 0.0,
                                gtsam.noiseModel.Isotropic.Sigma(1, 1.0))
    v = gtsam.Values()
    v.insert(gtsam.symbol("x", 0), gtsam.Point3(*rx))
    v.insert(gtsam.symbol("c", 0), 0.0)
    ours = np.linalg.norm(sv - rx) + sagnac_m(rx, sv[None])[0] - rho
    assert f.unwhitenedError(v)[0] == pytest.approx(ours, abs=1e-6)
    assert abs(sagnac_m(rx, sv[None])[0]) > 1.0        # the term is not negligible


def test_klobuchar_night_floor_and_frequency_scaling():
    alpha = [9.3132e-09, 1.4901e-08, -5.9605e-08, -1.1921e-07]
    beta = [8.8064e04, 4.9152e04, -1.3107e05, -3.2768e05]
    # at local night the model is the 5 ns floor times the obliquity factor: zenith 1.5 m
    night = klobuchar_iono_m(alpha, beta, 0.0, 0.0, np.pi / 2, 0.0, 0.0)
    f = 1.0 + 16.0 * (0.53 - 0.5) ** 3
    assert night[0] == pytest.approx(C_MPS * 5e-9 * f, rel=1e-9)
    day = klobuchar_iono_m(alpha, beta, 0.39, 1.99, np.radians(30), 1.0, 6 * 3600.0)
    assert 1.5 < day[0] < 30.0
    b1 = klobuchar_iono_m(alpha, beta, 0.39, 1.99, np.radians(30), 1.0, 6 * 3600.0, F_B1I_HZ)
    assert b1[0] / day[0] == pytest.approx((F_L1_HZ / F_B1I_HZ) ** 2)


def test_saastamoinen_zenith_and_mapping():
    z = saastamoinen_tropo_m(0.0, 0.0, np.pi / 2)[0]
    assert 2.3 < z < 2.6                                   # standard zenith delay, m
    low = saastamoinen_tropo_m(0.0, 0.0, np.radians(10))[0]
    assert low / z == pytest.approx(1.001 / np.sqrt(0.002001 + np.sin(np.radians(10)) ** 2),
                                    rel=1e-12)
    assert saastamoinen_tropo_m(0.0, 2000.0, np.pi / 2)[0] < z


def test_klobuchar_with_coefficients_row_by_row_is_one_call_per_set():
    """(4, N) coefficient arrays give each row the value of a call with its own set (in
    blocks or not)."""
    from gnss_outliers.features.corrections import klobuchar_iono_m

    rng = np.random.default_rng(3)
    sets = [([1.1e-8, 1.5e-8, -6e-8, -1.2e-7], [9.4e4, 8.2e4, -6.6e4, -5.2e5]),
            ([2.3e-8, 0.0, -1.2e-7, 1.8e-7], [1.2e5, 0.0, -2.6e5, 6.5e5])]
    for n in (50, 9000):
        which = rng.integers(0, 2, n)
        lat, lon = rng.uniform(-1.2, 1.2, n), rng.uniform(-3, 3, n)
        el, az = rng.uniform(0.1, 1.5, n), rng.uniform(0, 6.2, n)
        t, f = rng.uniform(0, 86400, n), rng.choice([1575.42e6, 1561.098e6], n)
        a = np.array([sets[k][0] for k in which]).T
        b = np.array([sets[k][1] for k in which]).T
        got = klobuchar_iono_m(a, b, lat, lon, el, az, t, f)
        want = np.empty(n)
        for k, (ak, bk) in enumerate(sets):
            m = which == k
            want[m] = klobuchar_iono_m(ak, bk, lat[m], lon[m], el[m], az[m], t[m], f[m])
        assert np.array_equal(got, want)
