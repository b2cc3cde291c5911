"""Property-based fuzzing of every raw-data reader with damaged excerpts of the real files
(RINEX 3 and 2.11 observations, RINEX 3 GPS/BeiDou and RINEX 2 GLONASS navigation, SP3,
UrbanNav truth 2019 and 2021, UrbanNav 2021 labelled tables, libRSF, the smartLoc raw
labels and truth, the GSDC truth).

Per reader, ``--fuzz-cases / len(READERS)`` cases: truncation, garbled characters and numbers,
missing and extra columns, unknown constellations, time going backwards, duplicated epochs,
empty files, junk bytes and CRLF line ends (see ``fuzzlib``). A reader not written yet is
skipped with a reason.
"""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fuzzlib import Reader, draw_mutation, judge, split_lines

pytestmark = pytest.mark.real_data


def _module(name):
    try:
        return importlib.import_module(f"gnss_outliers.features.{name}")
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.endswith(name):
            pytest.skip(f"reader module features/{name.replace('.', '/')}.py not there yet")
        raise


# ---------------------------------------------------------------------------- RINEX obs
def _obs_base(data_dir: Path) -> str:
    lines = split_lines((data_dir / "urbannav_hk_tst_20190428" / "COM3_190428_124409.obs")
                        .read_text(encoding="ascii"))
    n_hdr = next(i for i, ln in enumerate(lines) if "END OF HEADER" in ln) + 1
    epochs = [i for i in range(n_hdr, len(lines)) if lines[i].startswith(">")]
    # six epochs from the middle of the drive (more satellites, all constellations)
    a, b = epochs[400], epochs[406]
    return "".join(lines[:n_hdr] + lines[a:b])


def _rinex_header(lines):
    for i, ln in enumerate(lines):
        if "END OF HEADER" in ln:
            return i + 1
    return 0


def _obs_units(lines, n_hdr):
    starts = [i for i in range(n_hdr, len(lines)) if lines[i].startswith(">")]
    return list(zip(starts, starts[1:] + [len(lines)]))


def _obs_unknown(lines, n_hdr, draw):
    sat = [i for i in range(n_hdr, len(lines)) if lines[i][:1].isalpha()]
    li = draw(st.sampled_from(sat), label="sat_line")
    letter = draw(st.sampled_from("XZQKUW"), label="letter")
    lines = list(lines)
    lines[li] = letter + lines[li][1:]
    return lines, li


def _read_obs(path):
    r = _module("readers.rinex_obs").read_rinex_obs(path)
    return r.table, r.report


def _obs_invariants(t):
    assert np.all(np.diff(t["time_gps_s"].to_numpy()) >= 0), "time goes backwards"
    assert (t["pseudorange_m"] > 0).all() and np.isfinite(t["pseudorange_m"]).all()
    assert np.isfinite(t["cn0_dbhz"]).all()
    assert t["sv_id"].map(lambda s: bool(re.fullmatch(r"[A-Z]\d\d", s))).all()
    assert (t["gnss"] == t["sv_id"].str[0]).all()


# ---------------------------------------------------------------------------- RINEX nav
def _nav_base(data_dir: Path) -> str:
    lines = split_lines((data_dir / "urbannav_hk_tst_20190428" / "hksc1180.19n")
                        .read_text(encoding="ascii"))
    n_hdr = _rinex_header(lines)
    return "".join(lines[:n_hdr + 8 * 6])


def _nav_units(lines, n_hdr):
    starts = [i for i in range(n_hdr, len(lines)) if lines[i][:1] not in (" ", "")]
    return list(zip(starts, starts[1:] + [len(lines)]))


def _nav_unknown(lines, n_hdr, draw):
    starts = [i for i in range(n_hdr, len(lines)) if lines[i][:1] not in (" ", "")]
    li = draw(st.sampled_from(starts), label="record")
    lines = list(lines)
    v2 = lines[0][:9].strip().startswith("2")
    if v2:   # RINEX 2 has no system letter: plant an impossible PRN instead
        lines[li] = "99" + lines[li][2:]
    else:
        lines[li] = draw(st.sampled_from("XZQ"), label="letter") + lines[li][1:]
    return lines, li


def _read_nav(path):
    n = _module("readers.rinex_nav").read_rinex_nav([path])
    return n.table.drop(columns=[c for c in n.table.columns if c.startswith("_")]), n.report


def _nav_invariants(t):
    if not len(t):
        return
    assert np.isfinite(t["toe_gps_s"]).all() and np.isfinite(t["sqrt_a"]).all()
    assert t["sv_id"].map(lambda s: bool(re.fullmatch(r"[A-Z]\d\d", s))).all()


# ---------------------------------------------------------------------------- UrbanNav GT
def _gt_base(data_dir: Path) -> str:
    lines = split_lines((data_dir / "urbannav_hk_tst_20190428" / "groundTruth_TST.csv")
                        .read_text(encoding="ascii"))
    return "".join(lines[:25])


def _line_units(lines, n_hdr):
    return [(i, i + 1) for i in range(n_hdr, len(lines))]


def _read_gt(path):
    return _module("readers.urbannav_gt").read_urbannav_gt(path), {}


def _truth_csv_base(data_dir: Path) -> str:
    """The TST truth with a header naming its columns, as a user's CSV would have."""
    return "gps_week,tow,latitude,longitude,height_m\n" + _gt_base(data_dir)


def _read_truth_csv(path):
    return _module("readers.truth_csv").read_ground_truth_csv(path), {}


def _gt_invariants(t):
    r = np.linalg.norm(t[["x_m", "y_m", "z_m"]].to_numpy(), axis=1)
    assert np.isfinite(r).all()


# ---------------------------------------------------------------------------- libRSF input
def _librsf_base(data_dir: Path) -> str:
    lines = split_lines((data_dir / "smartloc_berlin_potsdamer_platz" / "librsf"
                         / "Berlin_Potsdamer_Platz_Input.txt").read_text(encoding="ascii"))
    # a few odometry lines and the pseudoranges of the first epochs (the file lists all
    # odometry first)
    first_pr = next(i for i, ln in enumerate(lines) if ln.startswith("pseudorange3"))
    return "".join(lines[:6] + lines[first_pr:first_pr + 60])


def _librsf_unknown(lines, n_hdr, draw):
    pr = [i for i in range(n_hdr, len(lines)) if lines[i].startswith("pseudorange3")]
    li = draw(st.sampled_from(pr), label="line")
    toks = lines[li].split()
    toks[8] = draw(st.sampled_from(("64", "3", "0", "128", "7")), label="system")
    lines = list(lines)
    lines[li] = " ".join(toks) + "\n"
    return lines, li


_BERLIN_T0_GPS_S = 1900 * 604800.0 + 126641.5
_BERLIN_RX_XYZ = (3783000.0, 899000.0, 5036000.0)   # near Potsdamer Platz, for azimuths


def _read_librsf(path):
    obs, _odo = _module("readers.librsf").read_librsf_input(path, _BERLIN_T0_GPS_S,
                                                    rx_xyz=_BERLIN_RX_XYZ)
    return obs, dict(obs.attrs.get("report", {}))


# ---------------------------------------------------------------------------- smartLoc RXM-RAWX
def _rawx_base(data_dir: Path) -> str:
    lines = split_lines((data_dir / "smartloc_berlin_potsdamer_platz" / "raw_full"
                         / "RXM-RAWX_CLEANED.csv").read_text(encoding="utf-8"))
    return "".join(lines[:61])


def _rawx_unknown(lines, n_hdr, draw):
    li = draw(st.integers(n_hdr, len(lines) - 1), label="line")
    parts = lines[li].rstrip("\n").split(",")
    parts[2] = draw(st.sampled_from(('"Foo"', '"IRNSS"', "7", "")), label="gnss")
    lines = list(lines)
    lines[li] = ",".join(parts) + "\n"
    return lines, li


def _read_rawx(path):
    obs = _module("readers.smartloc_raw").read_rawx(path, 1900)
    return obs, dict(obs.attrs.get("report", {}))


def _posllh_base(data_dir: Path) -> str:
    lines = split_lines((data_dir / "smartloc_berlin_potsdamer_platz" / "raw_full"
                         / "NAV-POSLLH.csv").read_text(encoding="utf-8"))
    return "".join(lines[:31])


def _read_posllh(path):
    return _module("readers.smartloc_raw").read_posllh(path), {}


# ---------------------------------------------------------------------------- RINEX 2.11 obs
def _obs2_base(data_dir: Path) -> str:
    lines = split_lines((data_dir / "smartloc_berlin_potsdamer_platz" / "rinex"
                         / "Berlin_Potsdamer_Platz.obs").read_text(encoding="ascii"))
    n_hdr = _rinex_header(lines)
    starts = [i for i in range(n_hdr, len(lines)) if lines[i][:3] == " 16"]
    # six epochs of 17-19 satellites: each has a continuation line in its satellite list
    return "".join(lines[:n_hdr] + lines[starts[300]:starts[306]])


def _obs2_units(lines, n_hdr):
    starts = [i for i in range(n_hdr, len(lines)) if lines[i][:3] == " 16"]
    return list(zip(starts, starts[1:] + [len(lines)]))


def _obs2_unknown(lines, n_hdr, draw):
    ep = [i for i in range(n_hdr, len(lines)) if lines[i][:3] == " 16"]
    li = draw(st.sampled_from(ep), label="epoch_line")
    k = draw(st.integers(0, 11), label="slot")
    letter = draw(st.sampled_from("XZQKUW"), label="letter")
    lines = list(lines)
    col = 32 + 3 * k
    lines[li] = lines[li][:col] + letter + lines[li][col + 1:]
    return lines, li


# ---------------------------------------------------------------------------- RINEX 2 GLONASS nav
def _glo_base(data_dir: Path) -> str:
    lines = split_lines((data_dir / "smartloc_berlin_potsdamer_platz" / "rinex"
                         / "brdc1580.16g").read_text(encoding="ascii"))
    n_hdr = _rinex_header(lines)
    # the first 30 records: 24 satellites at 00:15 and the next state of six of them
    return "".join(lines[:n_hdr + 4 * 30])


def _glo_units(lines, n_hdr):
    return [(i, min(i + 4, len(lines))) for i in range(n_hdr, len(lines), 4)]


def _glo_unknown(lines, n_hdr, draw):
    li = draw(st.sampled_from(range(n_hdr, len(lines), 4)), label="record")
    lines = list(lines)
    lines[li] = draw(st.sampled_from(("99", "-1", " x")), label="prn") + lines[li][2:]
    return lines, li


def _read_glo(path):
    n = _module("readers.rinex_nav").read_rinex_nav([path])
    return n.glonass.drop(columns=["_line"]), n.report


def _glo_invariants(t):
    if len(t):
        r = np.linalg.norm(t[["x_m", "y_m", "z_m"]].to_numpy(), axis=1)
        assert np.isfinite(r).all() and t["channel"].between(-7, 13).all()


# ---------------------------------------------------------------------------- SP3
def _sp3_base(data_dir: Path) -> str:
    lines = split_lines((data_dir / "smartloc_berlin_potsdamer_platz" / "rinex"
                         / "gbm19001.sp3").read_text(encoding="ascii"))
    starts = [i for i, ln in enumerate(lines) if ln.startswith("*")]
    return "".join(lines[:starts[3]]) + "EOF\n"


def _sp3_header(lines):
    return next((i for i, ln in enumerate(lines) if ln.startswith("*")), len(lines))


def _sp3_units(lines, n_hdr):
    starts = [i for i in range(n_hdr, len(lines)) if lines[i].startswith("*")]
    return list(zip(starts, starts[1:] + [len(lines)]))


def _read_sp3(path):
    o = _module("readers.sp3").read_sp3(path)
    return o.table.drop(columns=["_line"]), o.report


# ---------------------------------------------------------------------------- UrbanNav 2021
def _hk21_base(data_dir: Path) -> str:
    lines = split_lines((data_dir / "urbannav_hk_2021_labelled" / "csv" / "WP_novatel.csv")
                        .read_text(encoding="utf-8"))
    return "".join(lines[:61])


def _hk21_unknown(lines, n_hdr, draw):
    li = draw(st.integers(n_hdr, len(lines) - 1), label="line")
    parts = lines[li].rstrip("\n").split(",")
    parts[10] = draw(st.sampled_from(("45", "0", "200", "-3")), label="sat_idx")
    lines = list(lines)
    lines[li] = ",".join(parts) + "\n"
    return lines, li


def _read_hk21(path):
    obs, _gt = _module("readers.urbannav2021").read_urbannav2021(path, 2158)
    return obs, dict(obs.attrs.get("report", {}))


def _span21_base(data_dir: Path) -> str:
    lines = split_lines((data_dir / "urbannav_hk_2021_labelled" / "ground_truth"
                         / "UrbanNav_TST_GT_raw.txt").read_text(encoding="ascii"))
    return "".join(lines[:32])


def _read_span21(path):
    return _module("readers.urbannav_gt").read_urbannav_span(path), {}


# ---------------------------------------------------------------------------- GSDC truth
def _gsdc_base(data_dir: Path) -> str:
    lines = split_lines((data_dir / "gsdc2021_mtv_pixel5" / "ground_truth.csv")
                        .read_text(encoding="utf-8"))
    return "".join(lines[:31])


def _read_gsdc(path):
    return _module("readers.gsdc").read_gsdc_truth(path), {}


READERS = {
    "rinex_obs": Reader("rinex_obs", _read_obs, _obs_base, ("time_gps_s", "sv_id"),
                        _rinex_header, _obs_units, _obs_unknown, suffix=".obs",
                        invariants=_obs_invariants, empty_table_ok=True),
    "rinex_nav": Reader("rinex_nav", _read_nav, _nav_base, ("sv_id", "toe_gps_s", "toc_gps_s"),
                        _rinex_header, _nav_units, _nav_unknown, suffix=".19n", time_col=None,
                        invariants=_nav_invariants, empty_table_ok=True),
    "urbannav_gt": Reader("urbannav_gt", _read_gt, _gt_base, ("time_gps_s",), lambda lines: 0,
                          _line_units, None, suffix=".csv", sep=",", invariants=_gt_invariants),
    "truth_csv": Reader("truth_csv", _read_truth_csv, _truth_csv_base, ("time_gps_s",),
                        lambda lines: 1, _line_units, None, suffix=".csv", sep=",",
                        invariants=_gt_invariants),
    "librsf": Reader("librsf", _read_librsf, _librsf_base, ("time_gps_s", "sv_id"),
                     lambda lines: 0, _line_units, _librsf_unknown, empty_table_ok=True),
    "smartloc_rawx": Reader("smartloc_rawx", _read_rawx, _rawx_base, ("time_gps_s", "sv_id"),
                            lambda lines: 1, _line_units, _rawx_unknown, suffix=".csv",
                            sep=",", empty_table_ok=True),
    "smartloc_posllh": Reader("smartloc_posllh", _read_posllh, _posllh_base, ("time_gps_s",),
                              lambda lines: 1, _line_units, None, suffix=".csv", sep=";",
                              invariants=_gt_invariants),
    "rinex2_obs": Reader("rinex2_obs", _read_obs, _obs2_base, ("time_gps_s", "sv_id"),
                         _rinex_header, _obs2_units, _obs2_unknown, suffix=".16o",
                         invariants=_obs_invariants, empty_table_ok=True),
    "rinex2_glonass_nav": Reader("rinex2_glonass_nav", _read_glo, _glo_base,
                                 ("sv_id", "toe_gps_s"), _rinex_header, _glo_units,
                                 _glo_unknown, suffix=".16g", time_col=None,
                                 invariants=_glo_invariants, empty_table_ok=True),
    "sp3": Reader("sp3", _read_sp3, _sp3_base, ("time_gps_s", "sv_id"), _sp3_header,
                  _sp3_units, None, suffix=".sp3", invariants=_gt_invariants),
    "urbannav2021": Reader("urbannav2021", _read_hk21, _hk21_base, ("time_gps_s", "sv_id"),
                           lambda lines: 1, _line_units, _hk21_unknown, suffix=".csv",
                           sep=","),
    "urbannav_span": Reader("urbannav_span", _read_span21, _span21_base, ("time_gps_s",),
                            lambda lines: 2, _line_units, None, invariants=_gt_invariants),
    "gsdc_truth": Reader("gsdc_truth", _read_gsdc, _gsdc_base, ("time_gps_s",),
                         lambda lines: 1, _line_units, None, suffix=".csv", sep=",",
                         invariants=_gt_invariants),
}


@pytest.mark.parametrize("name", sorted(READERS))
def test_reader_survives_damage(name, data_dir, tmp_path_factory, fuzz_cases, fuzz_tally):
    reader = READERS[name]
    text = reader.base(data_dir)
    work = tmp_path_factory.mktemp(f"fuzz_{name}")
    base_path = work / f"base{reader.suffix}"
    base_path.write_text(text)
    base_table, base_report = reader.read(base_path)
    assert len(base_table) > 0, "the undamaged excerpt must parse"
    lines = split_lines(text)
    units = reader.units(lines, reader.n_header(lines))
    path = work / f"case{reader.suffix}"
    n = max(fuzz_cases // len(READERS), 1)

    @settings(max_examples=n, deadline=None, database=None, derandomize=False,
              suppress_health_check=list(HealthCheck))
    @given(st.data())
    def run(data):
        mut = draw_mutation(data.draw, reader, text)
        path.write_bytes(mut.data)
        try:
            outcome = judge(reader, path, mut, base_table, base_report, units)
        except Exception:
            fuzz_tally.add(name, mut.kind, "FAILED")
            raise
        fuzz_tally.add(name, mut.kind, outcome)

    run()


def test_nav_for_another_day_gives_no_positions(data_dir, tmp_path, fuzz_cases, fuzz_tally):
    """Observations of another day than the navigation file's must get no satellite positions:
    the ephemeris lookup answers NaN beyond the maximum age (ingest then skips and counts)."""
    nav = _module("readers.rinex_nav")
    eph = _module("ephemeris")
    p = tmp_path / "nav.19n"
    p.write_text(_nav_base(data_dir))
    good = nav.read_rinex_nav([p])
    healthy = good.table["healthy"].to_numpy(dtype=bool)
    sv = good.table["sv_id"].to_numpy()[healthy]
    toe = good.table["toe_gps_s"].to_numpy()[healthy]
    assert len(sv), "the excerpt must hold healthy records"
    pos0, _, _ = eph.satellite_states(good, sv, toe)
    assert np.isfinite(pos0).all()

    @settings(max_examples=max(fuzz_cases // 30, 5), deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(st.integers(1, 400).map(lambda d: d * (1 if d % 2 else -1)),
           st.floats(-3600.0, 3600.0))
    def run(shift_days, jitter_s):
        t = toe + shift_days * 86400.0 + jitter_s
        pos, _, clk = eph.satellite_states(good, sv, t)
        assert not np.isfinite(pos).any() and not np.isfinite(clk).any(), (
            f"positions from orbits {shift_days} days away from the observations")
        fuzz_tally.add("rinex_nav+ephemeris", "nav_other_day", "no_positions")

    run()


def test_fuzz_report_options(fuzz_cases):
    assert fuzz_cases >= 1
