"""SP3 precise orbits: hand-written files (missing values, duplicates, damage) and the
Lagrange interpolation."""

import numpy as np
import pytest

from gnss_outliers.features.errors import InputFileError
from gnss_outliers.features.readers.sp3 import interpolate_sp3, read_sp3
from gnss_outliers.features.timescales import calendar_to_gps_s

HEADER = ("#cP2016  6  6  0  0  0.00000000      13   u+U UNDEF FIT  GFZ\n"
          "## 1900  86400.00000000   300.00000000 57545 0.0000000000000\n"
          "+    2   G01R01\n"
          "%c M  cc GPS ccc cccc cccc cccc cccc ccccc ccccc ccccc ccccc\n"
          "/* a comment\n")


def _orbit(t_s):
    """A smooth made-up track (km) of polynomial degree 3 in time."""
    x = 20000.0 + 0.5 * t_s / 60 + 1e-3 * (t_s / 60) ** 2
    return x, -15000.0 + 0.25 * t_s / 60, 5000.0 - 2e-5 * (t_s / 60) ** 3


def _file(n_epochs=13, r01_line=None):
    out = [HEADER]
    for k in range(n_epochs):
        t = 300.0 * k
        out.append(f"*  2016  6  6 {int(t // 3600):2d} {int(t % 3600 // 60):2d}  0.00000000\n")
        x, y, z = _orbit(t)
        out.append(f"PG01{x:14.6f}{y:14.6f}{z:14.6f}{-12.5:14.6f}\n")
        out.append(r01_line or f"PR01{-x:14.6f}{y:14.6f}{z:14.6f}{999999.999999:14.6f}\n")
    return "".join(out) + "EOF\n"


def test_read_and_interpolate(tmp_path):
    p = tmp_path / "x.sp3"
    p.write_text(_file())
    o = read_sp3(p)
    assert o.header["time_system"] == "GPS" and o.header["n_epochs"] == 13
    t0 = calendar_to_gps_s(2016, 6, 6, 0, 0, 0.0)
    g = o.table[o.table["sv_id"] == "G01"]
    assert g["time_gps_s"].iloc[1] == t0 + 300.0 and g["clock_s"].iloc[0] == pytest.approx(-12.5e-6)
    assert o.report == {"missing_clock": 13}
    assert o.table[o.table["sv_id"] == "R01"]["clock_s"].isna().all()
    # degree-10 Lagrange interpolation is exact for a cubic track
    t = t0 + np.array([150.0, 1234.5, 1800.0])
    got = interpolate_sp3(o, np.array(["G01"] * 3, dtype=object), t)
    want = np.array([_orbit(s - t0) for s in t]) * 1e3
    np.testing.assert_allclose(got, want, atol=1e-6)
    # outside the file's span or for an unknown satellite: NaN
    assert np.isnan(interpolate_sp3(o, np.array(["G01", "G02"], dtype=object),
                                    np.array([t0 - 1.0, t0 + 100.0]))).all()


def test_missing_and_repeated_positions_are_counted(tmp_path):
    p = tmp_path / "x.sp3"
    text = _file(r01_line=f"PR01{0.0:14.6f}{0.0:14.6f}{0.0:14.6f}{1.0:14.6f}\n")
    lines = text.splitlines(keepends=True)
    k = next(i for i, ln in enumerate(lines) if ln.startswith("PG01"))
    lines.insert(k + 1, lines[k])                    # G01 twice in the first epoch
    p.write_text("".join(lines))
    o = read_sp3(p)
    assert o.report == {"missing_position": 13, "duplicate_position": 1}
    assert set(o.table["sv_id"]) == {"G01"}


def test_damage_names_the_line(tmp_path):
    p = tmp_path / "x.sp3"
    for bad, what, line in (("PG01  20000.00x000", "unreadable position", 7),
                            ("*  2016 13  6  0  0  0.00000000", "epoch out of range", 6),
                            ("P#01  20000.000000", "garbled satellite", 7),
                            # a garbled digit or exponent: finite, but no orbit is that far
                            (f"PG01{2.6e305:14.6g}{-15000.0:14.6f}{5000.0:14.6f}{-12.5:14.6f}",
                             "beyond 100000 km", 7)):
        lines = _file().splitlines(keepends=True)
        lines[line - 1] = bad + "\n"
        p.write_text("".join(lines))
        with pytest.raises(InputFileError, match=what) as e:
            read_sp3(p)
        assert e.value.line == line and e.value.path.endswith("x.sp3")
    lines = _file().splitlines(keepends=True)
    lines[5], lines[8] = lines[8], lines[5]           # the second epoch before the first
    p.write_text("".join(lines))
    with pytest.raises(InputFileError, match="not after the previous"):
        read_sp3(p)
    p.write_text("not an sp3 file\n")
    with pytest.raises(InputFileError, match="SP3-c/d header") as e:
        read_sp3(p)
    assert e.value.line == 1


@pytest.mark.real_data
def test_real_sp3(berlin_dir):
    o = read_sp3(berlin_dir / "rinex" / "gbm19001.sp3")
    assert o.header["n_epochs"] == 288 and o.table["sv_id"].nunique() == 78
    r = np.linalg.norm(o.table[["x_m", "y_m", "z_m"]].to_numpy(), axis=1)
    gps = o.table["sv_id"].str[0] == "G"
    assert np.all(np.abs(r[gps] / 1e3 - 26560) < 700)
