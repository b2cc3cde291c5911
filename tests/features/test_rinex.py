"""RINEX observation and navigation readers on the real TST files."""

import numpy as np
import pytest

from gnss_outliers.features.readers.rinex_nav import read_rinex_nav
from gnss_outliers.features.readers.rinex_obs import read_rinex_obs
from gnss_outliers.features.timescales import calendar_to_gps_s

OBS = "COM3_190428_124409.obs"


def test_calendar_to_gps_s():
    assert calendar_to_gps_s(1980, 1, 6, 0, 0, 0.0) == 0.0
    # 2019-04-28 is the Sunday starting GPS week 2051
    assert calendar_to_gps_s(2019, 4, 28, 0, 0, 0.0) == 2051 * 604800.0
    assert calendar_to_gps_s(2000, 3, 1, 12, 0, 0.5) - calendar_to_gps_s(2000, 2, 28, 12, 0, 0.5) \
        == 2 * 86400.0


@pytest.mark.real_data
def test_tst_observations(tst_dir):
    r = read_rinex_obs(tst_dir / OBS)
    t = r.table
    assert r.header["version"] == pytest.approx(3.03)
    assert r.header["time_system"] == "GPS"
    assert r.header["obs_types"]["C"][0] == "C2I"
    assert t["time_gps_s"].nunique() == 1760
    # first epoch 12:44:33.997 GPST, no leap-second shift
    assert t["time_gps_s"].min() == pytest.approx(2051 * 604800 + 12 * 3600 + 44 * 60 + 33.997)
    first = t[t["time_gps_s"] == t["time_gps_s"].min()].set_index("sv_id")
    assert first.loc["G02", "pseudorange_m"] == pytest.approx(21600712.022)
    assert first.loc["G02", "cn0_dbhz"] == 27.0 and first.loc["C28", "doppler_hz"] == 1714.910
    assert np.isnan(first.loc["G19", "carrier_cyc"])      # blank value with only LLI/SSI
    assert set(t["gnss"]) == {"G", "C"}
    assert not t.duplicated(["time_gps_s", "sv_id"]).any()
    only_c = read_rinex_obs(tst_dir / OBS, constellations=["C"])
    assert set(only_c.table["gnss"]) == {"C"} and only_c.report["not_requested"] > 0


@pytest.mark.real_data
def test_tst_navigation(tst_dir):
    nav = read_rinex_nav([tst_dir / "hksc1180.19n", tst_dir / "hksc1180.19b"])
    tab = nav.table
    assert set(tab["gnss"]) == {"G", "C"}
    assert nav.iono["GPSA"][0] == pytest.approx(9.3132e-09)
    assert nav.iono["BDSB"][3] == pytest.approx(-7.4056e06)
    c01 = tab[tab["sv_id"] == "C01"].iloc[0]
    # BDT epoch 2019-04-27 23:00:00 -> GPST + 14 s; toe 601200 s of BDT week 694
    assert c01["toc_gps_s"] == pytest.approx(calendar_to_gps_s(2019, 4, 27, 23, 0, 0) + 14)
    assert c01["toe_gps_s"] == pytest.approx((694 + 1356) * 604800 + 601200 + 14)
    assert c01["tgd_s"] == pytest.approx(1.420000028673e-08)
    g01 = tab[tab["sv_id"] == "G01"].iloc[0]
    assert g01["toe_gps_s"] == pytest.approx(2050 * 604800 + 561600)
    assert g01["af0"] == pytest.approx(-3.328546881676e-06)
