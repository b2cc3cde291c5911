"""The smartLoc raw export: RXM-RAWX labels, NAV-POSLLH truth, odometry, and joining the
labels onto RINEX and libRSF observations of the drive (hand-written rows and the real files)."""

import numpy as np
import pandas as pd
import pytest

from gnss_outliers.features.errors import InputFileError
from gnss_outliers.features.ingest import IngestSettings
from gnss_outliers.features.preprocess import PreprocessSettings
from gnss_outliers.features.readers import reader_spec
from gnss_outliers.features.readers.smartloc_raw import (match_labels, read_odometry, read_posllh,
                                                         read_rawx)

WEEK = 1900
RAWX_HDR = '"","time","GNSS_ID","SV_ID","C","C_std","L","L_std","D","D_std","S","NLOS"\n'


def _rawx_row(n=1, tow="126641.499999971", gnss='"GPS"', sv="12", pr="19834597.8712713",
              cn0="50", nlos="0"):
    return (f'"{n}",{tow},{gnss},{sv},{pr},0.32,104231506.046821,0.004,222.1658,0.128,'
            f"{cn0},{nlos}\n")


def _write(tmp_path, text, name="RXM-RAWX_CLEANED.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_rawx_rows(tmp_path):
    rows = [_rawx_row(1, sv="12"), _rawx_row(2, gnss='"Glonass"', sv="20", nlos="1"),
            _rawx_row(3, gnss='"SBAS"', sv="120"), _rawx_row(4, gnss='"Glonass"', sv="255")]
    obs = read_rawx(_write(tmp_path, RAWX_HDR + "".join(rows)), WEEK)
    assert list(obs["sv_id"]) == ["G12", "R20", "S20"]
    assert list(obs["nlos"]) == [0, 1, 0] and obs["nlos"].dtype == np.int8
    assert obs["time_gps_s"].iloc[0] == WEEK * 604800 + 126641.5     # rounded to the ms
    assert obs["pr_var_m2"].iloc[0] == pytest.approx(0.32 ** 2)
    assert obs.attrs["report"] == {"unknown_glonass_slot": 1}


def test_rawx_field_count_and_stray_quote_name_the_line(tmp_path):
    rows = [_rawx_row(k, sv=str(s)) for k, s in ((1, 12), (2, 15), (3, 17))]
    extra = rows[:1] + [rows[1].rstrip("\n") + ",x\n"] + rows[2:]
    with pytest.raises(InputFileError, match="line has 13 fields, the header 12") as e:
        read_rawx(_write(tmp_path, RAWX_HDR + "".join(extra)), WEEK)
    assert e.value.line == 3 and e.value.path.endswith("RXM-RAWX_CLEANED.csv")
    short = rows[:2] + [rows[2].rsplit(",", 1)[0] + "\n"]
    with pytest.raises(InputFileError, match="line has 11 fields") as e:
        read_rawx(_write(tmp_path, RAWX_HDR + "".join(short)), WEEK)
    assert e.value.line == 4
    # a stray quote must not join the following lines into one field
    quoted = rows[:1] + [rows[1].replace('"GPS"', '"G"PS"')] + rows[2:]
    with pytest.raises(InputFileError, match="unknown GNSS_ID") as e:
        read_rawx(_write(tmp_path, RAWX_HDR + "".join(quoted)), WEEK)
    assert e.value.line == 3


def test_rawx_wrong_columns_name_the_field(tmp_path):
    with pytest.raises(InputFileError, match="no column for 'NLOS'") as e:
        read_rawx(_write(tmp_path, RAWX_HDR.replace('"NLOS"', '"LOS"') + _rawx_row()), WEEK)
    assert e.value.line == 1 and e.value.field == "NLOS"


def test_rawx_duplicates_are_counted(tmp_path):
    rows = [_rawx_row(1, sv="12"), _rawx_row(2, sv="15"), _rawx_row(3, sv="12", pr="1.0"),
            _rawx_row(4, tow="126641.7", sv="12")]
    obs = read_rawx(_write(tmp_path, RAWX_HDR + "".join(rows)), WEEK)
    assert obs.attrs["report"] == {"duplicate_observations": 1} and len(obs) == 3
    first = obs[(obs["sv_id"] == "G12") & (obs["time_gps_s"] == WEEK * 604800 + 126641.5)]
    assert first["pseudorange_m"].tolist() == [19834597.8712713]      # the first one is kept


def test_rawx_bad_values_name_the_line(tmp_path):
    for kw, what in ((dict(sv="12.5"), "integer"), (dict(sv="1e30"), "out of range"),
                     (dict(nlos="2"), "NLOS label"), (dict(nlos="#"), "NLOS label"),
                     (dict(pr="inf"), "finite"), (dict(tow="604800.5"), "time of week"),
                     (dict(gnss='"IRNSS"'), "unknown GNSS_ID")):
        rows = [_rawx_row(1, sv="15"), _rawx_row(2, **{"sv": "12", **kw})]
        with pytest.raises(InputFileError, match=what) as e:
            read_rawx(_write(tmp_path, RAWX_HDR + "".join(rows)), WEEK)
        assert e.value.line == 3, what


POSLLH_HDR = ("GPSWeek [weeks];GPSSecondsOfWeek [s];Longitude (GT Lon) [deg];"
              "Latitude (GT Lat) [deg];Height above ellipsoid (GT Height) [m]\n")


def test_posllh_truth_and_bad_height(tmp_path):
    rows = "1900;126641.5;13.3736577;52.5045602;76.0\n1900;126641.7;13.3736628;52.5045700;76.01\n"
    gt = read_posllh(_write(tmp_path, POSLLH_HDR + rows, "NAV-POSLLH.csv"))
    assert len(gt) == 2 and np.linalg.norm(gt[["x_m", "y_m", "z_m"]].iloc[0]) == \
        pytest.approx(6364.1e3, abs=2e3)
    bad = rows + "1900;126641.9;13.37366;52.50457;6.6e290\n"
    with pytest.raises(InputFileError, match="height out of range") as e:
        read_posllh(_write(tmp_path, POSLLH_HDR + bad, "NAV-POSLLH.csv"))
    assert e.value.line == 4
    with pytest.raises(InputFileError, match="no column for 'GT Height'"):
        read_posllh(_write(tmp_path, POSLLH_HDR.replace("GT Height", "Hgt") + rows,
                           "NAV-POSLLH.csv"))


def test_odometry_pairs_speed_and_yaw_rate(tmp_path):
    v = _write(tmp_path, "GPSWeek [weeks];GPSSecondsOfWeek [s];Velocity [meter/second]\n"
               "1900;126638.68;3.19\n1900;126638.70;3.20\n1900;126638.72;3.21\n", "VELOCITY.csv")
    w = _write(tmp_path, "GPSWeek [weeks];GPSSecondsOfWeek [s];Yaw-Rate [rad/s]\n"
               "1900;126638.68;-0.24\n1900;126638.70;-0.25\n", "YAWRATE.csv")
    od = read_odometry(v, w, 0.05, 0.002)
    # the third speed has no yaw rate within 10 ms: dropped
    assert od["yaw_rate_radps"].tolist() == [-0.24, -0.25] and od["v_fwd_mps"].tolist() == \
        [3.19, 3.20]
    assert od["var_v_fwd_m2ps2"].iloc[0] == pytest.approx(0.0025)


def _obs(times, svs, prs):
    return pd.DataFrame({"time_gps_s": times, "sv_id": np.array(svs, dtype=object),
                         "pseudorange_m": prs})


def test_match_labels_by_time_satellite_and_pseudorange(tmp_path):
    t = WEEK * 604800 + 126641.7
    labels = _obs([t, t, t + 0.2], ["G12", "R20", "G12"], [2.0e7, 2.1e7, 2.0e7 + 5])
    labels["nlos"] = np.array([0, 1, 1], dtype=np.int8)
    obs = _obs([t + 1e-4, t, t + 0.2, t + 0.4], ["G12", "R20", "G12", "G12"],
               [2.0e7, 2.1e7, 2.0e7 + 50, 2.0e7])
    out, rep = match_labels(obs, labels, tmp_path / "labels.csv")
    assert list(out["nlos"]) == [0, 1, -1, -1]        # a changed pseudorange is not the same
    assert rep["labelled"] == 2 and rep["label_pseudorange_mismatch"] == 1
    other = labels.assign(time_gps_s=labels["time_gps_s"] + 86400.0)
    with pytest.raises(InputFileError, match="labels of another drive") as e:
        match_labels(obs, other, tmp_path / "labels.csv")
    assert e.value.path.endswith("labels.csv")


@pytest.mark.real_data
def test_real_rawx_table(berlin_dir):
    obs = read_rawx(berlin_dir / "raw_full" / "RXM-RAWX_CLEANED.csv", WEEK)
    assert len(obs) == 21305 and int((obs["nlos"] == 1).sum()) == 10291
    assert set(obs["gnss"]) == {"G", "R", "S"}
    assert obs["time_gps_s"].min() == WEEK * 604800 + 126641.5


@pytest.mark.real_data
def test_berlin_from_raw_rinex(berlin_dir):
    """The catalog reader on the raw files: every GPS/GLONASS measurement above the mask
    carries its city-model label, and the raw-RINEX WLS beats the libRSF-file WLS (28 m)."""
    d = berlin_dir
    files = {"obs": d / "rinex" / "Berlin_Potsdamer_Platz.obs",
             "nav": [d / "rinex" / "brdc1580.16n", d / "rinex" / "brdc1580.16g"],
             "ground_truth": d / "raw_full" / "NAV-POSLLH.csv",
             "velocity": d / "raw_full" / "VELOCITY.csv",
             "yaw_rate": d / "raw_full" / "YAWRATE.csv",
             "labels": d / "raw_full" / "RXM-RAWX_CLEANED.csv"}
    spec = reader_spec("smartloc_raw")
    r = spec.load()(files, spec.resolve_options({}), IngestSettings(
        preprocess=PreprocessSettings(constellations=("G", "R"))))
    o = r.observations
    assert len(o) >= 19000 and (o["nlos"] >= 0).mean() >= 0.95
    assert 0.40 <= (o["nlos"] == 1).mean() <= 0.56
    assert set(o["gnss"]) == {"G", "R"} and r.report["labels"]["label_pseudorange_mismatch"] == 0
    w = r.report["wls_summary"]
    assert w["wls_availability"] >= 0.99 and w["wls_2d_mean_m"] < 25.0
    assert len(r.odometry) > 14000 and r.odometry["v_fwd_mps"].max() < 20.0
