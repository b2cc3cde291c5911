"""RINEX 2.11 observations: hand-written records (continuation lines of the satellite list and
of the records, event flags, blank system letters) and the real Berlin file."""

import numpy as np
import pytest

from gnss_outliers.features.errors import InputFileError
from gnss_outliers.features.readers.rinex_obs import read_rinex_obs, rinex2_code
from gnss_outliers.features.timescales import calendar_to_gps_s

TYPES = ("C1", "L1", "D1", "S1", "P2", "L2")        # six types: two lines per record


def _lab(text, label):
    return f"{text:<60}{label}\n"


def _header(types=TYPES, system="M (MIXED)"):
    t = "".join(f"{x:>6}" for x in types)
    return (_lab(f"     2.11           OBSERVATION DATA    {system}", "RINEX VERSION / TYPE")
            + _lab(f"{len(types):6d}{t}", "# / TYPES OF OBSERV")
            + _lab("  2016     6     6    11    10   41.7000000     GPS", "TIME OF FIRST OBS")
            + _lab("", "END OF HEADER"))


def _epoch(sec, sats, flag=0):
    """An epoch line (12 satellites per line, continuation lines 32 blanks in) and, per
    satellite (sv, pseudorange, C/N0), its record of ``TYPES`` over two lines."""
    ids = [sv for sv, _, _ in sats]
    lines = [f" 16  6  6 11 10{sec:11.7f}  {flag}{len(sats):3d}" + "".join(ids[:12])]
    for k in range(12, len(ids), 12):
        lines.append(" " * 32 + "".join(ids[k:k + 12]))
    for _, pr, cn0 in sats:
        vals = [pr, 104231461.634, 221.941, cn0, pr + 3.5, 81219321.000]
        f = [f"{v:14.3f} 8" if v is not None else " " * 16 for v in vals]
        lines.append("".join(f[:5]))
        lines.append("".join(f[5:]))
    return "\n".join(lines) + "\n"


def _sats(n, first_pr=20000000.0):
    svs = [f"G{k:02d}" for k in range(1, 8)] + [f"R{k:02d}" for k in range(1, 9)]
    return [(sv, first_pr + 1000.0 * k, 30.0 + k) for k, sv in enumerate(svs[:n])]


def _write(tmp_path, text, name="x.16o"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_rinex2_codes():
    assert [rinex2_code(t) for t in ("C1", "P1", "L1", "D1", "S1", "P2", "L2", "C2", "C5")] == \
        ["C1C", "C1P", "L1C", "D1C", "S1C", "C2P", "L2P", "C2C", "C5X"]


def test_more_than_twelve_satellites_and_record_continuation(tmp_path):
    sats = _sats(14)
    r = read_rinex_obs(_write(tmp_path, _header() + _epoch(41.7, sats) + _epoch(42.0, sats[:3])))
    t = r.table
    assert r.report == {} and r.header["version"] == 2.11
    assert len(t) == 17 and t["time_gps_s"].nunique() == 2
    first = t[t["time_gps_s"] == t["time_gps_s"].min()].set_index("sv_id")
    # the 13th and 14th satellites come from the continuation line of the satellite list
    assert first.loc["R06", "pseudorange_m"] == 20012000.0
    assert first.loc["R07", "pseudorange_m"] == 20013000.0 and first.loc["R07", "cn0_dbhz"] == 43.0
    assert first.loc["G01", "doppler_hz"] == 221.941
    assert r.header["codes"] == {"G": "C1C", "R": "C1C"}
    assert t["time_gps_s"].min() == calendar_to_gps_s(2016, 6, 6, 11, 10, 41.7)


def test_event_flags_skip_their_records(tmp_path):
    sats = _sats(3)
    event = " 16  6  6 11 10 42.0000000  4  2\n" + _lab("new antenna", "COMMENT") + \
        _lab("", "COMMENT")
    blank_time_event = "                            3  1\n" + _lab("site moved", "COMMENT")
    cycle_slips = _epoch(42.1, sats[:2], flag=6)
    text = (_header() + _epoch(41.7, sats) + event + blank_time_event + cycle_slips
            + _epoch(42.2, sats, flag=1))
    r = read_rinex_obs(_write(tmp_path, text))
    assert r.report == {"event_records": 3}
    assert sorted(r.table["time_gps_s"].unique() - calendar_to_gps_s(2016, 6, 6, 11, 10, 0.0)) \
        == pytest.approx([41.7, 42.2])             # flag 1 (power failure) keeps its data
    assert len(r.table) == 6


def test_blank_system_letter_is_gps_and_blank_fields_are_counted(tmp_path):
    sats = [("  5", 21000000.0, 40.0), ("G06", 22000000.0, None), ("R 7", 0.0, 35.0)]
    r = read_rinex_obs(_write(tmp_path, _header() + _epoch(41.7, sats)))
    assert list(r.table["sv_id"]) == ["G05"]
    assert r.report == {"missing_cn0": 1, "missing_pseudorange": 1}


def test_duplicate_and_backwards_epochs_are_counted(tmp_path):
    sats = _sats(2)
    text = _header() + _epoch(41.7, sats) + _epoch(42.0, sats) + _epoch(42.0, sats) + \
        _epoch(41.9, sats)
    r = read_rinex_obs(_write(tmp_path, text))
    assert r.report == {"duplicate_epoch": 1, "epoch_out_of_order": 1}
    assert r.table["time_gps_s"].nunique() == 2


def test_damage_names_the_line(tmp_path):
    sats = _sats(14)
    good = _header() + _epoch(41.7, sats)
    n_hdr = 4
    # a file cut inside the records
    cut = good.splitlines(keepends=True)[:-3]
    with pytest.raises(InputFileError, match="file ends inside the epoch at line 5") as e:
        read_rinex_obs(_write(tmp_path, "".join(cut)))
    assert e.value.path.endswith("x.16o")
    # a garbled satellite in the list
    with pytest.raises(InputFileError, match="garbled satellite") as e:
        read_rinex_obs(_write(tmp_path, good.replace("R03", "R#3", 1)))
    assert e.value.line == n_hdr + 1
    # a garbled number in the second line of a record names that line and the field
    lines = good.splitlines(keepends=True)
    k = n_hdr + 2 + 1                              # epoch + continuation, G01 line 1, line 2
    lines[k] = "   81219x21.000 8\n"
    with pytest.raises(InputFileError) as e:
        read_rinex_obs(_write(tmp_path, "".join(lines)), code_preference={"G": ("C2P",)})
    assert e.value.line == k + 1 and e.value.field == "L2P"
    # a continuation line of the satellite list that is not indented
    with pytest.raises(InputFileError, match="32 blanks"):
        read_rinex_obs(_write(tmp_path, good.replace(" " * 32 + "R06", "X" + " " * 31 + "R06")))
    # records where an epoch line should be: wrong satellite count
    wrong = good.replace("  0 14G01", "  0 13G01", 1)
    with pytest.raises(InputFileError, match="epoch line"):
        read_rinex_obs(_write(tmp_path, wrong))


def test_header_errors(tmp_path):
    with pytest.raises(InputFileError, match="unknown observation type 'Q1'") as e:
        read_rinex_obs(_write(tmp_path, _header(("C1", "Q1")) + _epoch(41.7, _sats(1))))
    assert e.value.line == 2
    with pytest.raises(InputFileError, match="not supported"):
        read_rinex_obs(_write(tmp_path, _header().replace("     2.11", "     1.00")))
    with pytest.raises(InputFileError, match="no observation epochs"):
        read_rinex_obs(_write(tmp_path, _header() + "\n\n"))


@pytest.mark.real_data
def test_berlin_rinex2(berlin_dir):
    r = read_rinex_obs(berlin_dir / "rinex" / "Berlin_Potsdamer_Platz.obs")
    t = r.table
    assert r.header["rinex2_types"] == ["C1", "L1", "S1", "D1"] and r.report == {}
    assert t["time_gps_s"].nunique() == 1375 and len(t) == 21270
    assert set(t["gnss"]) == {"G", "R", "S"}
    first = t[t["time_gps_s"] == t["time_gps_s"].min()].set_index("sv_id")
    assert t["time_gps_s"].min() == 1900 * 604800 + 126641.7
    assert len(first) == 19 and first.loc["R09", "pseudorange_m"] == 21642699.556
    assert first.loc["S20", "cn0_dbhz"] == 41.0 and first.loc["G12", "doppler_hz"] == 221.941
    assert np.all(np.diff(t["time_gps_s"].to_numpy()) >= 0)
