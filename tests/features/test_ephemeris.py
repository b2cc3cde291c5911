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


def _central_difference(nav, sv, t, h=0.5):
    """(closed-form velocities, central differences of the positions at t +- h) where the
    three times select the same record."""
    _, vel, _ = satellite_states(nav, sv, t)
    pp, _, _ = satellite_states(nav, sv, t + h)
    pm, _, _ = satellite_states(nav, sv, t - h)
    same = ((select_ephemeris(nav, sv, t) == select_ephemeris(nav, sv, t + h))
            & (select_ephemeris(nav, sv, t) == select_ephemeris(nav, sv, t - h))
            & np.isfinite(vel).all(axis=1))
    return vel[same], ((pp - pm) / (2 * h))[same], sv[same]


@pytest.mark.real_data
def test_closed_form_velocity_matches_central_difference(nav):
    """GPS, BeiDou MEO, IGSO and GEO (the rotated frame): the analytic velocity against a
    central difference of the positions (its truncation error is ~ a n^3 h^2 / 6: um/s)
    within 1 mm/s, over four hours of records (tk of both signs)."""
    groups = {"gps": ["G02", "G05", "G13", "G15", "G20", "G29"], "meo": ["C11", "C12", "C14"],
              "igso": ["C06", "C07", "C08", "C09", "C10", "C13", "C16"],
              "geo": ["C01", "C02", "C03", "C04", "C05"]}
    times = T + np.arange(-7200.0, 7200.0, 97.3)
    for name, svs in groups.items():
        sv = np.repeat(np.array(svs), len(times))
        t = np.tile(times, len(svs))
        vel, cd, used = _central_difference(nav, sv, t)
        assert len(set(used.tolist())) >= 3 and len(vel) > 100, name
        assert np.abs(vel - cd).max() < 1e-3, (name, np.abs(vel - cd).max())
    # GEO satellites barely move in ECEF (their few degrees of inclination: < 100 m/s)
    vel, _, _ = _central_difference(nav, np.array(groups["geo"]), np.full(5, T))
    assert len(vel) == 5 and np.all(np.linalg.norm(vel, axis=1) < 100)


def _synthetic_nav():
    """Keplerian records made up to exercise every term: eccentric orbits, all harmonic
    corrections and rates non-zero, a GPS, a BeiDou MEO, an IGSO and a GEO satellite."""
    from gnss_outliers.features.columns import Columns
    from gnss_outliers.features.readers.rinex_nav import NavData

    toe = 2051 * 604800.0 + 43200.0
    rows = [("G07", 5153.6, 0.02, 0.96), ("C12", 5282.6, 0.05, 0.97), ("C08", 6493.3, 0.1, 0.95),
            ("C03", 6493.4, 0.01, 0.05)]
    n = len(rows)
    cols = {"sv_id": np.array([r[0] for r in rows]), "gnss": np.array([r[0][0] for r in rows]),
            "sqrt_a": np.array([r[1] for r in rows]), "e": np.array([r[2] for r in rows]),
            "i0": np.array([r[3] for r in rows]), "healthy": np.ones(n, dtype=bool),
            "toe_gps_s": np.full(n, toe), "toc_gps_s": np.full(n, toe),
            "toe_sow": np.full(n, toe - 2051 * 604800.0)}
    rng = np.random.default_rng(5)
    for k, scale in (("delta_n", 5e-9), ("m0", 3.0), ("omega", 3.0), ("cus", 1e-5),
                     ("cuc", 1e-5), ("crs", 300.0), ("crc", 300.0), ("idot", 1e-9),
                     ("cis", 1e-6), ("cic", 1e-6), ("omega0", 3.0), ("omega_dot", 8e-9),
                     ("af0", 1e-4), ("af1", 1e-11), ("af2", 0.0), ("tgd_s", 1e-9)):
        cols[k] = rng.uniform(-scale, scale, n)
    return NavData(kepler_records=Columns(cols)), toe


def test_closed_form_velocity_of_made_up_orbits():
    """Without the real data: the same check on exaggerated orbits (e up to 0.1, large
    harmonic terms), for every kind of satellite, before and after toe."""
    nav, toe = _synthetic_nav()
    sv = np.repeat(np.array(["G07", "C12", "C08", "C03"]), 60)
    t = toe + np.tile(np.linspace(-3.9 * 3600, 3.9 * 3600, 60), 4)
    vel, cd, used = _central_difference(nav, sv, t)
    assert len(vel) == len(sv)
    assert np.abs(vel - cd).max() < 1e-3
    # the same through the neighbour-free position path: positions and clocks agree
    p1, _, c1 = satellite_states(nav, sv, t, velocity=False)
    p2, _, c2 = satellite_states(nav, sv, t)
    assert np.array_equal(p1, p2) and np.array_equal(c1, c2)


def test_selection_ties_and_duplicates_go_to_the_first_record():
    """Two records with the same toe: the first in the table; a query halfway between two
    toes: the record first in the table; an unhealthy record is never taken."""
    from gnss_outliers.features.columns import Columns

    nav, toe = _synthetic_nav()
    tab = nav.kepler_records
    g = np.flatnonzero(tab["sv_id"] == "G07")[0]
    later = tab.take([g, g, g])
    later["toe_gps_s"] = np.array([toe + 7200.0, toe + 7200.0, toe + 3600.0])
    later["healthy"] = np.array([True, True, False])
    two = Columns.concat([tab, later])
    import dataclasses
    nav2 = dataclasses.replace(nav, kepler_records=two)
    n0 = len(tab)
    q = np.array(["G07"] * 5)
    t = np.array([toe, toe + 3600.0, toe + 3601.0, toe + 7200.0, toe + 3599.0])
    idx = select_ephemeris(nav2, q, t)
    assert idx.tolist() == [g, g, n0, n0, g]
    # the same queries as object strings, and unknown satellites
    assert select_ephemeris(nav2, q.astype(object), t).tolist() == idx.tolist()
    assert select_ephemeris(nav2, np.array(["G08", "R01"]), t[:2]).tolist() == [-1, -1]


@pytest.mark.real_data
def test_queries_at_nearby_times_match_fresh_lookups(nav):
    """SatelliteQueries keeps its selection between nearby times only where it still holds:
    across the halfway points between records, the age limits and satellites without
    records, every evaluation equals satellite_states / satellite_clocks at that time."""
    from gnss_outliers.features.ephemeris import SatelliteQueries, satellite_clocks
    toe = nav.kepler_records["toe_gps_s"]
    sv_rec = nav.kepler_records["sv_id"]
    g = sv_rec == sv_rec[0]
    mid = 0.5 * (np.sort(toe[g])[0] + np.sort(toe[g])[1])
    sv = np.array([sv_rec[0]] * 5 + ["G04", "C23", "R01", "C01"])
    t0 = np.array([mid - 0.5, mid - 1e-4, mid, mid + 1e-4, np.max(toe[g]) + 4 * 3600 - 1e-4,
                   T, T, T, T])
    q = SatelliteQueries(nav, sv, t0)
    for dt in (0.0, 2e-4, -2e-4, 1.0, -1.0):
        t = t0 + dt
        c = q.evaluate(t, "clock")[2]
        assert np.array_equal(c, satellite_clocks(nav, sv, t), equal_nan=True)
        for got, want in zip(q.evaluate(t), satellite_states(nav, sv, t)):
            assert np.array_equal(got, want, equal_nan=True)


@pytest.mark.real_data
def test_queries_select_as_select_ephemeris(nav):
    """The midpoint guess, checked, and the search for the rest give select_ephemeris's
    records: random times over the day, halfway points and exact toes, every satellite."""
    from gnss_outliers.features.ephemeris import SatelliteQueries
    rng = np.random.default_rng(5)
    toe = np.sort(np.unique(nav.kepler_records["toe_gps_s"]))
    ids = np.unique(nav.kepler_records["sv_id"]).tolist() + ["G99", "R03"]
    sv = np.array(rng.choice(ids, 4000))
    t = np.concatenate([rng.uniform(toe[0] - 6 * 3600, toe[-1] + 6 * 3600, 3000),
                        rng.choice(toe, 500), rng.choice(0.5 * (toe[1:] + toe[:-1]), 500)])
    assert np.array_equal(SatelliteQueries(nav, sv, t).idx, select_ephemeris(nav, sv, t))
