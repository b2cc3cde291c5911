"""Receiver-invariant causal features: the envelope converges to the generator's LOS curve,
nothing reads the future, a constant C/N0 shift changes nothing, hand-worked epochs; the
table (many epochs per step) and the online path (one epoch per step) equal the per-epoch
reference on generated and real drives."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from invariant_reference import invariant_features as reference_features

from gnss_outliers.features.constants import C_MPS, F_L1_HZ
from gnss_outliers.features.feature_sets import (CUSTOM, DEFAULT_FEATURE_SET, FEATURE_SETS,
                                                 INVARIANT_COLUMNS, PAPER_COLUMNS, feature_set,
                                                 feature_set_name)
from gnss_outliers.features.geometry import enu_rotation, geodetic_to_ecef
from gnss_outliers.features.invariant import (InvariantFeatureState, InvariantSettings,
                                              fill_nearest, interp_rows, invariant_features,
                                              signal_key)
from gnss_outliers.features.quantiles import group_quantile, quantile, quantile_rows
from gnss_outliers.features.schemas import FEATURES
from gnss_outliers.features.synthetic.drive import generate_drive, settings_for
from gnss_outliers.features.wls import solve_wls


@pytest.fixture(scope="module")
def dense_drive():
    """A generated deep-urban drive with WLS residuals, and its WLS positions."""
    drive = generate_drive(settings_for("synthetic_dense", duration_s=240.0, seed=2))
    wls, obs = solve_wls(drive.observations)
    return obs, wls


def _run_state(obs, settings=InvariantSettings()):
    st = InvariantFeatureState(settings)
    o = obs.sort_values(["time_gps_s", "sv_id"])
    t = o["time_gps_s"].to_numpy()
    b = np.flatnonzero(np.r_[True, t[1:] != t[:-1], True])
    zeros = np.zeros(len(o))
    for a, e in zip(b[:-1], b[1:]):
        g = o.iloc[a:e]
        st.update(t[a], g["sv_id"], g["gnss"], g["cn0_dbhz"], g["el_deg"], g["az_deg"],
                  zeros[a:e], zeros[a:e])
    return st


def test_envelope_converges_to_the_generators_los_curve():
    # open sky (under 1 % NLOS), no per-satellite offsets or fading: LOS C/N0 at elevation el
    # is 40 + 18 log10(sin el) dB-Hz plus white noise of 1 dB, so the receiver's 90 %
    # envelope must settle on that curve + 1.2816 dB
    s = settings_for("synthetic_open", duration_s=900.0, cn0_sat_sigma_db=0.0,
                     cn0_fading_sigma_db=0.0, cn0_noise_sigma_db=1.0, seed=3)
    obs = generate_drive(s).observations
    assert obs["true_nlos"].mean() < 0.02
    st = _run_state(obs)
    assert set(st.signals) == {"G79", "E79", "C78"}
    expected = (s.cn0_zenith_dbhz + s.cn0_el_slope_db * np.log10(np.sin(np.radians(st.centres)))
                + 1.2816 * s.cn0_noise_sigma_db)
    checked = 0
    for key, env in st.signals.items():
        full = (np.asarray(env.count) >= 300) & (st.centres >= 30.0)
        err = st.envelope_curve(key)[full] - expected[full]
        assert np.all(np.abs(err) < 0.75), (key, err)
        checked += int(full.sum())
    assert checked >= 10
    # interpolated between bin centres, the envelope follows the curve between them too
    el = np.array([40.0, 52.5, 61.0])
    curve = (s.cn0_zenith_dbhz + s.cn0_el_slope_db * np.log10(np.sin(np.radians(el)))
             + 1.2816)
    assert np.all(np.abs(st.envelope("G79", el) - curve) < 0.75)


def test_no_feature_at_t_reads_data_after_t(dense_drive):
    obs, wls = dense_drive
    want = invariant_features(obs, wls)
    t = obs["time_gps_s"].to_numpy()
    cut = np.quantile(np.unique(t), 0.5)
    rng = np.random.default_rng(0)
    future = t > cut
    bad = obs.copy()
    for col in ("cn0_dbhz", "residual_ls_m", "rss_ls_m", "el_deg", "az_deg", "pseudorange_m",
                "doppler_hz"):
        bad.loc[future, col] = bad.loc[future, col] + rng.normal(0, 30, future.sum())
    bad_wls = wls.copy()
    late = bad_wls["time_gps_s"].to_numpy() > cut
    bad_wls.loc[late, ["x_m", "y_m"]] += rng.normal(0, 500, (late.sum(), 2))
    # and drop some future rows altogether
    bad = bad.drop(index=bad.index[future][::3])
    got = invariant_features(bad, bad_wls)
    past = ~future
    pd.testing.assert_frame_equal(got.loc[obs.index[past]], want.loc[obs.index[past]])
    assert not np.allclose(got.loc[got.index.intersection(obs.index[future]), "cn0_rel_dbhz"],
                           want.loc[got.index.intersection(obs.index[future]), "cn0_rel_dbhz"])


def test_a_constant_cn0_shift_leaves_every_invariant_feature_unchanged(dense_drive):
    obs, wls = dense_drive
    base = invariant_features(obs, wls)
    shifted = obs.copy()
    shifted["cn0_dbhz"] += 11.7   # a NovAtel against a phone, same sky
    got = invariant_features(shifted, wls)
    np.testing.assert_allclose(got.to_numpy(), base.to_numpy(), rtol=0, atol=1e-9)
    # the raw C/N0 rule, by contrast, sees a different receiver
    assert not np.allclose(shifted["cn0_dbhz"], obs["cn0_dbhz"])


def test_online_epochs_equal_the_table_and_rows_keep_their_order(dense_drive):
    obs, wls = dense_drive
    shuffled = obs.sample(frac=1.0, random_state=1)
    table = invariant_features(shuffled, wls)
    assert table.index.equals(shuffled.index)
    st = InvariantFeatureState()
    pos = dict(zip(wls["time_gps_s"], wls[["x_m", "y_m", "z_m"]].to_numpy()))
    ok = dict(zip(wls["time_gps_s"], wls["ok"]))
    for t, g in obs.sort_values(["time_gps_s", "sv_id"]).groupby("time_gps_s", sort=True):
        f = st.update(t, g["sv_id"], g["gnss"], g["cn0_dbhz"], g["el_deg"], g["az_deg"],
                      g["residual_ls_m"], g["rss_ls_m"], g.get("freq_hz"),
                      g["pseudorange_m"], g["doppler_hz"], pos[t] if ok[t] else None)
        for c in INVARIANT_COLUMNS:
            np.testing.assert_array_equal(f[c], table.loc[g.index, c].to_numpy())


def test_residual_spread_and_track_history_by_hand():
    st = InvariantFeatureState(InvariantSettings(tau_s=3.0))
    sv = ["G01", "G02", "G03", "G04", "G05"]
    el = [60.0, 50.0, 40.0, 30.0, 20.0]
    res = np.array([1.0, 2.0, 3.0, 10.0, -1.0])
    f0 = st.update(100.0, sv, ["G"] * 5, [40, 41, 42, 43, 44], el, [0] * 5, res, 2 * res)
    # median 2, |r - 2| = 1 0 1 8 3, MAD 1 -> spread 1.4826 m
    np.testing.assert_allclose(f0["residual_z"], res / 1.4826)
    np.testing.assert_allclose(f0["rss_z"], 2 * res / 1.4826)
    assert np.all(f0["track_age_s"] == 0) and np.all(f0["cn0_change_dbhz"] == 0)
    f1 = st.update(101.0, sv[:4], ["G"] * 4, [43, 41, 42, 43], el[:4], [0] * 4,
                   np.array([0.3, 0.1, -0.1, -0.3]), np.zeros(4))
    # MAD of a tight epoch is below the floor: the floor (0.3 m) is the spread
    np.testing.assert_allclose(f1["residual_z"], np.array([0.3, 0.1, -0.1, -0.3]) / 0.3)
    np.testing.assert_allclose(f1["cn0_change_dbhz"], [3, 0, 0, 0])
    assert np.all(f1["track_age_s"] == 1.0)
    assert np.all(f1["sats_in_view_frac"] == 4 / 5)
    a = 1 - math.exp(-1 / 3)
    f2 = st.update(102.0, sv[:1], ["G"], [40], el[:1], [0], [0.0], [0.0])
    np.testing.assert_allclose(f2["cn0_change_dbhz"], [40 - (40 + a * 3)])
    # a gap longer than max_gap_s restarts the track
    f3 = st.update(110.0, sv[:1], ["G"], [40], el[:1], [0], [0.0], [0.0])
    assert f3["track_age_s"][0] == 0 and f3["cn0_change_dbhz"][0] == 0


def test_code_doppler_inconsistency_by_hand():
    st = InvariantFeatureState()
    lam = C_MPS / F_L1_HZ
    sv, dop = ["G01", "G02", "G03"], np.array([1000.0, -500.0, 200.0])
    pr0 = np.array([2.0e7, 2.1e7, 2.2e7])
    drift = 50.0   # receiver clock drift, m/s: common to every satellite
    extra = np.array([0.0, 0.0, 5.0])   # G03's path lengthens by 5 m/s more than Doppler says
    common = dict(gnss=["G"] * 3, cn0_dbhz=[40] * 3, el_deg=[50] * 3, az_deg=[0] * 3,
                  residual_m=np.zeros(3), rss_m=np.zeros(3), freq_hz=[F_L1_HZ] * 3)
    st.update(0.0, sv, pseudorange_m=pr0, doppler_hz=dop, **common)
    pr1 = pr0 + 0.5 * (-lam * dop + drift + extra)
    f = st.update(0.5, sv, pseudorange_m=pr1, doppler_hz=dop, **common)
    np.testing.assert_allclose(f["code_doppler_mps"], extra, atol=1e-6)
    # without Doppler the column is zero
    g = InvariantFeatureState().update(0.0, sv, **common)
    assert np.all(g["code_doppler_mps"] == 0)


def test_across_track_follows_the_direction_of_travel():
    st = InvariantFeatureState(InvariantSettings(heading_baseline_s=4.0,
                                                 heading_min_move_m=20.0))
    p0 = np.asarray(geodetic_to_ecef(np.radians(22.3), np.radians(114.17), 10.0)).reshape(3)
    north = enu_rotation(np.radians(22.3), np.radians(114.17))[1]
    args = dict(gnss=["G"] * 3, cn0_dbhz=[40] * 3, el_deg=[50] * 3, az_deg=[0.0, 90.0, 225.0],
                residual_m=np.zeros(3), rss_m=np.zeros(3))
    first = st.update(0.0, ["G01", "G02", "G03"], receiver_xyz=p0, **args)
    assert np.all(first["across_track"] == 0.5)      # direction not known yet
    for k in range(1, 6):                              # 10 m/s to the north
        f = st.update(float(k), ["G01", "G02", "G03"], receiver_xyz=p0 + 10.0 * k * north,
                      **args)
    np.testing.assert_allclose(f["across_track"], [0.0, 1.0, math.sqrt(0.5)], atol=1e-3)
    # standing still keeps the last direction
    for k in range(6, 12):
        f = st.update(float(k), ["G01", "G02", "G03"], receiver_xyz=p0 + 50.0 * north, **args)
    np.testing.assert_allclose(f["across_track"], [0.0, 1.0, math.sqrt(0.5)], atol=1e-3)


def test_memory_is_bounded():
    s = InvariantSettings(envelope_samples=50, sats_window_epochs=20)
    st = InvariantFeatureState(s)
    rng = np.random.default_rng(0)
    for k in range(400):
        sv = [f"G{(k + j) % 200:03d}" for j in range(12)]   # satellites keep changing
        st.update(float(k) * 4.0, sv, ["G"] * 12, rng.normal(40, 3, 12),
                  rng.uniform(10, 90, 12), rng.uniform(0, 360, 12), rng.normal(0, 1, 12),
                  np.ones(12))
    assert len(st.tracks) <= 64 + 12
    assert len(st.n_recent) == 20
    assert st.signals["G79"].buf.shape == (9, 50) and max(st.signals["G79"].count) == 50


def test_quantile_and_signal_keys():
    x = np.random.default_rng(1).normal(size=101)
    for q in (0.0, 0.1, 0.5, 0.9, 1.0):
        assert quantile(x.copy(), q) == pytest.approx(np.quantile(x, q), abs=1e-12)
    assert signal_key("G", 1575.42e6) == "G79" == signal_key("G", float("nan"))
    assert signal_key("R", 1602e6 + 6 * 562.5e3) == signal_key("R", 1602e6 - 7 * 562.5e3)
    assert signal_key("C", 1561.098e6) == "C78"
    assert signal_key("G", 1176.45e6) == "G59"


def test_settings_are_checked():
    with pytest.raises(ValueError, match="envelope_quantile"):
        InvariantSettings(envelope_quantile=1.0)
    with pytest.raises(ValueError, match="envelope_samples"):
        InvariantSettings(envelope_samples=0)
    with pytest.raises(ValueError, match="tau_s"):
        InvariantSettings(tau_s=0.0)
    st = InvariantFeatureState()
    st.update(10.0, ["G01"], ["G"], [40], [50], [0], [0], [0])
    with pytest.raises(ValueError, match="not after"):
        st.update(10.0, ["G01"], ["G"], [40], [50], [0], [0], [0])


def test_the_feature_set_registry():
    assert feature_set("paper").columns == PAPER_COLUMNS
    assert DEFAULT_FEATURE_SET in FEATURE_SETS
    for s in FEATURE_SETS.values():
        assert feature_set_name(s.columns) == s.name
        assert set(s.columns) <= set(FEATURES.names)   # every column is declared
    assert set(INVARIANT_COLUMNS) <= set(FEATURES.names)
    assert feature_set_name(("el_deg", "cn0_dbhz")) == CUSTOM
    with pytest.raises(ValueError, match="unknown feature set 'nope'.*paper"):
        feature_set("nope")


# --------------------------------------------------------------------------- the many-epoch step
# The table is computed by ``InvariantFeatureState.update_epochs`` over blocks of epochs; the
# online path calls the same step with one epoch. Both are pinned, value for value, to the
# per-epoch, per-satellite implementation they replaced (``invariant_reference``, frozen).

def _assert_identical(got: pd.DataFrame, want: pd.DataFrame):
    assert got.index.equals(want.index) and list(got.columns) == list(want.columns)
    for c in want.columns:
        np.testing.assert_array_equal(got[c].to_numpy(), want[c].to_numpy(), err_msg=c)


def _online(obs, wls, settings=InvariantSettings()):
    """The features of ``obs`` through ``update`` epoch by epoch (rows in ``obs`` order)."""
    st = InvariantFeatureState(settings)
    okw = wls[wls["ok"].to_numpy(bool)]
    pos = dict(zip(okw["time_gps_s"], okw[["x_m", "y_m", "z_m"]].to_numpy()))
    o = obs.sort_values("time_gps_s", kind="stable")
    t = o["time_gps_s"].to_numpy()
    cols = {c: (o[c].to_numpy() if c in o.columns else None)
            for c in ("sv_id", "gnss", "cn0_dbhz", "el_deg", "az_deg", "residual_ls_m",
                      "rss_ls_m", "freq_hz", "pseudorange_m", "doppler_hz")}
    out = np.empty((len(o), len(INVARIANT_COLUMNS)))
    b = np.flatnonzero(np.r_[True, t[1:] != t[:-1], True])
    for a, e in zip(b[:-1], b[1:]):
        f = st.update(t[a], *(None if v is None else v[a:e] for v in cols.values()),
                      receiver_xyz=pos.get(t[a]))
        out[a:e] = np.column_stack([f[c] for c in INVARIANT_COLUMNS])
    return pd.DataFrame(out, index=o.index, columns=list(INVARIANT_COLUMNS)).loc[obs.index], st


def _pinned(obs, wls, settings=InvariantSettings()):
    want = reference_features(obs, wls, settings)
    _assert_identical(invariant_features(obs, wls, settings), want)
    online, _ = _online(obs, wls, settings)
    _assert_identical(online, want)
    return want


def test_the_table_and_the_online_path_equal_the_per_epoch_reference():
    # 10 Hz: the ring buffers fill and wrap (600 samples), refreshes every few epochs
    drive = generate_drive(settings_for("synthetic_suburban", duration_s=70.0, rate_hz=10.0,
                                        seed=7))
    wls, obs = solve_wls(drive.observations)
    obs = obs.sample(frac=1.0, random_state=3)          # any row order
    want = _pinned(obs, wls)
    assert np.isfinite(want["cn0_rel_dbhz"]).mean() > 0.99
    assert (want["code_doppler_mps"] != 0).any() and (want["across_track"] != 0.5).any()


def test_other_settings_equal_the_per_epoch_reference(dense_drive):
    # a small envelope, frequent refreshes, a short window and odd bins
    obs, wls = dense_drive
    _pinned(obs, wls, InvariantSettings(envelope_samples=37, envelope_min_samples=4,
                                        envelope_refresh=3, sats_window_epochs=17,
                                        elevation_bin_deg=7.0, tau_s=1.5, max_gap_s=1.5))


@pytest.mark.real_data
def test_the_table_equals_the_per_epoch_reference_on_a_real_drive(tst_dir):
    from gnss_outliers.features.ingest import IngestSettings
    from gnss_outliers.features.preprocess import PreprocessSettings
    from gnss_outliers.features.readers import reader_spec
    files = {"obs": tst_dir / "COM3_190428_124409.obs",
             "nav": [tst_dir / "hksc1180.19n", tst_dir / "hksc1180.19b"]}
    r = reader_spec("rinex").load()(files, {}, IngestSettings(
        preprocess=PreprocessSettings(constellations=("G", "C")))).frames()
    want = _pinned(r.observations, r.wls)
    assert len(want) > 5000 and set(r.observations["gnss"]) == {"G", "C"}


def test_blocks_and_continued_states_do_not_change_a_value(dense_drive, monkeypatch):
    import gnss_outliers.features.invariant as inv
    obs, wls = dense_drive
    want = invariant_features(obs, wls)
    monkeypatch.setattr(inv, "CHUNK_EPOCHS", 7)
    _assert_identical(invariant_features(obs, wls), want)
    # a drive in two time chunks through one state (the streaming features)
    t = obs["time_gps_s"].to_numpy()
    cut = np.quantile(np.unique(t), 0.4)
    st = InvariantFeatureState()
    a = invariant_features(obs[t <= cut], wls, state=st)
    b = invariant_features(obs[t > cut], wls, state=st)
    _assert_identical(pd.concat([a, b]).loc[obs.index], want)


def test_cutting_the_drive_never_changes_an_earlier_row(dense_drive):
    obs, wls = dense_drive
    want = invariant_features(obs, wls)
    times = np.unique(obs["time_gps_s"])
    for cut in (times[3], times[len(times) // 3], times[-2]):
        keep = obs["time_gps_s"].to_numpy() <= cut
        _assert_identical(invariant_features(obs[keep], wls), want[keep])


def test_the_states_after_the_table_and_after_the_epochs_are_the_same(dense_drive):
    obs, wls = dense_drive
    st = InvariantFeatureState()
    invariant_features(obs, wls, state=st)
    _, online = _online(obs, wls)
    assert st.t_last == online.t_last and list(st.n_recent) == list(online.n_recent)
    assert st.heading_rad == online.heading_rad
    assert set(st.signals) == set(online.signals)
    for key, env in st.signals.items():
        other = online.signals[key]
        np.testing.assert_array_equal(env.buf, other.buf)
        np.testing.assert_array_equal(env.value, other.value)
        assert (env.count, env.pos, env.fresh) == (other.count, other.pos, other.fresh)
    np.testing.assert_array_equal(st.pooled.buf, online.pooled.buf)
    live = {k: v for k, v in online.tracks.items() if st.t_last - v[0] <= 3.0}
    assert {k: st.tracks[k] for k in live} == live


def test_the_kernels_match_numpy():
    rng = np.random.default_rng(4)
    xp = (np.arange(9) + 0.5) * 10.0
    fp = rng.normal(40, 5, (50, 9))
    fp[rng.random(fp.shape) < 0.3] = np.nan
    fp = fill_nearest(fp)
    x = np.r_[rng.uniform(-10, 100, 2000), xp, [np.nan, 0.0, 90.0, 5.0, 85.0]]
    row = rng.integers(0, 50, len(x))
    want = np.array([np.interp(v, xp, fp[r]) for v, r in zip(x, row)])
    np.testing.assert_array_equal(interp_rows(x, xp, fp, row), want)
    one = np.array([[41.5]])
    np.testing.assert_array_equal(interp_rows(np.array([np.nan, 3.0, 80.0]), np.array([45.0]),
                                              one, np.zeros(3, int)),
                                  np.interp([np.nan, 3.0, 80.0], [45.0], [41.5]))
    # nearest filled bin, the lower on a tie; rows with nothing filled stay empty
    v = np.array([[np.nan, 1.0, np.nan, np.nan, 2.0, np.nan], [np.nan] * 6])
    np.testing.assert_array_equal(fill_nearest(v)[0], [1, 1, 1, 2, 2, 2])
    assert np.isnan(fill_nearest(v)[1]).all()
    # quantiles: the same values as numpy's default method, row by row and group by group
    m = rng.normal(size=(30, 41)).round(1)              # ties
    for q in (0.0, 0.1, 0.5, 0.9, 1.0):
        np.testing.assert_allclose(quantile_rows(m, q), np.quantile(m, q, axis=1),
                                   rtol=0, atol=1e-12)
        np.testing.assert_array_equal(quantile_rows(m, q), [quantile(r, q) for r in m])
    vals, grp = rng.normal(size=500).round(2), rng.integers(0, 60, 500)
    g, med = group_quantile(vals, grp, 0.5)
    np.testing.assert_array_equal(g, np.unique(grp))
    np.testing.assert_array_equal(med, [quantile(vals[grp == k], 0.5) for k in g])


def test_a_satellite_twice_in_an_epoch_is_taken_row_after_row(dense_drive):
    # (without Doppler: the code rate of a repeated row would divide by a zero time step)
    obs, wls = dense_drive
    obs = obs.drop(columns=["pseudorange_m", "doppler_hz"])
    twice = pd.concat([obs, obs.iloc[::50].assign(cn0_dbhz=lambda d: d["cn0_dbhz"] - 3.0)],
                      ignore_index=True)
    want = _pinned(twice, wls)
    assert (want.loc[len(obs):, "cn0_change_dbhz"] != 0).any()
