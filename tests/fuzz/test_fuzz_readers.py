"""Property-based fuzzing of every raw-data reader with damaged excerpts of the real files.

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


READERS = {
    "rinex_obs": Reader("rinex_obs", _read_obs, _obs_base, ("time_gps_s", "sv_id"),
                        _rinex_header, _obs_units, _obs_unknown, suffix=".obs",
                        invariants=_obs_invariants, empty_table_ok=True),
    "rinex_nav": Reader("rinex_nav", _read_nav, _nav_base, ("sv_id", "toe_gps_s", "toc_gps_s"),
                        _rinex_header, _nav_units, _nav_unknown, suffix=".19n", time_col=None,
                        invariants=_nav_invariants, empty_table_ok=True),
    "urbannav_gt": Reader("urbannav_gt", _read_gt, _gt_base, ("time_gps_s",), lambda lines: 0,
                          _line_units, None, suffix=".csv", sep=",", invariants=_gt_invariants),
    "librsf": Reader("librsf", _read_librsf, _librsf_base, ("time_gps_s", "sv_id"),
                     lambda lines: 0, _line_units, _librsf_unknown, empty_table_ok=True),
    "smartloc_rawx": Reader("smartloc_rawx", _read_rawx, _rawx_base, ("time_gps_s", "sv_id"),
                            lambda lines: 1, _line_units, _rawx_unknown, suffix=".csv",
                            sep=",", empty_table_ok=True),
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
