"""GLONASS broadcast orbits: the ICD's worked example, an independent integrator, the clock,
the FDMA channels, and the real Berlin navigation files against the SP3 precise orbits and
the libRSF file's elevations."""

import numpy as np
import pandas as pd
import pytest
from scipy.integrate import solve_ivp

from gnss_outliers.features.constants import C_MPS
from gnss_outliers.features.ephemeris import consistent_glonass_records, satellite_states
from gnss_outliers.features.errors import InputFileError
from gnss_outliers.features.glonass import (glonass_acceleration, glonass_clock_s,
                                            glonass_g1_hz, integrate_glonass)
from gnss_outliers.features.ingest import IngestSettings
from gnss_outliers.features.preprocess import PreprocessSettings
from gnss_outliers.features.readers import reader_spec
from gnss_outliers.features.readers.librsf import read_librsf_input
from gnss_outliers.features.readers.rinex_nav import read_rinex_nav
from gnss_outliers.features.readers.sp3 import interpolate_sp3, read_sp3

# ICD GLONASS CDMA (2016), Appendix J: the state at t_b = 11700 s and the result at 12300 s
ICD_STATE = np.array([7003.008789e3, -12206.626953e3, 21280.765625e3,
                      0.7835417e3, 2.8042530e3, 1.3525150e3])
ICD_ACC = np.array([0.0, 1.7e-6, -5.41e-6])                     # m/s^2
ICD_RESULT_POS = np.array([7523.174853e3, -10506.962176e3, 21999.239866e3])
ICD_RESULT_VEL = np.array([0.95012609e3, 2.85568710e3, 1.04068137e3])


def test_icd_worked_example():
    """The ICD's result of the simplified algorithm is reproduced to 1.1 cm and 4e-5 m/s
    when the lunisolar terms are left out (the ICD figures leave them out: with them every
    implementation lands 1 m off); the lunisolar terms then add exactly a t^2 / 2."""
    plain = integrate_glonass(ICD_STATE[None], np.zeros((1, 3)), 600.0)[0]
    assert np.linalg.norm(plain[:3] - ICD_RESULT_POS) < 0.02
    assert np.linalg.norm(plain[3:] - ICD_RESULT_VEL) < 1e-4
    full = integrate_glonass(ICD_STATE[None], ICD_ACC[None], 600.0)[0]
    np.testing.assert_allclose(full[:3] - plain[:3], 0.5 * ICD_ACC * 600.0 ** 2, atol=0.01)
    np.testing.assert_allclose(full[3:] - plain[3:], ICD_ACC * 600.0, atol=1e-4)


def test_rk4_steps_match_an_independent_integrator():
    """60-s RK4 steps against an adaptive 8th-order integrator at 1e-13 tolerance, forwards
    and backwards over the 15 minutes an ephemeris serves."""
    for dt in (900.0, -900.0, 37.5):
        sol = solve_ivp(lambda t, y: glonass_acceleration(y[None], ICD_ACC[None])[0],
                        (0.0, dt), ICD_STATE, method="DOP853", rtol=1e-13, atol=1e-7)
        ours = integrate_glonass(ICD_STATE[None], ICD_ACC[None], dt)[0]
        assert np.linalg.norm(ours[:3] - sol.y[:3, -1]) < 2e-3
        assert np.linalg.norm(ours[3:] - sol.y[3:, -1]) < 1e-5
    # zero interval: the state itself
    np.testing.assert_array_equal(integrate_glonass(ICD_STATE[None], ICD_ACC[None], 0.0)[0],
                                  ICD_STATE)


def test_clock_and_channels():
    # -tau_n + gamma_n (t - t_b): RINEX gives -tau_n and +gamma_n
    assert glonass_clock_s(-1.428e-4, 1.8e-12, 600.0) == pytest.approx(-1.428e-4 + 1.08e-9)
    np.testing.assert_allclose(glonass_g1_hz([-7, 0, 1, 6]),
                               [1598.0625e6, 1602.0e6, 1602.5625e6, 1605.375e6])


def test_records_under_a_wrong_epoch_are_found():
    a = integrate_glonass(ICD_STATE[None], ICD_ACC[None], 1800.0)[0]
    states = np.stack([ICD_STATE, a, a])
    table = pd.DataFrame(states, columns=["x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps"])
    table[["ax_mps2", "ay_mps2", "az_mps2"]] = np.tile(ICD_ACC, (3, 1))
    table["sv_id"] = "R06"
    # the third record repeats the second's state 17 s later (as merged broadcast files do)
    table["toe_gps_s"] = [0.0, 1800.0, 1817.0]
    assert list(consistent_glonass_records(table)) == [True, True, False]


def _glonass_nav_text(channel=" 0.100000000000D+01", x="-0.655342626953D+04"):
    hdr = ("     2.01           GLONASS NAV DATA                        RINEX VERSION / TYPE\n"
           "    17                                                      LEAP SECONDS        \n"
           "                                                            END OF HEADER       \n")
    rec = (" 1 16  6  6  0 15  0.0-0.142809003591D-03 0.000000000000D+00 0.300000000000D+02\n"
           f"   {x}-0.518354415894D+00-0.931322574616D-09 0.000000000000D+00\n"
           f"    0.226091289062D+05 0.124916648865D+01-0.279396772385D-08{channel}\n"
           "    0.985101660156D+04-0.321309471130D+01 0.000000000000D+00 0.000000000000D+00\n")
    return hdr + rec


def test_rinex2_glonass_record(tmp_path):
    p = tmp_path / "x.16g"
    p.write_text(_glonass_nav_text())
    g = read_rinex_nav(p).glonass.iloc[0]
    assert g["sv_id"] == "R01" and g["channel"] == 1 and g["healthy"]
    # t_b 00:15:00 UTC + 17 leap seconds
    assert g["toe_gps_s"] == 1900 * 604800 + 86400 + 15 * 60 + 17
    assert g["x_m"] == pytest.approx(-6553426.26953) and g["clock_bias_s"] == -1.42809003591e-4
    assert g["ay_mps2"] == pytest.approx(-2.79396772385e-6)
    for bad, what in ((dict(channel=" 0.150000000000D+01"), "frequency number"),
                      (dict(x="-0.65534262X953D+04"), "unreadable number"),
                      (dict(x="-0.655342626953D+06"), "no GLONASS orbit")):
        p.write_text(_glonass_nav_text(**bad))
        with pytest.raises(InputFileError, match=what) as e:
            read_rinex_nav(p)
        assert e.value.line in (5, 6) and e.value.path.endswith("x.16g")
    p.write_text(_glonass_nav_text().rsplit("\n", 2)[0] + "\n")
    with pytest.raises(InputFileError, match="cut short"):
        read_rinex_nav(p)


@pytest.fixture(scope="module")
def berlin_nav(berlin_dir):
    d = berlin_dir / "rinex"
    return read_rinex_nav([d / "brdc1580.16n", d / "brdc1580.16g"])


@pytest.mark.real_data
def test_rinex2_and_rinex3_navigation_agree(berlin_nav, berlin_dir):
    v3 = read_rinex_nav(berlin_dir / "rinex" / "BRDC00WRD_U_20161580000_01D_MN.rnx")
    a = berlin_nav.glonass.set_index(["sv_id", "toe_gps_s"])
    b = v3.glonass.set_index(["sv_id", "toe_gps_s"])
    common = a.index.intersection(b.index)
    assert len(common) > 400          # same t_b: RINEX 3 (no LEAP SECONDS line) took the table's
    assert (a.loc[common, "channel"] == b.loc[common, "channel"]).all()
    assert np.abs(a.loc[common, "x_m"] - b.loc[common, "x_m"]).max() < 0.01
    assert berlin_nav.report == {"inconsistent_records": 9}     # 8 GLONASS, one stray G14


@pytest.mark.real_data
def test_broadcast_against_precise_orbits(berlin_nav, berlin_dir):
    """Over the drive (5 min) and over the whole day: metres, not kilometres."""
    sp3 = read_sp3(berlin_dir / "rinex" / "gbm19001.sp3")
    t_drive = 1900 * 604800 + 126641.7 + np.arange(0.0, 290.0, 10.0)
    t_day = 1900 * 604800 + 86400 + np.arange(0.0, 86400.0, 900.0)
    for letter, drive_max, day_max in (("G", 3.0, 4.0), ("R", 7.0, 8.0)):
        for times, limit in ((t_drive, drive_max), (t_day, day_max)):
            rms = []
            for sv in sorted(s for s in sp3.table["sv_id"].unique() if s[0] == letter):
                q = np.full(len(times), sv, dtype=object)
                pb, _, _ = satellite_states(berlin_nav, q, times)
                e = np.linalg.norm(pb - interpolate_sp3(sp3, q, times), axis=1)
                if np.isfinite(e).any():
                    rms.append(np.sqrt(np.nanmean(e ** 2)))
            assert len(rms) >= 20 and max(rms) < limit, (letter, max(rms))
    # GLONASS clocks: the broadcast -tau_n + gamma_n dt against the SP3 clocks, after the
    # common GLONASS-GPS time offset
    tab = sp3.table[(sp3.table["time_gps_s"] >= t_drive[0] - 300) & (sp3.table["sv_id"].str[0] == "R")
                    & (sp3.table["time_gps_s"] <= t_drive[-1] + 300)]
    _, _, clk = satellite_states(berlin_nav, tab["sv_id"].to_numpy(), tab["time_gps_s"].to_numpy())
    d = C_MPS * (clk - tab["clock_s"].to_numpy())
    assert np.nanstd(d) < 5.0


@pytest.mark.real_data
def test_elevations_agree_with_the_librsf_file(berlin_dir):
    """The raw-RINEX path's elevations of GPS and GLONASS satellites against the libRSF file's
    elevation column for the same satellite and time."""
    spec = reader_spec("smartloc_raw")
    files = {"obs": berlin_dir / "rinex" / "Berlin_Potsdamer_Platz.obs",
             "nav": [berlin_dir / "rinex" / "brdc1580.16n", berlin_dir / "rinex" / "brdc1580.16g"],
             "ground_truth": berlin_dir / "raw_full" / "NAV-POSLLH.csv",
             "velocity": berlin_dir / "raw_full" / "VELOCITY.csv",
             "yaw_rate": berlin_dir / "raw_full" / "YAWRATE.csv"}
    r = spec.load()(files, spec.resolve_options({}), IngestSettings(
        preprocess=PreprocessSettings(constellations=("G", "R"))))
    lib, _ = read_librsf_input(berlin_dir / "librsf" / "Berlin_Potsdamer_Platz_Input.txt",
                               1900 * 604800 + 126641.7, rx_xyz=(3783000.0, 899000.0, 5036000.0))
    m = r.observations.merge(lib, on=["time_gps_s", "sv_id"], suffixes=("", "_lib"))
    for letter in "GR":
        d = (m["el_deg"] - m["el_deg_lib"])[m["gnss"] == letter]
        assert len(d) > 5000 and d.abs().max() < 0.01, letter


@pytest.mark.real_data
def test_queries_select_and_step_as_fresh_lookups_with_glonass(berlin_nav):
    """GPS, Galileo, BeiDou and GLONASS queries: SatelliteQueries selects as
    select_ephemeris and, at times moved by a transmit time's worth, gives
    satellite_states' values."""
    from gnss_outliers.features.ephemeris import SatelliteQueries, select_ephemeris
    rng = np.random.default_rng(11)
    tabs = (berlin_nav.kepler_records, berlin_nav.glonass_records)
    ids = sorted(set(tabs[0]["sv_id"].tolist()) | set(tabs[1]["sv_id"].tolist()))
    toe = np.concatenate([tabs[0]["toe_gps_s"], tabs[1]["toe_gps_s"]])
    sv = np.array(rng.choice(ids, 3000))
    t = np.concatenate([rng.uniform(toe.min() - 3600, toe.max() + 3600, 2500),
                        rng.choice(toe, 500)])
    q = SatelliteQueries(berlin_nav, sv, t)
    assert np.array_equal(q.idx, select_ephemeris(berlin_nav, sv, t))
    t2 = t - 0.07
    for got, want in zip(q.evaluate(t2), satellite_states(berlin_nav, sv, t2)):
        assert np.array_equal(got, want, equal_nan=True)
