"""Satellite states from the real TST broadcast ephemerides."""

import numpy as np
import pytest

from gnss_outliers.features.ephemeris import is_bds_geo, satellite_states, select_ephemeris
from gnss_outliers.features.readers.rinex_nav import read_rinex_nav

T = 2051 * 604800 + 46701.0        # inside the TST drive


@pytest.fixture(scope="module")
def nav(tst_dir):
    return read_rinex_nav([tst_dir / "hksc1180.19n", tst_dir / "hksc1180.19b"])


@pytest.mark.real_data
def test_orbital_radii(nav):
    sv = np.array(sorted(nav.table["sv_id"].unique()))
    pos, vel, clk = satellite_states(nav, sv, np.full(len(sv), T))
    r = np.linalg.norm(pos, axis=1) / 1e3
    ok = np.isfinite(r)
    gps = ok & np.char.startswith(sv.astype(str), "G")
    assert gps.sum() >= 20
    assert np.all(np.abs(r[gps] - 26560) < 700)          # eccentricity up to ~0.02
    geo = ok & is_bds_geo(sv)
    igso = ok & np.isin(sv, ["C06", "C07", "C08", "C09", "C10", "C13", "C16"])
    meo = ok & np.char.startswith(sv.astype(str), "C") & ~geo & ~igso
    assert geo.sum() == 5 and igso.sum() >= 5 and meo.sum() >= 3
    assert np.all(np.abs(r[geo | igso] - 42164) < 300)
    assert np.all(np.abs(r[meo] - 27906) < 150)
    # GEO satellites hardly move in ECEF; MEO move at ~3 km/s
    assert np.all(np.linalg.norm(vel[geo], axis=1) < 150)
    assert np.all(np.abs(np.linalg.norm(vel[gps], axis=1) - 3000) < 500)
    assert np.all(np.abs(clk[ok]) < 1e-3)


@pytest.mark.real_data
def test_velocity_is_derivative_and_geo_latitude(nav):
    sv = np.array(["G05", "C01", "C11"], dtype=object)
    p0, _, _ = satellite_states(nav, sv, np.full(3, T))
    _, vmid, _ = satellite_states(nav, sv, np.full(3, T + 1.0))
    p2, _, _ = satellite_states(nav, sv, np.full(3, T + 2.0))
    assert np.allclose((p2 - p0) / 2.0, vmid, atol=0.01)
    # C01 sits over the equator near 140 E: the -5 deg GEO rotation must be applied
    lat = np.degrees(np.arcsin(p0[1, 2] / np.linalg.norm(p0[1])))
    lon = np.degrees(np.arctan2(p0[1, 1], p0[1, 0]))
    assert abs(lat) < 3.0 and abs(lon - 140.0) < 2.0


@pytest.mark.real_data
def test_selection_nearest_healthy_and_missing(nav):
    idx = select_ephemeris(nav, np.array(["G05", "G04", "C23"], dtype=object), np.full(3, T))
    assert idx[0] >= 0 and idx[1] == -1 and idx[2] == -1
    row = nav.table.iloc[idx[0]]
    g05 = nav.table[(nav.table["sv_id"] == "G05") & nav.table["healthy"]]
    assert abs(row["toe_gps_s"] - T) == np.abs(g05["toe_gps_s"] - T).min()
    pos, _, clk = satellite_states(nav, np.array(["G04"], dtype=object), np.array([T]))
    assert np.isnan(pos).all() and np.isnan(clk).all()
    # a week later no record is close enough: no state
    far = satellite_states(nav, np.array(["G05"], dtype=object), np.array([T + 604800.0]))
    assert np.isnan(far[0]).all()
