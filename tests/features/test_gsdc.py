"""GSDC 2021 truth and its SPAN source (hand-written rows and the real Pixel 5 drive)."""

import numpy as np
import pytest

from gnss_outliers.features.errors import InputFileError
from gnss_outliers.features.geometry import ecef_to_geodetic
from gnss_outliers.features.ingest import IngestSettings
from gnss_outliers.features.preprocess import PreprocessSettings
from gnss_outliers.features.readers import reader_spec
from gnss_outliers.features.readers.gsdc import height_check, read_gsdc_truth, read_span_gga

TRUTH_HDR = ("collectionName,phoneName,millisSinceGpsEpoch,latDeg,lngDeg,"
             "heightAboveWgs84EllipsoidM,timeSinceFirstFixSeconds,hDop,vDop,speedMps,"
             "courseDegree\n")


def _truth_row(ms=1303683562430, lat="37.3958422483", h="58.31"):
    return f"2021-04-28-US-MTV-1,Pixel5,{ms},{lat},-122.1029571933,{h},252.43,2.10,0.00,0.00,301.00\n"


def _write(tmp_path, text, name):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_truth_and_span_height(tmp_path):
    truth = read_gsdc_truth(_write(tmp_path, TRUTH_HDR + _truth_row() + _truth_row(
        ms=1303683563430), "ground_truth.csv"))
    assert list(truth["time_gps_s"]) == [1303683562.43, 1303683563.43]
    lat, lon, h = ecef_to_geodetic(truth[["x_m", "y_m", "z_m"]].to_numpy())
    assert np.degrees(lon[0]) == pytest.approx(-122.1029571933) and h[0] == pytest.approx(58.31)
    # 22:19:04.43 UTC = 22:19:22.43 GPS; no hemisphere letters: W and N from the truth
    span = read_span_gga(_write(tmp_path, "221904.00,3723.7505349,12206.1774296,1,05,1.0,26.74,"
                                          "-32.65,,5\n221905.00,3723.7505349,12206.1774296,1,05,"
                                          "1.0,26.74,-32.65,,5\n", "SPAN.csv"), truth)
    lat_s, lon_s, h_s = ecef_to_geodetic(span[["x_m", "y_m", "z_m"]].to_numpy())
    assert np.degrees(lon_s[0]) == pytest.approx(-122.10295716, abs=1e-7)
    assert h_s[0] == pytest.approx(26.74 - 32.65)
    assert span["time_gps_s"].iloc[0] == pytest.approx(1303683562.0)
    _, check = height_check(truth, span)
    assert check["height_minus_span_p50_m"] == pytest.approx(58.31 - (26.74 - 32.65), abs=1e-6)


def test_damage_names_the_line(tmp_path):
    for row, what in ((_truth_row(h="9e9"), "height out of range"),
                      (_truth_row(lat="north"), "not a finite number"),
                      (_truth_row(ms=1303683562430).rsplit(",", 2)[0] + "\n", "fields")):
        p = _write(tmp_path, TRUTH_HDR + _truth_row(ms=1) + row, "ground_truth.csv")
        with pytest.raises(InputFileError, match=what) as e:
            read_gsdc_truth(p)
        assert e.value.line == 3 and e.value.path.endswith("ground_truth.csv")
    p = _write(tmp_path, TRUTH_HDR.replace("latDeg", "lat") + _truth_row(), "ground_truth.csv")
    with pytest.raises(InputFileError, match="no column for 'latDeg'") as e:
        read_gsdc_truth(p)
    assert e.value.line == 1 and e.value.field == "latDeg"
    with pytest.raises(InputFileError, match="no data rows"):
        read_gsdc_truth(_write(tmp_path, TRUTH_HDR, "ground_truth.csv"))
    truth = read_gsdc_truth(_write(tmp_path, TRUTH_HDR + _truth_row(), "ground_truth.csv"))
    with pytest.raises(InputFileError, match="expected 10") as e:
        read_span_gga(_write(tmp_path, "221904.00,3723.75,12206.17,1,05,1.0,26.74\n", "S.csv"),
                      truth)
    assert e.value.line == 1


@pytest.mark.real_data
def test_pixel5_drive(data_dir):
    """The truth's height is SPAN's ellipsoidal height + 63.18 m; with SPAN's heights the
    phone's L1 WLS sits within a few metres of the truth's height, and solves >= 95 % of
    the epochs."""
    d = data_dir / "gsdc2021_mtv_pixel5"
    spec = reader_spec("gsdc")
    files = {"obs": d / "Pixel5_GnssLog.21o", "nav": [d / "hour1180.21n"],
             "ground_truth": d / "ground_truth.csv", "span": d / "SPAN_Pixel5_10Hz.csv"}
    r = spec.load()(files, spec.resolve_options({"truth_height": "span"}),
                    IngestSettings(preprocess=PreprocessSettings(constellations=("G",)))).frames()
    c = r.report["truth_check"]
    assert c["height_minus_span_p50_m"] == pytest.approx(63.18, abs=0.05)
    assert c["height_minus_span_std_m"] < 0.01 and c["h_p95_m"] < 0.01
    assert r.report["wls_summary"]["wls_availability"] >= 0.95
    w = r.wls[r.wls["ok"]]
    h_wls = np.median(ecef_to_geodetic(w[["x_m", "y_m", "z_m"]].to_numpy())[2])
    h_truth = np.median(ecef_to_geodetic(r.ground_truth[["x_m", "y_m", "z_m"]].to_numpy())[2])
    assert abs(h_wls - h_truth) < 5.0
    assert set(r.observations["gnss"]) == {"G"}
