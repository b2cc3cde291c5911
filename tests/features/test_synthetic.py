"""Synthetic urban drives: settings, determinism, the exact truth identity, hand-built ray
geometry, orbits, vehicle motion and the statistics helper."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from gnss_outliers.features.constants import C_MPS
from gnss_outliers.features.corrections import klobuchar_iono_m, saastamoinen_tropo_m
from gnss_outliers.features.geometry import (ecef_to_enu, ecef_to_geodetic, elevation_azimuth,
                                             enu_rotation, sagnac_m)
from gnss_outliers.features.schemas import GROUND_TRUTH, OBSERVATIONS, ODOMETRY
from gnss_outliers.features.synthetic.city import build_city, city_from_boxes
from gnss_outliers.features.synthetic.drive import (PRESETS, SyntheticSettings, drive_statistics,
                                                    export_rinex, generate_drive, settings_for)
from gnss_outliers.features.synthetic.orbits import (T_REF_GPS_S, build_constellations,
                                                     sv_position_ecef)
from gnss_outliers.features.synthetic.raytrace import knife_edge_loss_db, reflect, trace


@pytest.fixture(scope="module")
def dense():
    s = settings_for("synthetic_dense", duration_s=120, rate_hz=1.0, seed=3)
    return s, generate_drive(s)


def _unit(el_deg, az_city_deg):
    el, a = np.radians(el_deg), np.radians(az_city_deg)
    return np.array([[np.cos(el) * np.cos(a), np.cos(el) * np.sin(a), np.sin(el)]])


# ---- settings --------------------------------------------------------------------------

def test_settings_presets_and_errors():
    assert set(PRESETS) == {"synthetic_dense", "synthetic_suburban", "synthetic_open"}
    s = settings_for("synthetic_suburban", seed=5, duration_s=60)
    assert isinstance(s, SyntheticSettings) and s.seed == 5 and s.lat_deg > 50
    assert settings_for("synthetic_dense").constellations == ("G", "C")
    with pytest.raises(ValueError, match="preset"):
        settings_for("synthetic_moon")
    with pytest.raises(ValueError, match="'no_such_field'"):
        settings_for("synthetic_dense", no_such_field=1)
    with pytest.raises(ValueError, match="'rate_hz'"):
        settings_for("synthetic_dense", rate_hz=0.0)
    with pytest.raises(ValueError, match="'constellations'"):
        settings_for("synthetic_dense", constellations=("G", "R"))
    with pytest.raises(ValueError, match="'height_min_m'"):
        settings_for("synthetic_dense", height_min_m=300.0)


# ---- determinism -----------------------------------------------------------------------

def test_same_seed_gives_identical_tables(dense):
    s, d1 = dense
    d2 = generate_drive(s)
    pd.testing.assert_frame_equal(d1.observations, d2.observations)
    pd.testing.assert_frame_equal(d1.ground_truth, d2.ground_truth)
    pd.testing.assert_frame_equal(d1.odometry, d2.odometry)
    d3 = generate_drive(settings_for("synthetic_dense", duration_s=120, seed=4))
    assert not np.allclose(d3.ground_truth["x_m"].to_numpy(), d1.ground_truth["x_m"].to_numpy())


# ---- tables and the truth identity ------------------------------------------------------

def test_tables_follow_schemas(dense):
    s, d = dense
    OBSERVATIONS.validate(d.observations, where="test")
    GROUND_TRUTH.validate(d.ground_truth, where="test")
    ODOMETRY.validate(d.odometry, where="test")
    o = d.observations
    assert len(d.ground_truth) == len(d.odometry) == 120
    assert (o["nlos"] == -1).all() and o["true_nlos"].dtype == bool
    assert set(o["gnss"]) <= {"G", "C"}
    assert o["true_nlos"].any() and (~o["true_nlos"]).any()
    # sorted by epoch then satellite, one row per key
    assert not o.duplicated(["time_gps_s", "sv_id"]).any()
    assert (np.diff(o["time_gps_s"].to_numpy()) >= 0).all()


def test_true_error_is_pseudorange_minus_full_model(dense):
    s, d = dense
    o = d.observations.merge(d.ground_truth, on="time_gps_s").merge(d.receiver_clock,
                                                                     on="time_gps_s")
    rx = o[["x_m", "y_m", "z_m"]].to_numpy()
    sv = o[["x_sv_m", "y_sv_m", "z_sv_m"]].to_numpy()
    isb = o["gnss"].map(dict(s.isb_m)).to_numpy()
    model = (np.linalg.norm(sv - rx, axis=1) + sagnac_m(rx, sv) + o["clock_bias_m"].to_numpy()
             + isb - o["clock_sv_m"] + o["iono_m"] + o["tropo_m"])
    np.testing.assert_allclose(o["pseudorange_m"] - model, o["true_pr_error_m"], atol=1e-6)
    # LOS errors are small, NLOS errors are mostly positive extra paths
    los = ~o["true_nlos"]
    assert np.median(np.abs(o.loc[los, "true_pr_error_m"])) < 3.0
    assert np.median(o.loc[~los, "true_pr_error_m"]) > 0.0


def test_satellites_at_transmit_time_and_angles(dense):
    s, d = dense
    o = d.observations.merge(d.ground_truth, on="time_gps_s")
    const = build_constellations(s.constellations, seed=s.seed, clock_ref_gps_s=s.start_gps_s)
    idx = pd.Index(const.sv_id).get_indexer(o["sv_id"])
    rx = o[["x_m", "y_m", "z_m"]].to_numpy()
    sv = o[["x_sv_m", "y_sv_m", "z_sv_m"]].to_numpy()
    tau = (np.linalg.norm(sv - rx, axis=1) + sagnac_m(rx, sv)) / C_MPS
    assert np.all((tau > 0.064) & (tau < 0.14))
    p, _ = sv_position_ecef(const, o["time_gps_s"].to_numpy() - tau, idx)
    np.testing.assert_allclose(p, sv, atol=1e-3)
    el, az = elevation_azimuth(rx, sv)
    np.testing.assert_allclose(el, o["el_deg"], atol=1e-9)
    np.testing.assert_allclose(az, o["az_deg"], atol=1e-9)
    assert o["el_deg"].min() >= s.elevation_mask_deg


def test_atmosphere_from_the_preprocessing_models(dense):
    s, d = dense
    o = d.observations.merge(d.ground_truth, on="time_gps_s")
    lat, lon, h = ecef_to_geodetic(o[["x_m", "y_m", "z_m"]].to_numpy())
    el, az = np.radians(o["el_deg"].to_numpy()), np.radians(o["az_deg"].to_numpy())
    g = (o["gnss"] == "G").to_numpy()
    iono = klobuchar_iono_m(s.klobuchar_alpha, s.klobuchar_beta, lat[g], lon[g], el[g], az[g],
                            np.mod(o["time_gps_s"].to_numpy()[g], 604800.0))
    np.testing.assert_allclose(o["iono_m"].to_numpy()[g], iono, rtol=1e-12)
    c = ~g       # BeiDou B1I: the L1 delay scaled by (f_L1 / f_B1I)^2
    ic = klobuchar_iono_m(s.klobuchar_alpha, s.klobuchar_beta, lat[c], lon[c], el[c], az[c],
                          np.mod(o["time_gps_s"].to_numpy()[c], 604800.0), freq_hz=1561.098e6)
    np.testing.assert_allclose(o["iono_m"].to_numpy()[c], ic, rtol=1e-12)
    np.testing.assert_allclose(o["tropo_m"], saastamoinen_tropo_m(lat, h, el), rtol=1e-12)


def test_clock_jump_shows_in_pseudoranges_only_through_the_bias():
    s = settings_for("synthetic_dense", duration_s=40, seed=1, clock_bias0_m=0.5e-3 * C_MPS - 600.0,
                     clock_drift0_mps=64.0)
    d = generate_drive(s)
    assert d.report["clock_jumps"] == 1
    b = d.receiver_clock["clock_bias_m"].to_numpy()
    jump = np.diff(b)
    k = np.argmin(jump)
    assert jump[k] == pytest.approx(-1e-3 * C_MPS + 64.0, abs=5.0)
    assert np.all(np.abs(b) <= 0.5e-3 * C_MPS)


# ---- hand-built ray geometry ------------------------------------------------------------

def _canyon(h_east=15.0, h_west=60.0):
    # a north-south street canyon: receiver at x = 0, facades at x = +10 (east) and -10 (west)
    return city_from_boxes([(10.0, 30.0, -200.0, 200.0, h_east),
                            (-30.0, -10.0, -200.0, 200.0, h_west)], cell_m=12.0)


def test_satellite_behind_wall_is_blocked_and_reflects_off_opposite_facade():
    city = _canyon()
    o = np.array([[0.0, 0.0, 1.5]])
    u = _unit(30.0, 0.0)              # due east (city x) at 30 deg
    t = trace(city, o, u)
    # the ray meets the east wall at 10 m, 1.5 + 10 tan 30 = 7.27 m up: below the 15 m roof
    assert t.blocked[0] and t.hit_face[0] == 0 and t.hit_s_m[0] == pytest.approx(10.0)
    r = reflect(city, o, u)
    # mirror off the west facade (d = 10 m): extra = 2 d cos(el) = 20 cos 30 = 17.3205 m;
    # from the bounce point (x = -10, z = 7.27) the ray is at 7.27 + 20 tan 30 = 18.8 m over
    # the 15 m east roof: clear
    assert r.valid[0]
    assert r.extra_m[0] == pytest.approx(17.320508, abs=1e-6)
    np.testing.assert_allclose(r.arrival_dir[0], [-np.cos(np.radians(30)), 0.0, 0.5], atol=1e-12)
    # 60 deg off the facade normal: extra = 2 * 10 * cos 30 * cos 60 = 8.6603 m
    r60 = reflect(city, o, _unit(30.0, 60.0))
    assert r60.extra_m[0] == pytest.approx(8.660254, abs=1e-6)


def test_reflection_needs_a_clear_leg_to_the_satellite():
    city = _canyon(h_east=40.0)        # the bounce point 7.27 m up cannot see over 40 m
    o = np.array([[0.0, 0.0, 1.5]])
    u = _unit(30.0, 0.0)
    assert trace(city, o, u).blocked[0]
    assert not reflect(city, o, u).valid[0]
    # high satellite clears both roofs: LOS, and a roof edge far below gives no loss
    t = trace(city, o, _unit(80.0, 0.0))
    assert not t.blocked[0]
    assert knife_edge_loss_db(t.edge_v)[0] == 0.0


def test_reflection_off_walls_of_constant_y():
    # the same canyon turned to run east-west: facades at y = +10 (north) and y = -12 (south)
    city = city_from_boxes([(-200.0, 200.0, 10.0, 30.0, 15.0),
                            (-200.0, 200.0, -40.0, -12.0, 80.0)], cell_m=15.0)
    o = np.array([[5.0, 0.0, 2.0]])
    u = _unit(25.0, 90.0)             # due north
    assert trace(city, o, u).blocked[0]
    r = reflect(city, o, u)
    assert r.valid[0] and r.extra_m[0] == pytest.approx(2 * 12.0 * np.cos(np.radians(25)), abs=1e-6)


def test_knife_edge_loss_values():
    # ITU-R P.526: J(0) = 6.9 + 20 log10(1.004988 - 0.1) = 6.9 - 0.8671 = 6.0329 dB;
    # no loss below v = -0.78
    np.testing.assert_allclose(knife_edge_loss_db([0.0, -1.0]), [6.0329, 0.0], atol=1e-4)
    assert knife_edge_loss_db([2.0])[0] > knife_edge_loss_db([1.0])[0] > 6.0


def test_grid_walk_matches_brute_force(rng):
    city = build_city(5, 4, 50.0, 15.0, 25.0, 0.6, 5.0, 120.0, tall_fraction=0.2, cell_m=17.0,
                      seed=9)
    n = 3000
    o = np.column_stack([rng.uniform(-180, 180, n), rng.uniform(-150, 150, n), np.full(n, 1.5)])
    inside = ((o[:, None, 0] > city.xmin) & (o[:, None, 0] < city.xmax)
              & (o[:, None, 1] > city.ymin) & (o[:, None, 1] < city.ymax)).any(axis=1)
    o = o[~inside]
    el, az = np.radians(rng.uniform(3, 88, len(o))), rng.uniform(0, 2 * np.pi, len(o))
    u = np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    got = trace(city, o, u)
    hx, hy, te = u[:, 0] / np.cos(el), u[:, 1] / np.cos(el), np.tan(el)
    with np.errstate(divide="ignore", invalid="ignore"):
        ax1, ax2 = (city.xmin - o[:, :1]) / hx[:, None], (city.xmax - o[:, :1]) / hx[:, None]
        ay1, ay2 = (city.ymin - o[:, 1:2]) / hy[:, None], (city.ymax - o[:, 1:2]) / hy[:, None]
    s_in = np.maximum(np.minimum(ax1, ax2), np.minimum(ay1, ay2))
    s_out = np.minimum(np.maximum(ax1, ax2), np.maximum(ay1, ay2))
    z_in = 1.5 + np.maximum(s_in, 0) * te[:, None]
    hit = (s_in < s_out) & (s_out > 0) & (city.height - z_in > 0)
    np.testing.assert_array_equal(got.blocked, hit.any(axis=1))
    first = np.where(hit, np.maximum(s_in, 0), np.inf).min(axis=1)
    np.testing.assert_allclose(got.hit_s_m[got.blocked], first[got.blocked], rtol=1e-9)
    assert 0.2 < got.blocked.mean() < 0.9


# ---- orbits ------------------------------------------------------------------------------

def test_orbits_radii_geo_and_tst_sky():
    const = build_constellations(("G", "E", "C"), seed=0)
    p, _ = sv_position_ecef(const, np.array([[T_REF_GPS_S + 45874.0]]))
    r = np.linalg.norm(p[0], axis=1)
    np.testing.assert_allclose(r, const.a_m, rtol=0.03)
    geo = list(const.sv_id).index("C01")
    lat, lon, _ = ecef_to_geodetic(p[0, geo])
    assert np.degrees(lon) == pytest.approx(140.0, abs=1.0) and abs(np.degrees(lat)) < 1.0
    # the satellites the real Tsim Sha Tsui receiver tracked at 12:44:34 GPST, 2019-04-28
    # (G02 G05 G06 G12 G17 G19 C11 C28) are all above the horizon in this sky
    rx = np.array([-2419215.9, 5385498.6, 2405403.6])
    el, _ = elevation_azimuth(rx, p[0])
    up = {sv for sv, e in zip(const.sv_id, el) if e > 10.0}
    assert {"G02", "G05", "G06", "G12", "G17", "G19", "C11", "C28"} <= up


# ---- vehicle motion ------------------------------------------------------------------------

def test_route_stays_on_streets_and_odometry_matches_truth():
    s = settings_for("synthetic_dense", duration_s=240, rate_hz=10.0, seed=2)
    d = generate_drive(s)
    gt = d.ground_truth
    city = d.city
    ref = gt[["x_m", "y_m", "z_m"]].to_numpy()
    from gnss_outliers.features.geometry import geodetic_to_ecef
    origin = geodetic_to_ecef(np.radians(s.lat_deg), np.radians(s.lon_deg), s.h_m)[0]
    enu = ecef_to_enu(ref, origin)
    pc = enu @ city.enu_to_city().T
    inside = ((pc[:, None, 0] > city.xmin) & (pc[:, None, 0] < city.xmax)
              & (pc[:, None, 1] > city.ymin) & (pc[:, None, 1] < city.ymax)).any(axis=1)
    assert not inside.any()
    assert np.allclose(pc[:, 2], s.antenna_height_m, atol=0.05)
    v = np.linalg.norm(gt[["vx_mps", "vy_mps", "vz_mps"]].to_numpy(), axis=1)
    assert v.max() <= s.cruise_speed_mps + 1e-9 and (v < 0.05).any()     # stops happen
    # velocity is the derivative of position
    fd = np.diff(ref, axis=0) * s.rate_hz
    vm = 0.5 * (gt[["vx_mps", "vy_mps", "vz_mps"]].to_numpy()[1:]
                + gt[["vx_mps", "vy_mps", "vz_mps"]].to_numpy()[:-1])
    assert np.percentile(np.linalg.norm(fd - vm, axis=1), 99) < 0.3
    odo = d.odometry
    assert np.abs(odo["v_fwd_mps"] - v).mean() < 0.2
    # the yaw rate integrates to the heading change of the true velocity (turns left and
    # right alike; gyro bias 1 mrad/s and noise allow a few tenths of a radian)
    moving = np.flatnonzero(v > 1.0)
    a, b = moving[0], moving[-1]
    v_enu = gt[["vx_mps", "vy_mps", "vz_mps"]].to_numpy() @ enu_rotation(
        np.radians(s.lat_deg), np.radians(s.lon_deg)).T
    heading = np.unwrap(np.arctan2(v_enu[moving, 1], v_enu[moving, 0]))
    turned = np.sum(odo["yaw_rate_radps"].to_numpy()[a:b]) / s.rate_hz
    assert (np.abs(odo["yaw_rate_radps"]) > 0.3).any()
    assert turned == pytest.approx(heading[-1] - heading[0], abs=0.5)


def test_presets_order_of_urban_severity():
    frac = {}
    for p in PRESETS:
        d = generate_drive(settings_for(p, duration_s=150, seed=0))
        frac[p] = d.report["nlos_fraction"]
        assert d.report["n_observations"] == len(d.observations) > 0
    assert frac["synthetic_dense"] > frac["synthetic_suburban"] > frac["synthetic_open"]
    assert 0.25 < frac["synthetic_dense"] < 0.6 and frac["synthetic_open"] < 0.05


# ---- statistics and export --------------------------------------------------------------

def test_drive_statistics_by_hand():
    o = pd.DataFrame({"time_gps_s": [0.0, 0.0, 1.0, 1.0, 1.0],
                      "sv_id": ["G01", "C01", "G01", "G02", "C01"],
                      "gnss": ["G", "C", "G", "G", "C"],
                      "cn0_dbhz": [42.0, 18.0, 41.0, 22.0, 17.0],
                      "true_nlos": [False, True, False, True, True],
                      "true_pr_error_m": [1.0, -40.0, 2.0, 12.0, 60.0]})
    st = drive_statistics(o)
    assert st["n_epochs"] == 2 and st["sats_per_epoch_mean"] == 2.5
    assert st["nlos_fraction"] == pytest.approx(0.6)
    assert st["frac_abs_error_gt_10m"] == pytest.approx(0.6)
    assert st["frac_abs_error_gt_30m"] == pytest.approx(0.4)
    assert st["frac_abs_error_gt_50m"] == pytest.approx(0.2)
    assert st["cn0_los"]["median"] == pytest.approx(41.5)
    assert st["abs_error_by_cn0"]["15-20"]["mean_abs_error_m"] == pytest.approx(50.0)
    assert st["sats_per_epoch_G"] == pytest.approx(1.5)


def test_export_rinex_round_trip(tmp_path, dense):
    s, d = dense
    obs_path = tmp_path / "syn.obs"
    export_rinex(d, obs_path)
    text = obs_path.read_text()
    assert "OBSERVATION DATA" in text.splitlines()[0] and "END OF HEADER" in text
    body = text.split("END OF HEADER")[1].splitlines()[1:]
    epochs = [ln for ln in body if ln.startswith(">")]
    assert len(epochs) == d.observations["time_gps_s"].nunique()
    first = d.observations[d.observations["time_gps_s"] == d.observations["time_gps_s"].min()]
    n0 = int(epochs[0][32:35])
    assert n0 == len(first)
    row = body[1]
    sv = row[:3].replace(" ", "0")
    pr = float(row[3:17])
    want = first.set_index("sv_id").loc[sv, "pseudorange_m"]
    assert pr == pytest.approx(want, abs=1e-3)


def test_rinex_files_read_back_through_the_package_readers(tmp_path):
    from gnss_outliers.features.ephemeris import satellite_states
    from gnss_outliers.features.readers.rinex_nav import read_rinex_nav
    from gnss_outliers.features.readers.rinex_obs import read_rinex_obs

    s = settings_for("synthetic_suburban", duration_s=30, seed=1)
    d = generate_drive(s)
    export_rinex(d, tmp_path / "s.obs", tmp_path / "s.nav")
    ro = read_rinex_obs(tmp_path / "s.obs").table
    o = d.observations
    m = o.merge(ro, on=["time_gps_s", "sv_id"], suffixes=("", "_rx"))
    assert len(m) == len(o)
    np.testing.assert_allclose(m["pseudorange_m_rx"], m["pseudorange_m"], atol=1e-3)
    np.testing.assert_allclose(m["cn0_dbhz_rx"], m["cn0_dbhz"], atol=1e-3)
    nav = read_rinex_nav(tmp_path / "s.nav")
    assert nav.iono["GPSA"] == pytest.approx(list(s.klobuchar_alpha), rel=1e-3)
    g = o.merge(d.ground_truth, on="time_gps_s")
    rx = g[["x_m", "y_m", "z_m"]].to_numpy()
    sv = g[["x_sv_m", "y_sv_m", "z_sv_m"]].to_numpy()
    t_tx = g["time_gps_s"].to_numpy() - (np.linalg.norm(sv - rx, axis=1) + sagnac_m(rx, sv)) / C_MPS
    assert g["sv_id"].isin(["C01", "C02", "C03", "C04", "C05"]).any()
    pos, _, clk = satellite_states(nav, g["sv_id"].to_numpy(), t_tx)
    # every system incl. BeiDou GEO (its own broadcast frame) within a few mm
    np.testing.assert_allclose(pos, sv, atol=0.01)
    np.testing.assert_allclose(clk * C_MPS, g["clock_sv_m"], atol=0.01)


def test_closed_streets_are_built_over_and_never_driven():
    s = settings_for("synthetic_dense", duration_s=200, seed=4, closed_street_fraction=0.3)
    d = generate_drive(s)
    city = d.city
    assert len(city.closed_edges) > 0
    (i, j), (k, l) = sorted(city.closed_edges)[0]
    # the middle of a closed segment lies inside a building
    mx = 0.5 * (city.street_x_m[i] + city.street_x_m[k])
    my = 0.5 * (city.street_y_m[j] + city.street_y_m[l])
    assert ((mx > city.xmin) & (mx < city.xmax) & (my > city.ymin) & (my < city.ymax)).any()
    from gnss_outliers.features.geometry import geodetic_to_ecef
    origin = geodetic_to_ecef(np.radians(s.lat_deg), np.radians(s.lon_deg), s.h_m)[0]
    enu = ecef_to_enu(d.ground_truth[["x_m", "y_m", "z_m"]].to_numpy(), origin)
    pc = enu @ city.enu_to_city().T
    inside = ((pc[:, None, 0] > city.xmin) & (pc[:, None, 0] < city.xmax)
              & (pc[:, None, 1] > city.ymin) & (pc[:, None, 1] < city.ymax)).any(axis=1)
    assert not inside.any()
