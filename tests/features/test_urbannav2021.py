"""UrbanNav Hong Kong 2021 labelled tables: hand-written rows (satellite numbers, label
polarity, truth, damage), the frame of the satellite positions, and the eight real files."""

import numpy as np
import pandas as pd
import pytest

from gnss_outliers.features.constants import C_MPS, OMEGA_E_RADPS
from gnss_outliers.features.errors import InputFileError
from gnss_outliers.features.geometry import earth_rotation, geodetic_to_ecef, sagnac_m
from gnss_outliers.features.ingest import IngestSettings
from gnss_outliers.features.preprocess import PreprocessSettings
from gnss_outliers.features.readers import reader_spec
from gnss_outliers.features.readers.urbannav2021 import (read_urbannav2021, rtklib_sv_id,
                                                         to_transmit_frame)

WEEK = 2158
HEADER = ("gps_tow_s,est_lon_deg,est_lat_deg,est_h_m,est_err_e_m,est_err_n_m,est_err_u_m,"
          "gt_x_m,gt_y_m,gt_z_m,sat_idx_rtklib,pseudorange_m,sat_x_m,sat_y_m,sat_z_m,"
          "elev_deg,azim_deg,cn0_dbhz,label_1_LOS_0_NLOS\n")
GT = "-2418181.499,5385962.292,2405305.182"


def _row(tow="95593.000", idx="1", label="1", gt=GT, pr="21848130.808", cn0="29.0"):
    return (f"{tow},114.179060802,22.301325296,59.893,0.381,13.890,56.421,{gt},{idx},{pr},"
            f"-13074129.771,21957341.770,-6789480.207,41.956,169.546,{cn0},{label}\n")


def _write(tmp_path, rows, header=HEADER, name="TST_ublox.csv"):
    p = tmp_path / name
    p.write_text(header + "".join(rows))
    return p


def test_satellite_numbers():
    assert list(rtklib_sv_id(np.array([1, 32, 87, 100, 114, 149, 33, 86, 150]))) == \
        ["G01", "G32", "C01", "C14", "C28", "C63", "", "", ""]


def test_rows_labels_and_truth(tmp_path):
    rows = [_row(idx="1", label="1"), _row(idx="87", label="0"), _row(idx="1", label="0"),
            _row(tow="95594.000", idx="7", gt="nan,nan,nan")]
    obs, gt = read_urbannav2021(_write(tmp_path, rows), WEEK)
    assert list(obs["sv_id"]) == ["C01", "G01", "G07"]
    assert list(obs["nlos"]) == [1, 0, 0]              # 1 = LOS in the file: nlos = 1 - label
    assert obs.attrs["report"] == {"duplicate_observations": 1, "epochs_without_truth": 1}
    assert obs["time_gps_s"].iloc[0] == WEEK * 604800 + 95593.0
    assert len(gt) == 1 and gt["x_m"].iloc[0] == -2418181.499
    assert (obs[["clock_sv_m", "iono_m", "tropo_m"]] == 0).all().all()


def test_damage_names_file_line_and_column(tmp_path):
    cases = ((dict(idx="45"), "neither GPS", "sat_idx_rtklib"),
             (dict(idx="1.5"), "not an integer", "sat_idx_rtklib"),
             (dict(label="2"), "not 0 or 1", "label_1_LOS_0_NLOS"),
             (dict(pr="abc"), "not a finite number", "pseudorange_m"),
             (dict(gt="1.0,2.0,3.0"), "out of range", None),
             (dict(tow="-1"), "time of week", "gps_tow_s"))
    for kw, what, field in cases:
        with pytest.raises(InputFileError, match=what) as e:
            read_urbannav2021(_write(tmp_path, [_row(), _row(**{"idx": "8", **kw})]), WEEK)
        assert e.value.line == 3 and e.value.path.endswith("TST_ublox.csv"), what
        assert field is None or e.value.field == field
    # wrong columns: the missing column is named
    with pytest.raises(InputFileError, match="no column for 'label_1_LOS_0_NLOS'") as e:
        read_urbannav2021(_write(tmp_path, [_row()], HEADER.replace("label_1_LOS_0_NLOS",
                                                                    "label")), WEEK)
    assert e.value.line == 1
    # a truncated file: the last line has fewer fields
    text = HEADER + _row() + _row(idx="8")[:40]
    p = tmp_path / "cut.csv"
    p.write_text(text)
    with pytest.raises(InputFileError, match="fields") as e:
        read_urbannav2021(p, WEEK)
    assert e.value.line == 3


def test_transmit_frame_restores_the_sagnac_model():
    """Satellites given in the frame of reception: after the turn, range + Sagnac to the
    receiver equals the range the pseudorange measured (to < 1 mm)."""
    rx = geodetic_to_ecef(np.radians(22.3), np.radians(114.17), 5.0)[0]
    rng = np.random.default_rng(3)
    sats, pr = [], []
    for _ in range(8):
        d = rng.normal(size=3)
        d[2] = abs(d[2]) + 0.5
        sat_tx = rx + 2.3e7 * d / np.linalg.norm(d)
        rho = np.linalg.norm(sat_tx - rx) + sagnac_m(rx, sat_tx)[0]
        sats.append(earth_rotation(sat_tx, -OMEGA_E_RADPS * rho / C_MPS)[0])
        pr.append(rho + 300e3)                     # a 1 ms receiver clock
    obs = pd.DataFrame({"time_gps_s": 1.0, "sv_id": [f"G{k:02d}" for k in range(1, 9)],
                        "gnss": "G", "pseudorange_m": pr, "cn0_dbhz": 45.0,
                        "x_sv_m": [s[0] for s in sats], "y_sv_m": [s[1] for s in sats],
                        "z_sv_m": [s[2] for s in sats], "clock_sv_m": 0.0, "iono_m": 0.0,
                        "tropo_m": 0.0, "el_deg": 45.0, "az_deg": 0.0})
    out = to_transmit_frame(obs, IngestSettings())
    tx = out[["x_sv_m", "y_sv_m", "z_sv_m"]].to_numpy()
    model = np.linalg.norm(tx - rx, axis=1) + sagnac_m(rx, tx) + 300e3
    np.testing.assert_allclose(model, pr, atol=1e-3)


FILES = ("TST_ublox", "TST_xiaomi", "TST_novatel", "WP_ublox", "WP_xiaomi", "WP_novatel",
         "MK_xiaomi", "MK_novatel")


@pytest.mark.real_data
@pytest.mark.parametrize("name", FILES)
def test_real_tables(name, data_dir):
    """Every row read with its label; the label polarity holds (LOS rows have the higher
    C/N0 and elevation); with the frame turned the receiver-independent WLS is metres-level
    for NovAtel; SPAN is checked against the table's truth where it exists."""
    base = data_dir / "urbannav_hk_2021_labelled"
    raw = pd.read_csv(base / "csv" / f"{name}.csv")
    spec = reader_spec("urbannav2021")
    place = name.split("_")[0]
    files = {"table": base / "csv" / f"{name}.csv"}
    span = {"TST": "UrbanNav_TST_GT_raw.txt", "WP": "UrbanNav_whampoa.txt"}.get(place)
    options = {"gps_week": WEEK}
    if span:
        files["span_truth"] = base / "ground_truth" / span
        options["truth"] = "span"
    r = spec.load()(files, spec.resolve_options(options),
                    IngestSettings(preprocess=PreprocessSettings(constellations=("G", "C"))))
    o = r.observations
    assert len(o) == len(raw) and (o["nlos"] >= 0).all()
    assert o["nlos"].mean() == pytest.approx(1 - raw["label_1_LOS_0_NLOS"].mean(), abs=1e-9)
    los, nlos = o[o["nlos"] == 0], o[o["nlos"] == 1]
    assert los["cn0_dbhz"].median() > nlos["cn0_dbhz"].median()
    assert los["el_deg"].median() > nlos["el_deg"].median()
    w = r.report["wls_summary"]
    assert w["wls_availability"] >= 0.95
    if "novatel" in name:
        assert w["wls_2d_mean_m"] < 8.0
    if span:
        assert r.report["truth_check"]["epochs"] == o["time_gps_s"].nunique()
