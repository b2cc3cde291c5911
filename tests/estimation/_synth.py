"""Small seeded synthetic GNSS scenarios for the estimation tests."""

from __future__ import annotations

import numpy as np
import pandas as pd

from gnss_outliers.features.constants import C_MPS
from gnss_outliers.features.geometry import (ecef_to_enu, elevation_azimuth, enu_rotation,
                                             geodetic_to_ecef, sagnac_m)

LAT, LON, H = np.deg2rad(22.30), np.deg2rad(114.17), 10.0


def make_scenario(seed=0, n_epochs=120, dt=1.0, n_gps=8, n_bds=6, noise_m=1.0, speed=10.0,
                  yaw_rate=0.02, jump_at=None, isb_m=-5.0):
    """A receiver driving an arc; returns dict(observations, ground_truth, odometry, wls)."""
    rng = np.random.default_rng(seed)
    origin = geodetic_to_ecef(LAT, LON, H)[0]
    r_enu = enu_rotation(LAT, LON)  # rows e, n, u
    t = 1.3e9 + np.arange(n_epochs) * dt
    head = 0.3 + yaw_rate * (t - t[0])  # counter-clockwise from east
    ve, vn = speed * np.cos(head), speed * np.sin(head)
    e = np.concatenate([[0.0], np.cumsum(0.5 * (ve[1:] + ve[:-1]) * dt)])
    n = np.concatenate([[0.0], np.cumsum(0.5 * (vn[1:] + vn[:-1]) * dt)])
    enu = np.column_stack([e, n, np.zeros(n_epochs)])
    pos = origin + enu @ r_enu
    vel = np.column_stack([ve, vn, np.zeros(n_epochs)]) @ r_enu
    # Satellites: fixed directions above 15 deg, at 26,600 km from the Earth's centre.
    n_sv = n_gps + n_bds
    az = rng.uniform(0, 2 * np.pi, n_sv)
    el = rng.uniform(np.deg2rad(15), np.deg2rad(85), n_sv)
    los = np.column_stack([np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.sin(el)]) @ r_enu
    # Point at distance s along los from origin with |origin + s los| = R.
    rad = 2.66e7
    b = origin @ los.T
    s = -b + np.sqrt(b ** 2 - origin @ origin + rad ** 2)
    sat0 = origin + s[:, None] * los
    sv_ids = [f"G{i + 1:02d}" for i in range(n_gps)] + [f"C{i + 1:02d}" for i in range(n_bds)]
    gnss = [s_[0] for s_ in sv_ids]
    clock = 1.0e5 + 60.0 * (t - t[0])
    if jump_at is not None:
        clock = clock - C_MPS * 1e-3 * (np.arange(n_epochs) >= jump_at)
    rows = []
    for k in range(n_epochs):
        # Satellites drift slowly (about 3 km/s along a fixed direction).
        sat = sat0 + np.outer(np.ones(n_sv), [0.0, 0.0, 1.0]) * 3000.0 * (t[k] - t[0]) * 0.0
        rng_m = np.linalg.norm(sat - pos[k], axis=1) + sagnac_m(np.broadcast_to(pos[k], sat.shape), sat)
        clk = np.where(np.array(gnss) == "C", clock[k] + isb_m, clock[k])
        clock_sv = rng.uniform(-1e4, 1e4, n_sv)
        iono = rng.uniform(1, 8, n_sv)
        tropo = rng.uniform(2, 5, n_sv)
        err = rng.normal(0, noise_m, n_sv)
        pr = rng_m + clk - clock_sv + iono + tropo + err
        e_deg, a_deg = elevation_azimuth(pos[k], sat)
        for i in range(n_sv):
            rows.append((t[k], sv_ids[i], gnss[i], pr[i], 42.0, sat[i, 0], sat[i, 1], sat[i, 2],
                         clock_sv[i], iono[i], tropo[i], e_deg[i], a_deg[i], err[i]))
    obs = pd.DataFrame(rows, columns=["time_gps_s", "sv_id", "gnss", "pseudorange_m", "cn0_dbhz",
                                      "x_sv_m", "y_sv_m", "z_sv_m", "clock_sv_m", "iono_m",
                                      "tropo_m", "el_deg", "az_deg", "true_pr_error_m"])
    gt = pd.DataFrame({"time_gps_s": t, "x_m": pos[:, 0], "y_m": pos[:, 1], "z_m": pos[:, 2],
                       "vx_mps": vel[:, 0], "vy_mps": vel[:, 1], "vz_mps": vel[:, 2]})
    odo = pd.DataFrame({"time_gps_s": t, "v_fwd_mps": np.full(n_epochs, speed),
                        "yaw_rate_radps": np.full(n_epochs, yaw_rate),
                        "var_v_fwd_m2ps2": 0.01, "var_yaw_rate_rad2ps2": 1e-5})
    wpos = pos + rng.normal(0, 3.0, pos.shape)
    wls = pd.DataFrame({"time_gps_s": t, "x_m": wpos[:, 0], "y_m": wpos[:, 1], "z_m": wpos[:, 2],
                        "n_sats": n_sv, "ok": True})
    return {"observations": obs, "ground_truth": gt, "odometry": odo, "wls": wls,
            "clock_m": clock, "origin": origin, "enu": enu}


def horizontal_error(xyz, gt_xyz, origin):
    d = ecef_to_enu(xyz, origin) - ecef_to_enu(gt_xyz, origin)
    return np.hypot(d[:, 0], d[:, 1])
