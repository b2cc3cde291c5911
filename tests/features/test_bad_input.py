"""Bad input: structural damage raises InputFileError naming file and line; missing values,
duplicates and unavailable ephemerides are counted skips."""

import numpy as np
import pytest
from _rinex_text import gps_nav_file
from _rinex_text import header_line as lab
from _rinex_text import write_file as _write

from gnss_outliers.features.errors import InputFileError
from gnss_outliers.features.preprocess import preprocess_rinex
from gnss_outliers.features.readers.rinex_nav import read_rinex_nav
from gnss_outliers.features.readers.rinex_obs import read_rinex_obs
from gnss_outliers.features.readers.urbannav_gt import read_urbannav_gt


def _hdr(codes_g="C1C L1C D1C S1C"):
    return (lab("     3.03           OBSERVATION DATA    M: Mixed", "RINEX VERSION / TYPE")
            + lab(" -2419215.8865  5385498.5603  2405403.6314", "APPROX POSITION XYZ")
            + lab(f"G    4 {codes_g}", "SYS / # / OBS TYPES")
            + lab("C    4 C2I L2I D2I S2I", "SYS / # / OBS TYPES")
            + lab("  2019     4    28    12    44   33.9970000     GPS", "TIME OF FIRST OBS")
            + lab("", "END OF HEADER"))


def _epoch(sec, sats):
    lines = [f"> 2019  4 28 12 44 {sec:10.7f}  0{len(sats):3d}"]
    for sv, pr, cn0 in sats:
        s_cn0 = f"{cn0:14.3f}  " if cn0 is not None else " " * 16
        lines.append(f"{sv}{pr:14.3f}  {113512506.876:14.3f}  {445.146:14.3f}  " + s_cn0)
    return "\n".join(lines) + "\n"


SATS = [("G02", 21600712.022, 27.0), ("G05", 20604864.859, 29.0), ("C11", 22238239.302, 20.0)]
N_HDR = 6


def test_valid_small_file(tmp_path):
    r = read_rinex_obs(_write(tmp_path, _hdr() + _epoch(33.997, SATS) + _epoch(34.997, SATS)))
    assert len(r.table) == 6 and r.report == {}


def test_empty_file(tmp_path):
    with pytest.raises(InputFileError, match="empty") as e:
        read_rinex_obs(_write(tmp_path, ""))
    assert e.value.path.endswith("x.obs")
    with pytest.raises(InputFileError, match="no observation epochs"):
        read_rinex_obs(_write(tmp_path, _hdr()))


def test_truncated_line_names_line(tmp_path):
    body = _epoch(33.997, SATS)
    lines = body.splitlines()
    lines[2] = lines[2][:12]                    # cut inside the pseudorange
    with pytest.raises(InputFileError, match="truncated") as e:
        read_rinex_obs(_write(tmp_path, _hdr() + "\n".join(lines) + "\n"))
    assert e.value.line == N_HDR + 3 and "x.obs:9" in str(e.value)


def test_garbled_line_names_line(tmp_path):
    text = _hdr() + _epoch(33.997, SATS) + "%%garbage here\n" + _epoch(34.997, SATS)
    with pytest.raises(InputFileError, match="garbled") as e:
        read_rinex_obs(_write(tmp_path, text))
    assert e.value.line == N_HDR + 5
    text = _hdr() + _epoch(33.997, SATS).replace("20604864.859", "2060x864.859")
    with pytest.raises(InputFileError) as e:
        read_rinex_obs(_write(tmp_path, text))
    assert e.value.line == N_HDR + 3 and e.value.field == "C1C"


def test_unknown_observation_code(tmp_path):
    with pytest.raises(InputFileError, match="unknown observation code 'Q9\\?'") as e:
        read_rinex_obs(_write(tmp_path, _hdr("C1C L1C D1C Q9?") + _epoch(33.997, SATS)))
    assert e.value.line == 3


def test_blank_cn0_is_counted(tmp_path):
    sats = [SATS[0], ("G05", 20604864.859, None), SATS[2]]
    r = read_rinex_obs(_write(tmp_path, _hdr() + _epoch(33.997, sats)))
    assert r.report == {"missing_cn0": 1} and list(r.table["sv_id"]) == ["G02", "C11"]


def test_duplicate_and_unsorted_epochs_are_counted(tmp_path):
    text = (_hdr() + _epoch(33.997, SATS) + _epoch(34.997, SATS) + _epoch(34.997, SATS)
            + _epoch(30.0, SATS) + _epoch(35.997, SATS + [SATS[0]]))
    r = read_rinex_obs(_write(tmp_path, text))
    assert r.report["duplicate_epoch"] == 1 and r.report["epoch_out_of_order"] == 1
    assert r.report["duplicate_satellite"] == 1 and "epoch_count_mismatch" not in r.report
    t = r.table["time_gps_s"].to_numpy()
    assert np.all(np.diff(t) >= 0) and len(np.unique(t)) == 3 and len(r.table) == 9


@pytest.mark.real_data
def test_nav_garbled_number_names_line(tmp_path, tst_dir):
    lines = (tst_dir / "hksc1180.19n").read_text().splitlines()
    lines[9] = lines[9][:10] + "X" + lines[9][11:]
    p = _write(tmp_path, "\n".join(lines) + "\n", "bad.19n")
    with pytest.raises(InputFileError, match="unreadable number") as e:
        read_rinex_nav(p)
    assert e.value.line == 10 and "bad.19n" in str(e.value)


@pytest.mark.real_data
def test_satellite_without_ephemeris_and_wrong_day_nav(tmp_path, tst_dir):
    nav = read_rinex_nav([tst_dir / "hksc1180.19n", tst_dir / "hksc1180.19b"])
    sats = SATS + [("G04", 21000000.0, 30.0), ("G06", 20672491.775, 27.0),
                   ("G12", 21702214.976, 29.0), ("C28", 22465076.704, 22.0)]
    raw = read_rinex_obs(_write(tmp_path, _hdr() + _epoch(33.997, sats)))
    obs, rep = preprocess_rinex(raw, nav)
    assert rep["no_ephemeris"] == 1 and rep["no_ephemeris_sv"] == ["G04"]
    assert "G04" not in set(obs["sv_id"])
    wrong_day = _hdr().replace("2019     4    28", "2019     5    12") + \
        _epoch(33.997, sats).replace("2019  4 28", "2019  5 12")
    raw = read_rinex_obs(_write(tmp_path, wrong_day, "late.obs"))
    with pytest.raises(InputFileError, match=r"hksc1180.19n.*does not cover the observations: "
                       r"ephemerides 2019-04-.*observations 2019-05-12 12:44:33"):
        preprocess_rinex(raw, nav)


def test_ground_truth_bad_line(tmp_path):
    p = _write(tmp_path, "2051,46701,22.3,114.1,6.5\n2051,46702,abc,114.1,6.5\n", "gt.csv")
    with pytest.raises(InputFileError, match="unreadable") as e:
        read_urbannav_gt(p)
    assert e.value.line == 2


# ------------------------------------------------------------------ regressions found by fuzzing

def test_obs_blank_inside_a_number_names_line(tmp_path):
    for bad in ("0 20604864.859", "  2060-864.859", "  2060.864.859"):
        text = _hdr() + _epoch(33.997, SATS).replace("  20604864.859", bad)
        with pytest.raises(InputFileError, match="garbled C1C") as e:
            read_rinex_obs(_write(tmp_path, text))
        assert e.value.line == N_HDR + 3 and e.value.field == "C1C"


def _nav2(prn="1"):
    """A RINEX 2 GPS navigation file with one record for satellite ``prn`` (I2 field)."""
    return gps_nav_file(2.10, prn=prn)


def test_nav_rinex2_prn_must_be_two_digits(tmp_path):
    good = read_rinex_nav(_write(tmp_path, _nav2("1"), "ok.19n"))
    assert list(good.table["sv_id"]) == ["G01"] and good.table["sqrt_a"].iloc[0] == 5153.657373428
    for bad in (".1", "1.", "-1", "x1"):
        with pytest.raises(InputFileError, match="satellite number") as e:
            read_rinex_nav(_write(tmp_path, _nav2(bad), "bad.19n"))
        assert e.value.line == 3


@pytest.mark.real_data
def test_nav_rinex3_prn_must_be_two_digits(tmp_path, tst_dir):
    lines = (tst_dir / "hksc1180.19n").read_text().splitlines()
    lines[7] = "G.1" + lines[7][3:]
    with pytest.raises(InputFileError, match="satellite number") as e:
        read_rinex_nav(_write(tmp_path, "\n".join(lines) + "\n", "bad.19n"))
    assert e.value.line == 8


def test_nav_header_only_gives_typed_empty_table(tmp_path):
    from gnss_outliers.features.ephemeris import satellite_states

    full = read_rinex_nav(_write(tmp_path, _nav2("1"), "ok.19n"))
    head = _nav2().split("END OF HEADER")[0] + "END OF HEADER\n"
    empty = read_rinex_nav(_write(tmp_path, head, "head.19n"))
    assert len(empty.table) == 0
    assert list(empty.table.columns) == list(full.table.columns)
    assert empty.table.dtypes.to_dict() == full.table.dtypes.to_dict()
    assert empty.table["toe_gps_s"].dtype == np.float64 and empty.table["healthy"].dtype == bool
    pos, _, clk = satellite_states(empty, np.array(["G01"], dtype=object),
                                   np.array([full.table["toe_gps_s"].iloc[0]]))
    assert np.isnan(pos).all() and np.isnan(clk).all()


def test_ground_truth_range_checks_name_line(tmp_path):
    good = "2051,46701,22.3,114.1,6.5\n"
    for bad, what in (("2051,46702,22.3,114.1,6.6e290", "height out of range"),
                      ("2051,46702,22.3,114.1,-2000", "height out of range"),
                      ("2051,46702,91.0,114.1,6.5", "latitude/longitude out of range"),
                      ("2051,46702,22.3,114.1,nan", "non-finite"),
                      ("2051,0,46702,22.3,114.1,6.5", "expected 5"),
                      ("2051.5,46702,22.3,114.1,6.5", "week")):
        p = _write(tmp_path, good + "\n" + bad + "\n", "gt.csv")
        with pytest.raises(InputFileError, match=what) as e:
            read_urbannav_gt(p)
        assert e.value.line == 3, what
    gt = read_urbannav_gt(_write(tmp_path, good + "2051,46702,22.3,114.1,8848.0\n", "gt.csv"))
    assert np.isfinite(gt[["x_m", "y_m", "z_m"]].to_numpy()).all() and len(gt) == 2


def test_ground_truth_repeated_time_names_its_line(tmp_path):
    p = _write(tmp_path, "2051,46701,22.3,114.1,6.5\n\n2051,46701,22.3,114.1,6.6\n", "gt.csv")
    with pytest.raises(InputFileError, match="repeated") as e:
        read_urbannav_gt(p)
    assert e.value.line == 3


def test_obs_lines_ending_before_a_field_read_as_blank(tmp_path):
    # every body line ends before the S1C field starts: a blank field, not a crash
    text = _hdr() + "> 2019  4 28 12 44 33.9970000  0  1\nG02  21600712.022\n"
    r = read_rinex_obs(_write(tmp_path, text))
    assert r.report == {"missing_cn0": 1} and len(r.table) == 0


def test_librsf_satellite_id_must_be_a_small_integer(tmp_path):
    from gnss_outliers.features.readers.librsf import read_librsf_input

    line = "pseudorange3 0.2 21000000.0 25.0 15000000.0 10000000.0 20000000.0 {} 1 45.0 40.0\n"
    ok = _write(tmp_path, line.format("12") + line.format("15"), "in.txt")
    obs, _ = read_librsf_input(ok, 1.2e9, rx_xyz=(3783000.0, 899000.0, 5036000.0))
    assert list(obs["sv_id"]) == ["G12", "G15"]
    for bad in ("1e30", "12.5", "-3"):
        p = _write(tmp_path, line.format("12") + line.format(bad), "in.txt")
        with pytest.raises(InputFileError, match="not an integer") as e:
            read_librsf_input(p, 1.2e9, rx_xyz=(3783000.0, 899000.0, 5036000.0))
        assert e.value.line == 2
