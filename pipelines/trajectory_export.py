"""Trajectories in formats other tools open: geodetic columns, CSV and GeoJSON.

The TRAJECTORY table's ``x_m, y_m, z_m`` are ECEF coordinates in WGS 84 (metres);
:func:`with_geodetic` adds ``lat_deg, lon_deg`` (WGS 84 geodetic) and ``height_m`` (above the
ellipsoid). The GeoJSON holds one LineString per estimation mode (``online`` / ``batch``) in
RFC 7946 order (longitude, latitude, height), so any map viewer draws it.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd

from gnss_outliers.features.geometry import ecef_to_geodetic

FRAME = ("x_m/y_m/z_m: ECEF, WGS 84, metres; lat_deg/lon_deg: WGS 84 geodetic, degrees; "
         "height_m: above the WGS 84 ellipsoid")
GEO_COLUMNS = ("lat_deg", "lon_deg", "height_m")


def with_geodetic(trajectory: pd.DataFrame) -> pd.DataFrame:
    """A copy of ``trajectory`` with ``lat_deg``, ``lon_deg`` and ``height_m`` columns."""
    out = trajectory.copy()
    xyz = out[["x_m", "y_m", "z_m"]].to_numpy(np.float64)
    lat, lon, h = (np.full(len(out), np.nan) for _ in range(3))
    ok = np.isfinite(xyz).all(axis=1)
    if ok.any():
        la, lo, hh = ecef_to_geodetic(xyz[ok])
        lat[ok], lon[ok], h[ok] = np.degrees(la), np.degrees(lo), hh
    out["lat_deg"], out["lon_deg"], out["height_m"] = lat, lon, h
    return out


def csv_bytes(trajectory: pd.DataFrame) -> bytes:
    """The trajectory as CSV (every column, geodetic ones included)."""
    return trajectory.to_csv(index=False, float_format="%.9g", lineterminator="\n").encode()


def geojson_bytes(trajectory: pd.DataFrame, properties: dict | None = None) -> bytes:
    """A GeoJSON FeatureCollection: one LineString per mode, epochs in time order; epochs
    without a finite position are left out."""
    features = []
    for mode, part in trajectory.sort_values("time_gps_s").groupby("mode", sort=True):
        ll = part[["lon_deg", "lat_deg", "height_m"]].to_numpy(np.float64)
        ll = ll[np.isfinite(ll).all(axis=1)]
        if len(ll) < 2:
            continue
        coords = [[round(float(a), 9), round(float(b), 9), round(float(c), 3)] for a, b, c in ll]
        props = {"mode": str(mode), "epochs": int(len(ll)),
                 "t_first_gps_s": float(part["time_gps_s"].min()),
                 "t_last_gps_s": float(part["time_gps_s"].max()), **(properties or {})}
        features.append({"type": "Feature", "properties": props,
                         "geometry": {"type": "LineString", "coordinates": coords}})
    doc = {"type": "FeatureCollection", "features": features}
    return json.dumps(doc, allow_nan=False).encode()
