"""Ground-truth files in the layouts users bring: no header, named columns, geodetic or ECEF."""

from __future__ import annotations

import numpy as np
import pytest

from gnss_outliers.features.errors import InputFileError
from gnss_outliers.features.geometry import geodetic_to_ecef
from gnss_outliers.features.readers.truth_csv import read_ground_truth_csv

WEEK, TOW = 2051, 46701.0
LAT, LON, H = 22.2977, 114.1725, 3.5
ROWS = [(WEEK, TOW + k, LAT + 1e-5 * k, LON, H) for k in range(3)]


def _ecef(k):
    return geodetic_to_ecef(np.radians(LAT + 1e-5 * k), np.radians(LON), H)


def _check(df):
    assert len(df) == 3
    np.testing.assert_allclose(df["time_gps_s"], WEEK * 604800 + TOW + np.arange(3))
    for k in range(3):
        np.testing.assert_allclose(df[["x_m", "y_m", "z_m"]].to_numpy()[k],
                                   np.ravel(_ecef(k)), atol=1e-6)


def test_headerless_urbannav_layout(tmp_path):
    p = tmp_path / "gt.csv"
    p.write_text("".join(f"{w},{t},{la},{lo},{h}\n" for w, t, la, lo, h in ROWS))
    _check(read_ground_truth_csv(p))


@pytest.mark.parametrize("sep", [",", ";", "\t", " "])
def test_named_geodetic_columns_in_any_order_and_separator(tmp_path, sep):
    p = tmp_path / "gt.txt"
    head = sep.join(["Latitude", "GPS_Week", "tow", "Longitude", "height_m", "quality"])
    body = "".join(sep.join(map(str, (la, w, t, lo, h, 1))) + "\n" for w, t, la, lo, h in ROWS)
    p.write_text(head + "\n" + body)
    _check(read_ground_truth_csv(p))


def test_named_ecef_columns_with_continuous_gps_time(tmp_path):
    p = tmp_path / "gt.csv"
    lines = ["time_gps_s,x,y,z"]
    for k, (w, t, *_rest) in enumerate(ROWS):
        x, y, z = np.ravel(_ecef(k))
        lines.append(f"{w * 604800 + t},{x:.6f},{y:.6f},{z:.6f}")
    p.write_text("\n".join(lines) + "\n")
    _check(read_ground_truth_csv(p))


def test_gsdc_style_milliseconds(tmp_path):
    p = tmp_path / "gt.csv"
    p.write_text("millisSinceGpsEpoch,latDeg,lngDeg,heightAboveWgs84EllipsoidM\n" + "".join(
        f"{int((w * 604800 + t) * 1000)},{la},{lo},{h}\n" for w, t, la, lo, h in ROWS))
    _check(read_ground_truth_csv(p))


def test_bad_files_name_file_line_and_column(tmp_path):
    p = tmp_path / "gt.csv"
    p.write_text("week,tow,lat,lon,height\n2051,46701,22.3,114.1,3\n2051,46702,22.3,oops,3\n")
    with pytest.raises(InputFileError, match=r"gt.csv:3: field 'lon' unreadable number"):
        read_ground_truth_csv(p)
    p.write_text("week,tow,north,east\n2051,46701,1,2\n")
    with pytest.raises(InputFileError, match="no position columns"):
        read_ground_truth_csv(p)
    p.write_text("when,lat,lon,height\n1,22.3,114.1,3\n")
    with pytest.raises(InputFileError, match="no time column"):
        read_ground_truth_csv(p)
    p.write_text("time_gps_s,x,y,z\n1240490000,1,2,3\n")
    with pytest.raises(InputFileError, match=r"gt.csv:2: .*not on the ground"):
        read_ground_truth_csv(p)
    p.write_text("week,tow,lat,lon,height\n2051,46701,22.3,114.1,3\n2051,46701,22.3,114.1,3\n")
    with pytest.raises(InputFileError, match=r"gt.csv:3: repeated ground-truth time"):
        read_ground_truth_csv(p)
    p.write_text("\n\n")
    with pytest.raises(InputFileError, match="empty"):
        read_ground_truth_csv(p)
