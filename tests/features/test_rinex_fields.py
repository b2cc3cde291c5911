"""The vectorised number parsing of the RINEX readers: the values are those of the text
(``float``), every accepted layout reads, and a field of another form still raises naming
its file, line and observation code."""

import random

import numpy as np
import pytest

from _rinex_text import NAV_VALUES, gps_nav_file
from _rinex_text import header_line as _lab
from _rinex_text import write_file as _write

from gnss_outliers.features.errors import InputFileError
from gnss_outliers.features.readers.rinex_obs import read_rinex_obs


HDR = (_lab("     3.03           OBSERVATION DATA    M: Mixed", "RINEX VERSION / TYPE")
       + _lab("G    4 C1C L1C D1C S1C", "SYS / # / OBS TYPES")
       + _lab("C    4 C2I L2I D2I S2I", "SYS / # / OBS TYPES")
       + _lab("  2019     4    28    12    44   33.9970000     GPS", "TIME OF FIRST OBS")
       + _lab("", "END OF HEADER"))
N_HDR = 5


def _record(sv, fields):
    """A satellite record of four 14-byte fields, each followed by LLI and SSI bytes."""
    return sv + "".join(f"{f:>14}" + lli for f, lli in fields) + "\n"


def test_f14_3_values_are_the_texts(tmp_path):
    rng = random.Random(5)
    special = ["         -.125", "          .500", "-123456789.123", "9999999999.999",
               "         0.000", "        -0.000", "      -0.001", "1.000", ".001"]
    texts = special + [f"{rng.randrange(-10**12, 10**13) / 1000:14.3f}" for _ in range(300)]
    recs, want = [], []
    for k, t in enumerate(texts):
        pr = f"{rng.randrange(1, 10**12) / 1000:.3f}"
        four = [pr, t, texts[-1 - k], texts[(7 * k) % len(texts)]]
        recs.append(_record(f"G{k % 90 + 10:02d}", [(f, "  ") for f in four]))
        want.append([float(f) for f in four])
    text = HDR
    for j in range(0, len(recs), 90):
        chunk = recs[j:j + 90]
        text += f"> 2019  4 28 12 44 {10.997 + j // 90:10.7f}  0{len(chunk):3d}\n" + "".join(chunk)
    r = read_rinex_obs(_write(tmp_path, text))
    got = np.column_stack([r.data[c] for c in ("pseudorange_m", "carrier_cyc", "doppler_hz",
                                               "cn0_dbhz")])
    assert r.report == {} and got.shape == (len(want), 4)
    assert np.array_equal(got, np.array(want))
    assert np.array_equal(np.signbit(got), np.signbit(np.array(want)))


def test_fields_without_blanks_between_them_and_blank_fields(tmp_path):
    # full-width negative values right after the previous field's LLI/SSI digits, a blank
    # carrier, a Doppler of the form '-.ddd', a line ending before the C/N0 of one record
    body = ("> 2019  4 28 12 44 33.9970000  0  3\n"
            + _record("G02", [("21600712.022", "12"), ("-123456789.123", "34"),
                              ("-.250", "  "), ("27.000", "  ")])
            + _record("G05", [("20604864.859", "  "), ("", "  "), ("1759.052", "  "),
                              ("29.000", "  ")])
            + "C11  22238239.302   113512506.876\n")
    r = read_rinex_obs(_write(tmp_path, HDR + body))
    assert r.data["sv_id"].tolist() == ["G02", "G05"]
    assert r.data["carrier_cyc"][0] == -123456789.123 and np.isnan(r.data["carrier_cyc"][1])
    assert r.data["doppler_hz"][0] == -0.25 and r.data["cn0_dbhz"].tolist() == [27.0, 29.0]
    assert r.report == {"missing_cn0": 1}


@pytest.mark.parametrize("epoch", ["> 2019  4 28 12 44 33.997      0  2",
                                   "> 2019 04 28 12 44 33.9970000  0  2",
                                   "> 2019  4 28 12 44 33.9970000  0  2  ",
                                   "> 2019  4 28 12 44 33.99700    0  2"])
def test_epoch_lines_of_other_layouts_read_as_their_text(tmp_path, epoch):
    recs = (_record("G02", [("21600712.022", "  "), ("", "  "), ("", "  "), ("27.000", "  ")])
            + _record("C11", [("22238239.302", "  "), ("", "  "), ("", "  "), ("20.000", "  ")]))
    plain = read_rinex_obs(_write(tmp_path, HDR + "> 2019  4 28 12 44 33.9970000  0  2\n"
                                  + recs, "plain.obs"))
    other = read_rinex_obs(_write(tmp_path, HDR + epoch + "\n" + recs))
    assert np.array_equal(other.data["time_gps_s"], plain.data["time_gps_s"])
    assert other.report == plain.report == {}


@pytest.mark.parametrize("epoch", ["> 2019  4 28 12 44 33.99x0000  0  1",
                                   "> 2019  4 28 12 44 33.9970000  0",
                                   "> 2019  4 28 12 44 33.9970000  0  ."])
def test_unreadable_epoch_line_names_it(tmp_path, epoch):
    good = "> 2019  4 28 12 44 32.9970000  0  1\n" + _record("G02", [("21600712.022", "  ")] * 4)
    text = HDR + good + epoch + "\n" + _record("G02", [("21600712.022", "  ")] * 4)
    with pytest.raises(InputFileError, match="epoch") as e:
        read_rinex_obs(_write(tmp_path, text))
    assert e.value.line == N_HDR + 3 and e.value.path.endswith("x.obs")


def test_first_bad_field_is_named_system_by_system(tmp_path):
    # a bad C/N0 of a GPS record before a bad pseudorange of a BeiDou record: systems are
    # checked in letter order (C before G), each observation kind in C, S, D, L order
    body = ("> 2019  4 28 12 44 33.9970000  0  2\n"
            + _record("G02", [("21600712.022", "  "), ("", "  "), ("", "  "), ("2x.000", "  ")])
            + _record("C11", [("22238-39.302", "  "), ("", "  "), ("", "  "), ("20.000", "  ")]))
    with pytest.raises(InputFileError, match="garbled C2I") as e:
        read_rinex_obs(_write(tmp_path, HDR + body))
    assert e.value.line == N_HDR + 3 and e.value.field == "C2I"
    body = body.replace("22238-39.302", "22238239.302")
    with pytest.raises(InputFileError, match="garbled or truncated S1C") as e:
        read_rinex_obs(_write(tmp_path, HDR + body))
    assert e.value.line == N_HDR + 2 and e.value.field == "S1C"


def test_non_ascii_byte_in_a_field_names_its_line(tmp_path):
    body = ("> 2019  4 28 12 44 33.9970000  0  1\n"
            + _record("G02", [("21600712.022", "  "), ("", "  "), ("1\xe9.5", "  "),
                              ("27.000", "  ")]))
    with pytest.raises(InputFileError, match="D1C") as e:
        read_rinex_obs(_write(tmp_path, HDR + body))
    assert e.value.line == N_HDR + 2


# ------------------------------------------------------------------ navigation records

#: the record's numbers with a lower-case exponent and a blank last field
_NAV_VALUES = [*NAV_VALUES[:-2], " 4.000000000000d+00", "                   "]


def _nav(version, values=_NAV_VALUES, prn="01"):
    return gps_nav_file(version, values, prn)


def _nav_value(text):
    t = text.strip()
    return np.nan if not t else float(t.replace("D", "E").replace("d", "e"))


@pytest.mark.parametrize("version", [2.10, 3.02])
def test_nav_fields_are_the_texts(tmp_path, version):
    from gnss_outliers.features.readers.rinex_nav import _ORBIT_NAMES, read_rinex_nav

    rng = random.Random(int(version * 100))
    for trial in range(20):
        values = list(_NAV_VALUES)
        for k in rng.sample([k for k in range(30) if k not in (10, 11)], 12):
            m = rng.uniform(-1, 1) * 10.0 ** rng.randrange(-14, 9)
            letter = rng.choice("DdEe")
            values[k] = rng.choice([f"{m:19.12E}".replace("E", letter), " " * 19,
                                    f"{m:19.12E}".replace("E", letter).replace(" ", "")
                                    .rjust(19)])
        r = read_rinex_nav(_write(tmp_path, _nav(version, values), "x.19n"))
        tab = r.kepler_records
        got = [tab[c][0] for c in ("af0", "af1", "af2", *_ORBIT_NAMES)]
        want = [_nav_value(v) for v in values[:29]]
        assert np.array_equal(got, want, equal_nan=True), trial
        assert tab["sv_id"].tolist() == ["G01"] and tab["_line"].tolist() == [3]


def test_nav_negative_fields_without_blanks_between_them(tmp_path):
    from gnss_outliers.features.readers.rinex_nav import read_rinex_nav

    values = list(_NAV_VALUES)
    values[4:7] = ["-4.709375000000D+01", "-4.164458999867D-09", "-2.214944693794D+00"]
    text = _nav(3.02, values)
    assert "D+01-4.164458999867D-09-2.214944693794D+00" in text
    tab = read_rinex_nav(_write(tmp_path, text, "x.19n")).kepler_records
    assert tab["crs"][0] == -47.09375 and tab["delta_n"][0] == -4.164458999867e-09
    assert tab["m0"][0] == -2.214944693794


@pytest.mark.parametrize("version", [2.10, 3.02])
def test_nav_bad_numbers_name_their_line(tmp_path, version):
    from gnss_outliers.features.readers.rinex_nav import read_rinex_nav

    for k, line, bad in ((1, 3, "-8.526512829121X-12"), (13, 6, "-2.35578624681 D+00"),
                         (26, 9, " 1.1000000000\xe900D+02"), (20, 8, " 1.0000000000\x0000D+00")):
        values = list(_NAV_VALUES)
        values[k] = bad
        with pytest.raises(InputFileError, match="unreadable number") as e:
            read_rinex_nav(_write(tmp_path, _nav(version, values), "bad.19n"))
        assert e.value.line == line and e.value.path.endswith("bad.19n"), bad
        # a damaged record after a good one: the message names the damaged one
        two = _nav(version) + _nav(version, values, prn="02").split("END OF HEADER\n")[1]
        with pytest.raises(InputFileError, match="unreadable number") as e:
            read_rinex_nav(_write(tmp_path, two, "bad.19n"))
        assert e.value.line == line + 8


def test_nav_first_damage_in_file_order(tmp_path):
    # a bad number in the first record and a record cut short after it: the number is named
    from gnss_outliers.features.readers.rinex_nav import read_rinex_nav

    values = list(_NAV_VALUES)
    values[5] = " 4.16445899986?D-09"
    text = _nav(3.02, values) + "G02 2019 04 27 14 00 00" + "".join(_NAV_VALUES[:3]) + "\n"
    with pytest.raises(InputFileError, match="unreadable number") as e:
        read_rinex_nav(_write(tmp_path, text, "bad.19n"))
    assert e.value.line == 4
    with pytest.raises(InputFileError, match="cut short") as e:
        read_rinex_nav(_write(tmp_path, _nav(3.02) + "G02 2019 04 27 14 00 00\n", "bad.19n"))
    assert e.value.line == 11


def test_nav_field_digits_give_float_bits():
    """The digit-by-digit conversion of navigation fields is float() to the bit (signed
    zeros, exponents beyond the exact powers of ten, 13-digit mantissas); a field of another
    layout leaves the conversion to float()."""
    from gnss_outliers.features.readers.rinex_nav import _decimal_fields, _field_values

    rng = np.random.default_rng(7)
    m = rng.integers(0, 10 ** 13, 20000)
    m[:50], m[50:100] = 0, 10 ** 13 - 1
    e = rng.integers(-99, 100, len(m))
    sign = rng.integers(0, 2, len(m))
    texts = [f"{'-' if s else ' '}{k // 10 ** 12}.{k % 10 ** 12:012d}{'E' if s else 'e'}{x:+03d}"
             for k, x, s in zip(m.tolist(), e.tolist(), sign.tolist())]
    fields = np.array(texts, dtype="S19")
    got = _decimal_fields(fields, np.zeros(len(texts), dtype=bool))
    want = np.array([float(t) for t in texts])
    assert np.array_equal(got.view(np.int64), want.view(np.int64))
    other = ["  .123456789012D-04", " 1.234567890123D+00", "                   "]
    assert _decimal_fields(np.array([t.replace("D", "E") for t in other], dtype="S19"),
                           np.array([False, False, True])) is None
    vals = _field_values(["".join(other)], 3)
    assert vals[0, 0] == float("0.123456789012E-04") and vals[0, 1] == 1.234567890123
    assert np.isnan(vals[0, 2])
