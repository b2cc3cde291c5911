"""Causal per-satellite windows and epoch sets."""

from __future__ import annotations

import numpy as np
import pandas as pd

from gnss_outliers.features.windows import epoch_sets, track_windows


def _tiny():
    # G01 at t = 0, 1, 2, then a gap to 10, 11; G02 at 0 and 2 (one missed epoch)
    rows = [(0, "G01", 1.0), (1, "G01", 2.0), (2, "G01", 3.0), (10, "G01", 4.0), (11, "G01", 5.0),
            (0, "G02", 10.0), (2, "G02", 20.0)]
    return pd.DataFrame(rows, columns=["time_gps_s", "sv_id", "cn0_dbhz"]).astype(
        {"time_gps_s": float})


def test_windows_hand_worked():
    df = _tiny()
    x, m = track_windows(df, 3, ["cn0_dbhz"], max_gap_s=3.0)
    assert x.shape == (7, 3, 1) and m.shape == (7, 3)
    np.testing.assert_array_equal(x[2, :, 0], [1, 2, 3])
    np.testing.assert_array_equal(m[2], [True, True, True])
    np.testing.assert_array_equal(x[3, :, 0], [0, 0, 4])      # gap of 8 s breaks the track
    np.testing.assert_array_equal(m[3], [False, False, True])
    np.testing.assert_array_equal(x[4, :, 0], [0, 4, 5])
    np.testing.assert_array_equal(x[6, :, 0], [0, 10, 20])    # a 2 s step continues it
    x1, m1 = track_windows(df, 3, ["cn0_dbhz"], max_gap_s=1.5)
    np.testing.assert_array_equal(m1[6], [False, False, True])
    assert np.all(m[:, -1])
    # row order preserved: the windows follow the rows
    perm = np.array([6, 0, 3, 1, 5, 2, 4])
    xp, mp = track_windows(df.iloc[perm], 3, ["cn0_dbhz"], max_gap_s=3.0)
    np.testing.assert_array_equal(xp, x[perm])
    np.testing.assert_array_equal(mp, m[perm])


def test_windows_are_causal():
    rng = np.random.default_rng(1)
    n_ep, sats = 60, ["G01", "G02", "C03", "E04"]
    df = pd.DataFrame([(float(t), s) for t in range(n_ep) for s in sats if rng.random() > 0.15],
                      columns=["time_gps_s", "sv_id"])
    df["a"] = rng.normal(size=len(df))
    df["b"] = rng.normal(size=len(df))
    x, m = track_windows(df, 6, ["a", "b"])
    cut = 30.0
    later = df.time_gps_s > cut
    df2 = df.copy()
    df2.loc[later, ["a", "b"]] = 1e6      # change the future: past windows must not move
    x2, m2 = track_windows(df2, 6, ["a", "b"])
    past = ~later.to_numpy()
    np.testing.assert_array_equal(x2[past], x[past])
    np.testing.assert_array_equal(m2[past], m[past])
    # dropping future rows entirely leaves past windows unchanged too
    x3, m3 = track_windows(df[past], 6, ["a", "b"])
    np.testing.assert_array_equal(x3, x[past])
    assert np.all(x[~m] == 0)


def test_tracks_split_by_sequence():
    df = pd.DataFrame({"time_gps_s": [0.0, 1.0, 0.5, 1.5], "sv_id": ["G01"] * 4,
                       "sequence": ["s1", "s1", "s2", "s2"], "v": [1.0, 2.0, 3.0, 4.0]})
    x, m = track_windows(df, 2, ["v"])
    np.testing.assert_array_equal(x[:, :, 0], [[0, 1], [1, 2], [0, 3], [3, 4]])


def test_epoch_sets_shapes_and_rows():
    df = _tiny()
    es = epoch_sets(df, 3, ["cn0_dbhz"], max_gap_s=3.0)
    times = sorted(df.time_gps_s.unique())
    assert es.x.shape == (len(times), 2, 3, 1) and es.mask.shape == (len(times), 2, 3)
    np.testing.assert_array_equal(es.time_gps_s, times)
    x, m = track_windows(df, 3, ["cn0_dbhz"], max_gap_s=3.0)
    v = es.valid
    assert v.sum() == len(df) and sorted(es.rows[v]) == list(range(len(df)))
    np.testing.assert_array_equal(es.x[v], x[es.rows[v]])
    np.testing.assert_array_equal(es.mask[v], m[es.rows[v]])
    assert not es.mask[~v].any() and np.all(es.x[~v] == 0)
    # epoch t=1 holds only G01, in slot 0; slot 1 is padding
    e1 = times.index(1.0)
    assert es.rows[e1, 1] == -1 and df.sv_id[es.rows[e1, 0]] == "G01"
