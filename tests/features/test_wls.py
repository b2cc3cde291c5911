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


# ------------------------------------------------------------------ batch solver vs reference
def _reference_epochs(epoch, clock_idx, n_clocks, sv_xyz, y, var, s, x0=None):
    """Straightforward full-batch Gauss-Newton (the solver's definition): the full Jacobian
    H, normal equations H^T W H summed per epoch, a least-norm (pseudo-inverse) step, and
    every solvable epoch iterating until all of them have converged."""
    from gnss_outliers.features.constants import C_MPS, OMEGA_E_RADPS
    n_ep, n, P = int(epoch.max()) + 1, len(y), 3 + n_clocks
    w0 = 1.0 / var
    n_sats = np.bincount(epoch, minlength=n_ep)
    present = np.zeros((n_ep, n_clocks), bool)
    present[epoch[w0 > 0], clock_idx[w0 > 0]] = True
    enough = n_sats >= 3 + present.sum(axis=1)
    xyz = np.zeros((n_ep, 3)) + (0.0 if x0 is None else np.asarray(x0, float))
    clk = np.zeros((n_ep, n_clocks))

    def model(xyz, clk):
        d = sv_xyz - xyz[epoch]
        rng = np.linalg.norm(d, axis=1)
        sag = OMEGA_E_RADPS * (sv_xyz[:, 0] * xyz[epoch, 1] - sv_xyz[:, 1] * xyz[epoch, 0]) / C_MPS
        H = np.zeros((n, P))
        H[:, :3] = -d / np.maximum(rng, 1.0)[:, None]
        H[:, 0] -= OMEGA_E_RADPS * sv_xyz[:, 1] / C_MPS
        H[:, 1] += OMEGA_E_RADPS * sv_xyz[:, 0] / C_MPS
        H[np.arange(n), 3 + clock_idx] = 1.0
        return y - (rng + sag + clk[epoch, clock_idx]), H

    def gauss_newton(w, xyz, clk, iters):
        for _ in range(iters):
            r, H = model(xyz, clk)
            A = np.zeros((n_ep, P, P))
            np.add.at(A, epoch, w[:, None, None] * H[:, :, None] * H[:, None, :])
            g = np.zeros((n_ep, P))
            np.add.at(g, epoch, (w * r)[:, None] * H)
            kk = np.arange(3, P)
            A[:, kk, kk] += ~present
            step = np.zeros((n_ep, P))
            step[enough] = (np.linalg.pinv(A[enough]) @ g[enough][..., None])[..., 0]
            step[~np.isfinite(step).all(axis=1)] = 0.0
            xyz, clk = xyz + step[:, :3], clk + step[:, 3:]
            nrm = np.linalg.norm(step, axis=1)
            if (nrm[enough] < max(s.tol_m, 1e-6)).all():
                break
        return xyz, clk, nrm < 1e-2

    xyz, clk, conv = gauss_newton(w0, xyz, clk, s.max_iter)
    if s.robust != "none":
        for _ in range(s.robust_iter):
            r, _ = model(xyz, clk)
            a = np.abs(r * np.sqrt(w0))
            rw = (1.0 / (1.0 + (a / s.robust_k) ** 2) if s.robust == "cauchy" else
                  np.where(a <= s.robust_k, 1.0, s.robust_k / np.maximum(a, 1e-12)))
            xyz, clk, conv = gauss_newton(w0 * rw, xyz, clk, 4)
    r, _ = model(xyz, clk)
    surf = np.abs(np.linalg.norm(xyz, axis=1) - 6371000.0)
    ok = enough & conv & np.isfinite(xyz).all(axis=1) & (surf < s.max_surface_offset_m)
    xyz[~ok] = np.nan
    return (xyz, np.where(present & ok[:, None], clk, np.nan), ok, n_sats,
            np.where(ok[epoch], r, np.nan))


@pytest.fixture(scope="module")
def drive_arrays():
    """A generated drive's observations as solve_epochs' flat arrays, with one
    under-determined epoch (3 satellites), one singular one (3 satellites of one system, one
    of them twice: enough rows, rank 3 of 4) and one observation without weight."""
    from gnss_outliers.features.synthetic.drive import generate_drive, settings_for
    from gnss_outliers.features.wls import pseudorange_variance_m2
    drive = generate_drive(settings_for("synthetic_suburban", duration_s=60.0, seed=4))
    o = drive.observations.sort_values(["time_gps_s", "sv_id"]).reset_index(drop=True)
    t = o["time_gps_s"].to_numpy()
    times = np.unique(t)
    under = np.flatnonzero(t == times[10])[:3]
    sing_rows = np.flatnonzero((t == times[20]) & (o["gnss"] == "G").to_numpy())[:3]
    keep = (t != times[10]) & (t != times[20])
    o = pd.concat([o[keep | np.isin(np.arange(len(o)), under)],
                   o.iloc[sing_rows], o.iloc[sing_rows[:1]]]).sort_values(
        "time_gps_s", kind="stable").reset_index(drop=True)
    _, epoch = np.unique(o["time_gps_s"].to_numpy(), return_inverse=True)
    systems, clock_idx = np.unique(o["gnss"].to_numpy(str), return_inverse=True)
    sv_xyz = o[["x_sv_m", "y_sv_m", "z_sv_m"]].to_numpy(float)
    y = (o["pseudorange_m"] + o["clock_sv_m"] - o["iono_m"] - o["tropo_m"]).to_numpy(float)
    var = pseudorange_variance_m2(o)
    var[np.flatnonzero(epoch == 30)[0]] = np.inf            # weight 0: not counted present
    x0 = drive.ground_truth[["x_m", "y_m", "z_m"]].to_numpy(float)[0] + 300.0
    return epoch, clock_idx, len(systems), sv_xyz, y, var, x0


@pytest.mark.parametrize("settings", [PLAIN, WlsSettings(), WlsSettings(robust="huber")],
                         ids=["plain", "cauchy", "huber"])
@pytest.mark.parametrize("start", ["earth_centre", "x0"])
def test_solver_matches_full_batch_gauss_newton(drive_arrays, settings, start):
    """The active-set solver (converged epochs frozen, normal equations from weighted sums,
    closed-form reduced solve) gives the full-batch Gauss-Newton's solutions within 1 mm,
    the same ok flags and satellite counts, including the degenerate epochs."""
    from gnss_outliers.features.wls import solve_epochs
    epoch, clock_idx, K, sv_xyz, y, var, x0 = drive_arrays
    x0 = x0 if start == "x0" else None
    n_ep = int(epoch.max()) + 1
    got = solve_epochs(np.arange(n_ep, dtype=float), epoch, clock_idx, K, sv_xyz, y, var,
                       settings, x0)
    ref = _reference_epochs(epoch, clock_idx, K, sv_xyz, y, var, settings, x0)
    np.testing.assert_array_equal(got[2], ref[2])                      # ok
    np.testing.assert_array_equal(got[3], ref[3])                      # n_sats
    assert not got[2][10] and got[3][10] == 3                          # under-determined
    assert got[2].sum() >= n_ep - 3
    for a, b in zip((got[0], got[1], got[4]), (ref[0], ref[1], ref[4])):
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-3, equal_nan=True)


def test_sorted_columns_input_is_copied_not_shared(rng):
    """Observations already in (time, sv_id) order skip the sort but still come back as a
    new table over copied columns; the input is left as it was."""
    from gnss_outliers.features.columns import Columns
    sv = _sats(8, rng)
    frames = [_obs(t, sv, ["C"] * 4 + ["G"] * 4, {"G": 10.0, "C": -5.0}) for t in (0.0, 1.0)]
    obs = Columns.of(pd.concat(frames).sort_values(["time_gps_s", "sv_id"]))
    before = {k: obs[k].copy() for k in obs.columns}
    wls, out = solve_wls(obs, PLAIN)
    shuffled, out2 = solve_wls(obs.take(np.arange(len(obs))[::-1]), PLAIN)
    assert "residual_ls_m" not in obs.columns
    for k, v in before.items():
        np.testing.assert_array_equal(obs[k], v)
        assert not np.shares_memory(out[k], obs[k])
    np.testing.assert_array_equal(out["residual_ls_m"], out2["residual_ls_m"])
    np.testing.assert_array_equal(wls["x_m"], shuffled["x_m"])
    assert wls["ok"].all()


@pytest.mark.parametrize("settings", [PLAIN, WlsSettings()], ids=["plain", "cauchy"])
def test_an_epoch_solution_does_not_depend_on_the_other_epochs(drive_arrays, settings):
    """The same epoch solved in another batch (other padding, other epochs iterating with
    it) gives the same bits: features from the WLS stay causal."""
    from gnss_outliers.features.wls import solve_epochs
    epoch, clock_idx, K, sv_xyz, y, var, _ = drive_arrays
    n_ep = int(epoch.max()) + 1
    full = solve_epochs(np.arange(n_ep, dtype=float), epoch, clock_idx, K, sv_xyz, y, var,
                        settings)
    for keep_ep in (np.arange(n_ep // 2), np.arange(1, n_ep, 3)):
        rows = np.isin(epoch, keep_ep)
        sub_epoch = np.searchsorted(keep_ep, epoch[rows])
        part = solve_epochs(np.arange(len(keep_ep), dtype=float), sub_epoch, clock_idx[rows],
                            K, sv_xyz[rows], y[rows], var[rows], settings)
        np.testing.assert_array_equal(part[0], full[0][keep_ep])
        np.testing.assert_array_equal(part[1], full[1][keep_ep])
        np.testing.assert_array_equal(part[2], full[2][keep_ep])
        np.testing.assert_array_equal(part[4], full[4][rows])


def test_reused_work_memory_and_robust_weights_in_place(drive_arrays):
    """A solve after another (bigger, robust, of other epochs) reuses its work memory and
    gives the same bits as the first time; the robust kernels written in place are the
    formulas."""
    from gnss_outliers.features import wls
    epoch, clock_idx, K, sv_xyz, y, var, _ = drive_arrays
    n_ep = int(epoch.max()) + 1
    rows = epoch < n_ep // 2
    args = (np.arange(n_ep // 2, dtype=float), epoch[rows], clock_idx[rows], K, sv_xyz[rows],
            y[rows], var[rows], PLAIN)
    wls._POOL.clear()
    first = wls.solve_epochs(*args)
    wls.solve_epochs(np.arange(n_ep, dtype=float), epoch, clock_idx, K, sv_xyz, y, var,
                     WlsSettings(robust="huber"))
    assert wls._POOL
    again = wls.solve_epochs(*args)
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a, b)
    u = np.array([-5.0, -2.0, 0.0, 0.5, 2.0, 3.0, np.nan])
    a = np.maximum(np.abs(u), 1e-12)
    for kind, want in (("cauchy", 1.0 / (1.0 + (u / 2.0) ** 2)),
                       ("huber", np.where(np.abs(u) <= 2.0, 1.0, 2.0 / a)),
                       ("none", np.ones_like(u))):
        got = u.copy()
        wls._robust_weight(got, kind, 2.0, out=got)
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(wls._robust_weight(u, kind, 2.0), want)
    with pytest.raises(ValueError, match="unknown robust kernel"):
        wls._robust_weight(u, "tukey", 2.0)
