"""Conformance of every registered catalog reader (``features.readers.READERS``), in the
spirit of scikit-learn's ``parametrize_with_checks``: the same checks run over every entry.

For each reader, a built-in dataset that uses it is read as the ingest stage reads it, and:

- every table it returns validates against its schema (``features/schemas.py``) and is in the
  schema's units (GPS seconds, metres, dB-Hz, degrees, ECEF metres on the Earth's surface);
- the same files with one number garbled in one line of its main file are refused with an
  :class:`InputFileError` naming that file and that line, in one line.

A reader added to ``READERS`` without a row here fails :func:`test_every_reader_has_a_case`.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from gnss_outliers.features import schemas as S
from gnss_outliers.features.columns import Columns
from gnss_outliers.features.errors import InputFileError
from gnss_outliers.features.ingest import IngestSettings
from gnss_outliers.features.preprocess import PreprocessSettings
from gnss_outliers.features.readers import READERS
from gnss_outliers.pipelines.config import load_catalog

#: reader -> (a built-in dataset using it, the file role to damage, a regex picking the line
#: to damage among those after the middle of the file; None: the middle line)
CASES = {
    "rinex": ("urbannav_hk_tst", "obs", None),
    "librsf": ("smartloc_berlin", "input", None),
    "smartloc_raw": ("smartloc_berlin_full", "obs", None),
    "urbannav2021": ("urbannav_hk2021_tst_ublox", "table", None),
    # the phone reader reads the GPS C1C pseudorange only: a G line that has one
    "gsdc": ("gsdc2021_mtv_pixel5", "obs", r"^G\d\d {1,4}\d{7,9}\.\d{3}"),
    "synthetic": ("synthetic_dense", None, None),           # no files: its options instead
}
#: a short drive is enough for the generated one
SYNTHETIC_SETTINGS = {"duration_s": 60, "rate_hz": 1, "seed": 3}

EARTH_RADIUS_M = (6.35e6, 6.39e6)
ORBIT_RADIUS_M = (2.0e7, 4.5e7)      # MEO to GEO/IGSO


def test_every_reader_has_a_case():
    assert set(CASES) == set(READERS)


def _inputs(reader: str, data_dir: Path):
    ds, _, _ = CASES[reader]
    entry = load_catalog([]).entry(ds)
    spec = READERS[reader]
    files = {k: ([data_dir / x for x in v] if isinstance(v, list) else data_dir / v)
             for k, v in (entry.files or {}).items()}
    options = dict(entry.options or {})
    if reader == "synthetic":
        options["settings"] = {**options.get("settings", {}), **SYNTHETIC_SETTINGS}
    settings = IngestSettings(preprocess=PreprocessSettings(constellations=entry.constellations))
    return spec, files, spec.resolve_options(options), settings


@pytest.fixture(scope="module")
def results(request):
    """Each reader's result on its dataset, read once per module."""
    cache = {}

    def get(reader: str, data_dir: Path):
        if reader not in cache:
            spec, files, options, settings = _inputs(reader, data_dir)
            cache[reader] = spec.load()(files, options, settings)
        return cache[reader]
    return get


def _within(values, lo, hi) -> bool:
    v = np.asarray(values, np.float64)
    return bool(len(v)) and bool(np.all((v >= lo) & (v <= hi)))


@pytest.mark.real_data
@pytest.mark.parametrize("reader", sorted(READERS))
def test_output_schema_and_units(reader, results, data_dir):
    r = results(reader, data_dir)
    # the protocol: each table a DataFrame or, where a reader builds them without pandas
    # (the RINEX path), Columns; ``frames()`` gives DataFrames either way
    for t in (r.observations, r.wls, r.ground_truth, r.odometry):
        assert t is None or isinstance(t, (pd.DataFrame, Columns))
    r = r.frames()
    obs = S.OBSERVATIONS.validate(r.observations, where=reader)
    wls = S.WLS.validate(r.wls, where=reader)
    assert len(obs) > 100 and wls["ok"].mean() > 0.5
    t = obs["time_gps_s"]
    assert _within(t, 6.0e8, 2.0e9), "time_gps_s: continuous GPS seconds"
    assert np.all(np.diff(np.unique(t.to_numpy())) > 0)
    assert _within(obs["pseudorange_m"], 1.0e7, 5.0e7), "pseudorange in metres"
    assert _within(obs["cn0_dbhz"], 0.0, 70.0), "C/N0 in dB-Hz"
    assert _within(obs["el_deg"], -5.0, 90.0) and _within(obs["az_deg"], 0.0, 360.0)
    sv = np.linalg.norm(obs[["x_sv_m", "y_sv_m", "z_sv_m"]].to_numpy(np.float64), axis=1)
    assert _within(sv, *ORBIT_RADIUS_M), "satellite positions in ECEF metres"
    assert (obs["gnss"] == obs["sv_id"].str[0]).all()
    assert obs["sv_id"].str.fullmatch(r"[GRECJ]\d\d").all()
    ok = wls[wls["ok"]]
    assert _within(np.linalg.norm(ok[["x_m", "y_m", "z_m"]].to_numpy(np.float64), axis=1),
                   *EARTH_RADIUS_M), "WLS positions in ECEF metres"
    if r.ground_truth is not None:
        gt = S.GROUND_TRUTH.validate(r.ground_truth, where=reader)
        assert _within(np.linalg.norm(gt[["x_m", "y_m", "z_m"]].to_numpy(np.float64), axis=1),
                       *EARTH_RADIUS_M), "truth positions in ECEF metres"
        assert _within(gt["time_gps_s"], 6.0e8, 2.0e9)
    if r.odometry is not None:
        od = S.ODOMETRY.validate(r.odometry, where=reader)
        assert _within(od["v_fwd_mps"], -5.0, 70.0), "speed in m/s"
        assert _within(od["yaw_rate_radps"], -3.0, 3.0), "yaw rate in rad/s"
    assert isinstance(r.report, dict)


def _garble(src: Path, dst: Path, pick: str | None) -> int:
    """Copy ``src`` to ``dst`` with the first decimal number of one line replaced by
    ``1.2.3`` of the same width (fixed-column formats keep their columns); returns that
    line's 1-based number."""
    lines = src.read_text().splitlines(keepends=True)
    start = len(lines) // 2
    for i in range(start, len(lines)):
        if (pick is None or re.search(pick, lines[i])) and re.search(r"\d+\.\d+", lines[i]):
            lines[i] = re.sub(r"\d+\.\d+", lambda m: "1.2.3".rjust(len(m.group())),
                              lines[i], count=1)
            dst.write_text("".join(lines))
            return i + 1
    raise AssertionError(f"{src}: no line to damage")


@pytest.mark.real_data
@pytest.mark.parametrize("reader", sorted(r for r in READERS if CASES[r][1]))
def test_bad_input_names_file_and_line(reader, data_dir, tmp_path):
    spec, files, options, settings = _inputs(reader, data_dir)
    _, role, pick = CASES[reader]
    src = files[role][0] if isinstance(files[role], list) else files[role]
    bad = tmp_path / src.name
    line = _garble(src, bad, pick)
    files = {**files, role: bad}
    with pytest.raises(InputFileError) as exc:
        spec.load()(files, options, settings)
    assert exc.value.path == str(bad) and exc.value.line == line
    assert str(exc.value).startswith(f"{bad}:{line}:") and "\n" not in str(exc.value)


def test_synthetic_bad_option_names_it():
    spec = READERS["synthetic"]
    with pytest.raises(ValueError, match="'preset' = 'nope'"):
        spec.load()({}, spec.resolve_options({"preset": "nope"}), IngestSettings())
    with pytest.raises(ValueError, match="unknown field 'durationx'"):
        spec.load()({}, spec.resolve_options({"preset": "synthetic_dense",
                                               "settings": {"durationx": 3}}),
                    IngestSettings())


def test_a_new_reader_is_one_module_and_one_registry_line(tmp_path, monkeypatch):
    """Registering a reader makes it known to catalog validation with nothing else."""
    from gnss_outliers.features import readers
    from gnss_outliers.features.readers import FileRole, ReaderSpec
    spec = ReaderSpec("toy", "a toy format", "rinex", files=(FileRole("obs", "observations"),))
    monkeypatch.setitem(readers.READERS, "toy", spec)
    cat = tmp_path / "cat.yaml"
    cat.write_text("datasets:\n  mine:\n    reader: toy\n    description: d\n"
                   "    files: {obs: some.obs}\n")
    assert load_catalog([cat]).entry("mine").reader == "toy"
    cat.write_text("datasets:\n  mine:\n    reader: toy\n    description: d\n"
                   "    files: {nav: some.nav}\n")
    with pytest.raises(Exception, match="needs file role 'obs'"):
        load_catalog([cat])
