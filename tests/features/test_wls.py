"""Per-epoch WLS: hand-worked geometry, clocks per constellation, degenerate epochs, RSS."""

import numpy as np
import pandas as pd
import pytest

from gnss_outliers.features.geometry import geodetic_to_ecef, sagnac_m
from gnss_outliers.features.wls import WlsSettings, solve_wls, windowed_rss, wls_summary

RX = geodetic_to_ecef(np.radians(22.3), np.radians(114.18), 5.0)[0]
PLAIN = WlsSettings(robust="none")


def _sats(n, rng):
    up = RX / np.linalg.norm(RX)
    d = rng.normal(size=(n, 3))
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    d = np.where((d @ up)[:, None] < 0.2, d + up, d)          # keep them above the horizon
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return RX + 2.2e7 * d


def _obs(t, sv_xyz, gnss, clocks, noise=None):
    n = len(sv_xyz)
    rho = np.linalg.norm(sv_xyz - RX, axis=1) + sagnac_m(RX, sv_xyz) + np.array(
        [clocks[g] for g in gnss]) - 100.0 + 2.0 + 3.0        # clock_sv 100, iono 2, tropo 3
    if noise is not None:
        rho = rho + noise
    return pd.DataFrame({"time_gps_s": float(t), "sv_id": [f"{g}{k + 1:02d}" for k, g in
                                                           enumerate(gnss)],
                         "gnss": list(gnss), "pseudorange_m": rho, "cn0_dbhz": 40.0,
                         "x_sv_m": sv_xyz[:, 0], "y_sv_m": sv_xyz[:, 1], "z_sv_m": sv_xyz[:, 2],
                         "clock_sv_m": 100.0, "iono_m": 2.0, "tropo_m": 3.0,
                         "el_deg": 45.0, "az_deg": 0.0})


def test_recovers_position_and_two_clocks(rng):
    sv = _sats(9, rng)
    gnss = ["G"] * 5 + ["C"] * 4
    obs = _obs(100.0, sv, gnss, {"G": 1234.5, "C": -777.0})
    wls, out = solve_wls(obs, PLAIN)
    row = wls.iloc[0]
    assert row["ok"] and row["n_sats"] == 9
    assert np.allclose(row[["x_m", "y_m", "z_m"]].to_numpy(float), RX, atol=1e-4)
    assert row["clock_G_m"] == pytest.approx(1234.5, abs=1e-4)
    assert row["clock_C_m"] == pytest.approx(-777.0, abs=1e-4)
    assert np.allclose(out["residual_ls_m"], 0.0, atol=1e-4)


def test_hand_worked_residual_projection(rng):
    """One constellation, 6 satellites, +10 m on one pseudorange, equal weights: the residual
    vector is (I - H (H^T H)^-1 H^T) e, computed here by hand from the geometry."""
    sv = _sats(6, rng)
    e = np.zeros(6)
    e[2] = 10.0
    obs = _obs(0.0, sv, ["G"] * 6, {"G": 0.0}, noise=e)
    wls, out = solve_wls(obs, PLAIN)
    u = (sv - RX) / np.linalg.norm(sv - RX, axis=1, keepdims=True)
    H = np.column_stack([-u, np.ones(6)])
    r_hand = e - H @ np.linalg.solve(H.T @ H, H.T @ e)
    assert np.allclose(out.sort_values("sv_id")["residual_ls_m"], r_hand, atol=1e-3)
    assert r_hand[2] > 0 and abs(r_hand[2]) < 10.0


def test_degenerate_epochs_are_not_ok(rng):
    sv = _sats(5, rng)
    good = _obs(0.0, sv, ["G"] * 5, {"G": 0.0})
    two_clocks_too_few = _obs(1.0, sv[:4], ["G", "G", "C", "C"], {"G": 0.0, "C": 0.0})
    single = _obs(2.0, sv[:1], ["G"], {"G": 0.0})
    wls, out = solve_wls(pd.concat([good, two_clocks_too_few, single]), PLAIN)
    assert wls["ok"].tolist() == [True, False, False]
    assert wls.loc[~wls["ok"], ["x_m", "y_m", "z_m"]].isna().all().all()
    assert out.loc[out["time_gps_s"] > 0, "residual_ls_m"].isna().all()


def test_windowed_rss_definition():
    t = np.array([0, 1, 2, 3, 0, 2], dtype=float)
    sv = np.array(["G01"] * 4 + ["G02"] * 2, dtype=object)
    r = np.array([1.0, 2.0, 3.0, np.nan, 4.0, 3.0])
    out = windowed_rss(t, sv, r, window=2)
    assert np.allclose(out[:3], [1.0, np.sqrt(5.0), np.sqrt(13.0)])
    assert np.isnan(out[3])
    # G02 is absent at t=1: the window (t=1, t=2) holds only its t=2 residual
    assert out[4] == pytest.approx(4.0) and out[5] == pytest.approx(3.0)


def test_robust_reweighting_downweights_an_outlier(rng):
    sv = _sats(10, rng)
    e = rng.normal(0, 1.0, 10)
    e[4] += 80.0
    obs = _obs(0.0, sv, ["G"] * 10, {"G": 0.0}, noise=e)
    plain, _ = solve_wls(obs, PLAIN)
    robust, _ = solve_wls(obs, WlsSettings(robust="cauchy", robust_k=2.0))
    err = lambda w: np.linalg.norm(w[["x_m", "y_m", "z_m"]].to_numpy(float)[0] - RX)
    assert err(robust) < err(plain)


@pytest.mark.real_data
def test_tst_wls_meets_target(tst_dir):
    from gnss_outliers.features.ingest import IngestSettings
    from gnss_outliers.features.preprocess import PreprocessSettings
    from gnss_outliers.features.readers import reader_spec
    files = {"obs": tst_dir / "COM3_190428_124409.obs",
             "nav": [tst_dir / "hksc1180.19n", tst_dir / "hksc1180.19b"],
             "ground_truth": tst_dir / "groundTruth_TST.csv"}
    r = reader_spec("rinex").load()(files, {}, IngestSettings(
        preprocess=PreprocessSettings(constellations=("G", "C")))).frames()
    s = r.report["wls_summary"]
    assert s["epochs"] == 485
    assert s["wls_availability"] >= 0.95 and s["wls_2d_mean_m"] <= 15.0
    obs = r.observations
    assert obs["el_deg"].min() >= 10.0
    assert obs["iono_m"].between(0.5, 30).all() and obs["tropo_m"].between(2.0, 30).all()
    gt = r.ground_truth
    assert wls_summary(r.wls, gt.iloc[:10])["epochs"] == 10
