"""The receiver-invariant features as they were computed before the many-epoch step: one
epoch at a time, one satellite at a time, in plain Python (frozen; the oracle the
package's implementation is pinned to, value for value, in ``test_invariant.py``).

Not used by the package. ``InvariantSettings`` and ``signal_key`` are the package's own
(the settings and the signal keys are definitions, not arithmetic)."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pandas as pd

from gnss_outliers.features.constants import C_MPS, F_B1I_HZ, F_G1_BASE_HZ, F_L1_HZ
from gnss_outliers.features.feature_sets import INVARIANT_COLUMNS
from gnss_outliers.features.geometry import ecef_to_geodetic, enu_rotation
from gnss_outliers.features.invariant import InvariantSettings, signal_key

#: carrier assumed per constellation when an observation carries no ``freq_hz``
_DEFAULT_FREQ_HZ = {"G": F_L1_HZ, "E": F_L1_HZ, "J": F_L1_HZ, "S": F_L1_HZ, "C": F_B1I_HZ,
                    "R": F_G1_BASE_HZ}
_MAD_TO_SIGMA = 1.4826


def _median(x: np.ndarray) -> float:
    return quantile(x, 0.5)


def quantile(values: np.ndarray, q: float) -> float:
    """The ``q`` quantile of a 1-D array, linear between order statistics (numpy's default
    method), by partial sorting."""
    n = len(values)
    h = q * (n - 1)
    k = int(h)
    if k + 1 >= n:
        return float(np.partition(values, n - 1)[n - 1])
    part = np.partition(values, (k, k + 1))
    return float(part[k] + (h - k) * (part[k + 1] - part[k]))


class _Envelope:
    """Ring buffers of C/N0 per elevation bin for one signal (or for the whole receiver).
    A bin's quantile is recomputed once ``refresh`` new samples have arrived (every sample
    until it first has ``min_samples``)."""

    def __init__(self, n_bins: int, size: int, q: float, min_samples: int, refresh: int):
        self.buf = np.full((n_bins, size), np.nan)
        self.count = [0] * n_bins
        self.pos = [0] * n_bins
        self.fresh = [0] * n_bins          # samples since the bin's last recomputation
        self.value = np.full(n_bins, np.nan)
        self.size, self.q, self.min_samples, self.refresh = size, q, min_samples, refresh

    def add(self, bins, cn0) -> None:
        touched = set()
        for b, c in zip(bins, cn0):
            self.buf[b, self.pos[b]] = c
            self.pos[b] = (self.pos[b] + 1) % self.size
            self.count[b] = min(self.count[b] + 1, self.size)
            self.fresh[b] += 1
            touched.add(b)
        for b in touched:
            n = self.count[b]
            if n < self.min_samples:
                continue
            if self.fresh[b] >= self.refresh or not np.isfinite(self.value[b]):
                self.value[b] = quantile(self.buf[b, :n], self.q)
                self.fresh[b] = 0


class InvariantFeatureState:
    """The causal state of one receiver's invariant features (see the module docstring).

    ``update(...)`` takes one epoch (arrays over its satellites) and returns the feature
    columns for them; memory is bounded by the settings whatever the drive's length.
    """

    def __init__(self, settings: InvariantSettings = InvariantSettings()):
        self.s = settings
        self.n_bins = int(np.ceil(90.0 / settings.elevation_bin_deg))
        self.centres = (np.arange(self.n_bins) + 0.5) * settings.elevation_bin_deg
        self.signals: dict[str, _Envelope] = {}
        self.pooled = self._new_envelope()
        self.tracks: dict[str, list] = {}     # sv -> [t_last, t_acq, ema_cn0, ema_rz, pr, dop]
        self.n_recent: deque = deque(maxlen=settings.sats_window_epochs)
        self.positions: deque = deque()       # (t, xyz) of recent epochs with a position
        self.heading_rad: float | None = None
        self._enu: tuple | None = None        # (origin, ECEF->ENU rotation) of the heading
        self.t_last: float | None = None

    # ------------------------------------------------------------------ envelope
    def _new_envelope(self) -> _Envelope:
        s = self.s
        return _Envelope(self.n_bins, s.envelope_samples, s.envelope_quantile,
                         s.envelope_min_samples, s.envelope_refresh)

    def _bins(self, el_deg: np.ndarray) -> np.ndarray:
        return np.clip((np.asarray(el_deg) // self.s.elevation_bin_deg).astype(np.int64), 0,
                       self.n_bins - 1)

    def envelope_curve(self, key: str) -> np.ndarray:
        """The LOS envelope of signal ``key`` per elevation bin (dB-Hz; NaN where no value
        can be given yet), with the fallbacks of the module docstring except the last."""
        env = self.signals.get(key)
        v = env.value.copy() if env is not None else np.full(self.n_bins, np.nan)
        miss = ~np.isfinite(v)
        v[miss] = self.pooled.value[miss]
        ok = np.isfinite(v)
        if ok.any() and not ok.all():
            idx = np.flatnonzero(ok)
            near = idx[np.argmin(np.abs(np.arange(self.n_bins)[:, None] - idx[None, :]), axis=1)]
            v = v[near]
        return v

    def envelope(self, key: str, el_deg) -> np.ndarray:
        """The envelope of signal ``key`` at elevations ``el_deg``, interpolated between
        bin centres (NaN before any bin of the receiver is filled)."""
        curve = self.envelope_curve(key)
        return np.interp(np.asarray(el_deg, np.float64), self.centres, curve)

    # ------------------------------------------------------------------ one epoch
    def update(self, time_gps_s: float, sv_id, gnss, cn0_dbhz, el_deg, az_deg, residual_m,
               rss_m, freq_hz=None, pseudorange_m=None, doppler_hz=None,
               receiver_xyz=None) -> dict[str, np.ndarray]:
        """Features of the satellites of one epoch (arrays of equal length), in their order.

        ``receiver_xyz``: the epoch's receiver position (ECEF, m; None or NaN when unknown),
        for the direction of travel. ``freq_hz``, ``pseudorange_m``, ``doppler_hz`` may be
        None (no code-Doppler feature then). The satellites are processed in ``sv_id``
        order, so the order they are given in does not matter."""
        sv = np.asarray([str(x) for x in sv_id], dtype=object)
        n = len(sv)
        order = np.argsort(sv, kind="stable")

        def arr(v):
            if v is None:
                return None
            return np.asarray(v, np.float64).reshape(n)[order]

        out = self._update_sorted(
            float(time_gps_s), sv[order].tolist(), [str(x) for x in np.asarray(gnss)[order]],
            arr(cn0_dbhz), arr(el_deg), arr(az_deg), arr(residual_m), arr(rss_m), arr(freq_hz),
            arr(pseudorange_m), arr(doppler_hz), receiver_xyz)
        inverse = np.empty(n, np.int64)
        inverse[order] = np.arange(n)
        return {c: v[inverse] for c, v in out.items()}

    def _update_sorted(self, t, sv, gn, cn0, el, az, res, rss, freq_hz, pseudorange_m,
                       doppler_hz, receiver_xyz):
        s = self.s
        if self.t_last is not None and t <= self.t_last:
            raise ValueError(f"epoch {t} s is not after the previous epoch {self.t_last} s")
        self.t_last = t
        n = len(sv)
        freq = np.zeros(n) if freq_hz is None else np.nan_to_num(freq_hz)
        out = {c: np.zeros(n) for c in INVARIANT_COLUMNS}
        if n == 0:
            self.n_recent.append(0)
            return out

        # C/N0 envelope: this epoch's samples first (data at t may be used), then the curve
        keys = [signal_key(g, f) for g, f in zip(gn, freq)]
        bins = self._bins(el)
        good = np.isfinite(cn0) & np.isfinite(el)
        for key in set(keys):
            m = np.array([k == key for k in keys]) & good
            if not m.any():
                continue
            env = self.signals.get(key)
            if env is None:
                env = self.signals[key] = self._new_envelope()
            env.add(bins[m].tolist(), cn0[m].tolist())
        self.pooled.add(bins[good].tolist(), cn0[good].tolist())
        ref = np.full(n, np.nan)
        for key in set(keys):
            m = np.array([k == key for k in keys])
            ref[m] = self.envelope(key, el[m])
        if not np.isfinite(ref).all() and good.any():
            ref = np.where(np.isfinite(ref), ref, np.quantile(cn0[good], s.envelope_quantile))
        out["cn0_rel_dbhz"] = cn0 - ref

        # residuals over the epoch's robust spread
        fin = np.isfinite(res)
        if fin.any():
            r = res[fin]
            spread = max(_MAD_TO_SIGMA * _median(np.abs(r - _median(r))), s.spread_floor_m)
        else:
            spread = s.spread_floor_m
        rz = res / spread
        out["residual_z"] = rz
        out["rss_z"] = rss / spread

        # satellites in view, relative to the receiver's recent most
        self.n_recent.append(n)
        out["sats_in_view_frac"][:] = n / max(self.n_recent)

        # direction of travel
        across = np.full(n, 0.5)
        heading = self._heading(t, receiver_xyz)
        if heading is not None:
            across = np.abs(np.sin(np.radians(az) - heading))
        out["across_track"] = across

        # per-satellite history (plain floats: a handful of satellites per epoch)
        rz_l, cn0_l = rz.tolist(), cn0.tolist()
        pr_l = [math.nan] * n if pseudorange_m is None else pseudorange_m.tolist()
        dop_l = [math.nan] * n if doppler_hz is None else doppler_hz.tolist()
        age, dcn0, drz, rate = ([0.0] * n for _ in range(4))
        has_rate = [False] * n
        for i, k in enumerate(sv):
            st = self.tracks.get(k)
            c, r, p_, d_ = cn0_l[i], rz_l[i], pr_l[i], dop_l[i]
            if st is None or t - st[0] > s.max_gap_s:
                self.tracks[k] = [t, t, c, r, p_, d_]
                continue
            dt = t - st[0]
            age[i] = min(t - st[1], s.max_track_age_s)
            a = 1.0 - math.exp(-dt / s.tau_s)
            if math.isfinite(c):
                if math.isfinite(st[2]):
                    dcn0[i] = c - st[2]
                    st[2] += a * (c - st[2])
                else:
                    st[2] = c
            if math.isfinite(r):
                if math.isfinite(st[3]):
                    drz[i] = r - st[3]
                    st[3] += a * (r - st[3])
                else:
                    st[3] = r
            if math.isfinite(p_ + d_ + st[4] + st[5]):
                lam = C_MPS / (freq[i] if freq[i] > 0 else _DEFAULT_FREQ_HZ.get(gn[i], F_L1_HZ))
                rate[i] = (p_ - st[4]) / dt + lam * 0.5 * (d_ + st[5])
                has_rate[i] = True
            st[0], st[4], st[5] = t, p_, d_
        out["track_age_s"] = np.asarray(age)
        out["cn0_change_dbhz"] = np.asarray(dcn0)
        # the residual's change is NaN where the residual is (as the residual itself)
        out["residual_change_z"] = np.where(fin, drz, np.nan)
        code_dop = np.zeros(n)
        if any(has_rate):
            rate_a, ok_a, gna = np.asarray(rate), np.asarray(has_rate), np.asarray(gn)
            for g in set(gn):
                m = (gna == g) & ok_a
                if m.sum() >= 2:
                    code_dop[m] = rate_a[m] - _median(rate_a[m])
        out["code_doppler_mps"] = code_dop
        self._forget(t)
        return out

    def _heading(self, t: float, xyz) -> float | None:
        """Direction of travel (rad from north, clockwise) from positions about
        ``heading_baseline_s`` apart; the last one while the receiver stands still."""
        s = self.s
        if xyz is not None:
            p = np.asarray(xyz, np.float64).reshape(3)
            if np.isfinite(p).all():
                self.positions.append((t, p))
        while self.positions and t - self.positions[0][0] > s.heading_baseline_s:
            self.positions.popleft()
        if len(self.positions) >= 2:
            (t0, p0), (t1, p1) = self.positions[0], self.positions[-1]
            if t1 - t0 >= 0.5 * s.heading_baseline_s:
                if self._enu is None or np.linalg.norm(p1 - self._enu[0]) > 1.0e4:
                    lat, lon, _ = ecef_to_geodetic(p1)
                    self._enu = (p1, enu_rotation(lat, lon))
                e, nth, _ = self._enu[1] @ (p1 - p0)
                if np.hypot(e, nth) >= s.heading_min_move_m:
                    self.heading_rad = float(np.arctan2(e, nth))
        return self.heading_rad

    def _forget(self, t: float) -> None:
        """Drop satellites not seen for longer than a gap (bounded memory)."""
        if len(self.tracks) > 64:
            for k in [k for k, st in self.tracks.items() if t - st[0] > self.s.max_gap_s]:
                del self.tracks[k]


def _column(df: pd.DataFrame, name: str):
    return df[name].to_numpy(np.float64) if name in df.columns else None


def invariant_features(observations: pd.DataFrame, positions: pd.DataFrame | None = None,
                       settings: InvariantSettings = InvariantSettings(),
                       state: InvariantFeatureState | None = None) -> pd.DataFrame:
    """The invariant feature columns of one receiver's observations table (needs
    ``residual_ls_m`` and ``rss_ls_m``), epoch by epoch through one
    :class:`InvariantFeatureState`; rows in the order of ``observations``.

    ``positions``: receiver positions per epoch (a WLS table: ``time_gps_s``, ``x_m``,
    ``y_m``, ``z_m``, optional ``ok``) for ``across_track``; without it that column is 0.5.
    ``state``: a state to continue (a drive processed in time chunks), else a new one with
    ``settings``.
    """
    missing = [c for c in ("time_gps_s", "sv_id", "gnss", "cn0_dbhz", "el_deg", "az_deg",
                           "residual_ls_m", "rss_ls_m") if c not in observations.columns]
    if missing:
        raise ValueError(f"observations lack {missing} for the invariant features")
    t_all = observations["time_gps_s"].to_numpy(np.float64)
    order = np.lexsort((observations["sv_id"].astype(str).to_numpy(), t_all))
    obs = observations.iloc[order]
    t = t_all[order]
    sv = obs["sv_id"].astype(str).to_numpy()
    gn = obs["gnss"].astype(str).to_numpy()
    cols = {c: _column(obs, c) for c in ("cn0_dbhz", "el_deg", "az_deg", "residual_ls_m",
                                          "rss_ls_m", "freq_hz", "pseudorange_m", "doppler_hz")}
    pos_at = {}
    if positions is not None and len(positions):
        p = positions
        if "ok" in p.columns:
            p = p[p["ok"].to_numpy(bool)]
        xyz = p[["x_m", "y_m", "z_m"]].to_numpy(np.float64)
        pos_at = dict(zip(p["time_gps_s"].to_numpy(np.float64).tolist(), xyz))
    state = state if state is not None else InvariantFeatureState(settings)
    out = {c: np.empty(len(obs)) for c in INVARIANT_COLUMNS}
    bounds = np.flatnonzero(np.r_[True, t[1:] != t[:-1], True]) if len(t) else np.array([0])
    for a, b in zip(bounds[:-1], bounds[1:]):
        sl = slice(a, b)
        f = state.update(t[a], sv[sl], gn[sl], cols["cn0_dbhz"][sl], cols["el_deg"][sl],
                         cols["az_deg"][sl], cols["residual_ls_m"][sl], cols["rss_ls_m"][sl],
                         *(None if cols[c] is None else cols[c][sl]
                           for c in ("freq_hz", "pseudorange_m", "doppler_hz")),
                         receiver_xyz=pos_at.get(float(t[a])))
        for c in INVARIANT_COLUMNS:
            out[c][sl] = f[c]
    frame = pd.DataFrame(out)
    inverse = np.empty(len(order), np.int64)
    inverse[order] = np.arange(len(order))
    return frame.iloc[inverse].set_index(observations.index)
