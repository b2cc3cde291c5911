"""libRSF reader on the Berlin drive; the smartLoc raw labels joined onto it and their time
offset."""

import numpy as np
import pytest

from gnss_outliers.features.readers.librsf import librsf_sv_id, read_librsf_gt, read_librsf_input
from gnss_outliers.features.errors import InputFileError
from gnss_outliers.features.readers.smartloc_raw import (estimate_time_offset,
                                                         join_smartloc_labels, read_rawx)
from gnss_outliers.features.wls import solve_wls, wls_summary

T0 = 1900 * 604800 + 126641.5


def test_sv_id_mapping():
    assert list(librsf_sv_id(np.array([12, 302, 120]), np.array([1, 4, 2]))) == \
        ["G12", "R02", "S20"]


@pytest.fixture(scope="module")
def berlin(berlin_dir):
    obs, odo = read_librsf_input(berlin_dir / "librsf" / "Berlin_Potsdamer_Platz_Input.txt", T0)
    gt = read_librsf_gt(berlin_dir / "librsf" / "Berlin_Potsdamer_Platz_GT.txt", T0)
    return obs, odo, gt


@pytest.mark.real_data
def test_berlin_tables(berlin):
    obs, odo, gt = berlin
    assert len(obs) == 20038 and set(obs["gnss"]) == {"G", "R"}
    assert len(odo) == 1372 and len(gt) == 1372
    assert obs["time_gps_s"].min() == T0
    assert (obs[["clock_sv_m", "iono_m", "tropo_m"]] == 0).all().all()
    assert obs["az_deg"].between(0, 360).all()
    assert odo["v_fwd_mps"].iloc[0] == pytest.approx(5.85)
    assert odo["yaw_rate_radps"].iloc[0] == pytest.approx(-0.0059341194567807)
    assert odo["var_yaw_rate_rad2ps2"].iloc[0] == pytest.approx(4e-6)
    assert set(np.round(np.diff(gt["time_gps_s"]), 1)) <= {0.2, 0.3}


@pytest.mark.real_data
def test_berlin_wls(berlin):
    obs, _, gt = berlin
    wls, _ = solve_wls(obs)
    s = wls_summary(wls, gt)
    assert s["wls_availability"] == 1.0
    assert 15.0 < s["wls_2d_mean_m"] < 35.0          # peer per-epoch WLS: 29.4 m


@pytest.mark.real_data
def test_label_join_finds_offset(berlin, berlin_dir):
    """libRSF t = 0 is TOW 126641.7 (the catalog's t0): with T0 = 126641.5 the raw labels of
    the whole drive pair with every libRSF pseudorange at +0.2 s, and at no other lag."""
    obs, _, _ = berlin
    raw = read_rawx(berlin_dir / "raw_full" / "RXM-RAWX_CLEANED.csv", 1900)
    off, det = estimate_time_offset(obs, raw)
    assert off == pytest.approx(0.2) and det["median_std_m"] < 0.5
    # the other candidate lags are far worse: the match is unambiguous
    assert sorted(det["scores"].values())[1] > 5 * det["median_std_m"]
    j = join_smartloc_labels(obs, raw, "labels.csv")
    assert len(j) == len(obs) and j.attrs["label_time_offset_s"] == pytest.approx(0.2)
    assert (j["nlos"] >= 0).all() and 0.45 < (j["nlos"] == 1).mean() < 0.56
    # the labels of another drive pair with nothing
    other = raw.assign(time_gps_s=raw["time_gps_s"] + 3600.0)
    with pytest.raises(InputFileError, match="labels of another drive") as e:
        join_smartloc_labels(obs, other, "other.csv")
    assert e.value.path == "other.csv"
