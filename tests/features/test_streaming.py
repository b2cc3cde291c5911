"""Chunked feature building equals the one-shot run, across chunk boundaries."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from gnss_outliers.features.assemble import build_features
from gnss_outliers.features.geometry import elevation_azimuth, geodetic_to_ecef, sagnac_m
from gnss_outliers.features.labels import make_labels
from gnss_outliers.features.schemas import FEATURES
from gnss_outliers.features.streaming import (StreamSettings, chunk_observations,
                                              generated_chunks, stream_features)
from gnss_outliers.features.synthetic.orbits import build_constellations, sv_position_ecef
from gnss_outliers.features.tables import read_partitioned
from gnss_outliers.features.wls import WlsSettings, solve_wls

T0 = 1240488000.0


def _drive(t_start, t_end, rate_hz=2.0, seed=7):
    """A small open-road drive: constellation geometry, clocks, noise and NLOS biases drawn
    from a generator seeded by the epoch index, so any time window is reproducible."""
    const = build_constellations(("G", "C"), seed=1)
    k0, k1 = int(np.ceil((t_start - T0) * rate_hz)), int(np.ceil((t_end - T0) * rate_hz))
    rows = []
    for k in range(k0, k1):
        t = T0 + k / rate_hz
        rng = np.random.default_rng([seed, k])
        rx = geodetic_to_ecef(np.radians(22.3), np.radians(114.17) + 1e-6 * k, 10.0)
        sv, _ = sv_position_ecef(const, np.full(const.n_sats, t))
        el, az = elevation_azimuth(rx, sv)
        vis = el > 10.0
        n = int(vis.sum())
        s = sv[vis]
        nlos = rng.random(n) < 0.3
        err = rng.normal(0, 2.0, n) + np.where(nlos, rng.uniform(10, 80, n), 0.0)
        clock = np.where(const.gnss[vis] == "G", 3.0e4 + 50 * k / rate_hz, 2.9e4)
        pr = np.linalg.norm(s - rx, axis=1) + sagnac_m(rx, s) + clock + err
        rows.append(pd.DataFrame({
            "time_gps_s": t, "sv_id": const.sv_id[vis], "gnss": const.gnss[vis],
            "pseudorange_m": pr, "cn0_dbhz": np.where(nlos, 28.0, 42.0) + rng.normal(0, 2, n),
            "x_sv_m": s[:, 0], "y_sv_m": s[:, 1], "z_sv_m": s[:, 2], "clock_sv_m": 0.0,
            "iono_m": 0.0, "tropo_m": 0.0, "el_deg": el[vis], "az_deg": az[vis],
            "true_nlos": nlos, "true_pr_error_m": err}))
    return pd.concat(rows, ignore_index=True)


def _one_shot(obs, wls_settings, sequences=None):
    wls, o = solve_wls(obs, wls_settings)
    lab = make_labels(o, o["true_pr_error_m"])
    return build_features(o, lab, "toy", sequences, positions=wls)


KEY = ["time_gps_s", "sv_id"]


@pytest.mark.parametrize("chunk_s", [7.0, 13.5])
def test_chunked_equals_unchunked(tmp_path, chunk_s):
    obs = _drive(T0, T0 + 60.0)
    wls = WlsSettings(rss_window=5)
    seqs = {"a": (T0, T0 + 20.0), "b": (T0 + 20.0, T0 + 45.0)}
    want = _one_shot(obs, wls, seqs)
    rep = stream_features(chunk_observations(obs, chunk_s), tmp_path / "f", "toy",
                          StreamSettings(wls=wls), sequences=seqs)
    got = read_partitioned(tmp_path / "f", FEATURES).sort_values(KEY).reset_index(drop=True)
    assert rep["chunks"] == int(np.ceil(60.0 / chunk_s))
    assert rep["rows_out"] == rep["manifest_rows"] == len(want) == len(got)
    assert set(got["sequence"]) == {"a", "b", "all"}
    pd.testing.assert_frame_equal(got[KEY], want[KEY])
    for c in ("el_deg", "az_deg", "cn0_dbhz", "pr_error_m"):
        np.testing.assert_array_equal(got[c], want[c])
    # per-epoch Gauss-Newton may stop after a different iteration count in another batch
    np.testing.assert_allclose(got["residual_ls_m"], want["residual_ls_m"], atol=1e-3)
    np.testing.assert_allclose(got["rss_ls_m"], want["rss_ls_m"], atol=1e-3)
    assert (got["is_nlos"] == want["is_nlos"]).all()
    assert (got["label_rule"] == "synthetic_truth").all()


def test_without_carry_the_window_breaks(tmp_path):
    """The carry is what makes chunks agree: dropping it changes rss at chunk starts."""
    obs = _drive(T0, T0 + 30.0)
    wls = WlsSettings(rss_window=5)
    want = _one_shot(obs, wls)
    stream_features(chunk_observations(obs, 10.0), tmp_path / "f", "toy",
                    StreamSettings(wls=wls, carry_epochs=0))
    got = read_partitioned(tmp_path / "f", FEATURES).sort_values(KEY).reset_index(drop=True)
    diff = np.abs(got["rss_ls_m"].to_numpy() - want["rss_ls_m"].to_numpy()) > 1e-3
    assert diff.any()
    # only the first rss_window - 1 epochs after each boundary differ
    bad_t = np.unique(got["time_gps_s"][diff] - T0)
    assert set(np.round(bad_t, 3)) <= {10.0, 10.5, 11.0, 11.5, 20.0, 20.5, 21.0, 21.5}


def test_generated_chunks_windows_and_order_check(tmp_path):
    calls = []

    def make(a, b):
        calls.append((a - T0, b - T0))
        return _drive(a, b)

    rep = stream_features(generated_chunks(make, T0, 25.0, 10.0), tmp_path / "g", "toy")
    assert calls == [(0.0, 10.0), (10.0, 20.0), (20.0, 25.0)]
    assert rep["chunks"] == 3 and rep["rows_out"] == len(read_partitioned(tmp_path / "g",
                                                                          FEATURES))
    obs = _drive(T0, T0 + 10.0)
    with pytest.raises(ValueError, match="not after"):
        stream_features([obs, obs], tmp_path / "h", "toy")
    # a failed stream leaves no manifest behind
    with pytest.raises(Exception, match="incomplete"):
        read_partitioned(tmp_path / "h", FEATURES)
