"""Receiver-invariant, causal per-satellite features, computed epoch by epoch.

A model reading raw C/N0 learns the C/N0 scale of the receivers it was trained on (LOS
medians of 25 dB-Hz on a phone, 31 on a u-blox F9P, 42 on a NovAtel under the same sky). The
features here describe a signal *relative to the same receiver's own recent behaviour*, so a
receiver whose C/N0 reads a constant higher or lower gives the same values:

``cn0_rel_dbhz``       C/N0 minus the receiver's LOS envelope at the satellite's elevation: a
                       high quantile (``envelope_quantile``) of the C/N0 seen in the same
                       elevation bin for the same constellation and signal over the last
                       ``envelope_samples`` samples, interpolated linearly between bin centres.
                       A bin's quantile is recomputed every ``envelope_refresh`` new samples;
                       bins with too few samples (``envelope_min_samples``) take the
                       receiver-wide value of that bin (all signals), then the nearest filled
                       bin, then the current epoch's quantile.
``residual_z``         the WLS residual divided by the epoch's robust spread of residuals
                       (1.4826 x MAD over the epoch's satellites, at least ``spread_floor_m``).
``rss_z``              the windowed root-sum-square residual divided by the same spread.
``cn0_change_dbhz``    C/N0 minus the satellite's recent C/N0 level (an exponential average
                       with time constant ``tau_s`` of its earlier samples); 0 at acquisition.
``residual_change_z``  the same for ``residual_z``.
``track_age_s``        seconds since the satellite's track started (a gap over ``max_gap_s``
                       restarts it, as in ``features.windows``), capped at ``max_track_age_s``.
``sats_in_view_frac``  satellites at this epoch over the most the receiver tracked in its last
                       ``sats_window_epochs`` epochs.
``across_track``       |sin(azimuth - direction of travel)|: 0 along the street, 1 across it;
                       the direction from receiver positions ``heading_baseline_s`` apart (at
                       least ``heading_min_move_m``), kept while standing, 0.5 while unknown.
``code_doppler_mps``   pseudorange rate minus the Doppler range rate (-lambda D), less the
                       epoch's median per constellation (the clock drift): code-carrier-rate
                       inconsistency, m/s; 0 where the data has no Doppler.

Causality and memory: :class:`InvariantFeatureState` holds a bounded state per receiver (ring
buffers of C/N0 per signal and elevation bin, a few numbers per satellite, recent positions
and satellite counts); :meth:`~InvariantFeatureState.update` takes one epoch and returns its
features from that epoch and the state only. :func:`invariant_features` runs the same state
over a whole observations table through :meth:`~InvariantFeatureState.update_epochs`, the
many-epoch step (numpy over blocks of epochs; the same arithmetic, so the same values), so
the features stage and an online consumer compute the same values. Nothing reads labels;
nothing is fitted across receivers.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .constants import C_MPS, F_B1I_HZ, F_G1_BASE_HZ, F_L1_HZ
from .feature_sets import INVARIANT_COLUMNS
from .geometry import ecef_to_geodetic, enu_rotation
from .lazy import lazy_module
from .quantiles import group_quantile, median, quantile, quantile_rows
from .windows import DEFAULT_MAX_GAP_S

pd = lazy_module("pandas")


#: carrier assumed per constellation when an observation carries no ``freq_hz``
_DEFAULT_FREQ_HZ = {"G": F_L1_HZ, "E": F_L1_HZ, "J": F_L1_HZ, "S": F_L1_HZ, "C": F_B1I_HZ,
                    "R": F_G1_BASE_HZ}
_MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class InvariantSettings:
    """Settings of the invariant features (see the module docstring for each)."""

    envelope_quantile: float = 0.9
    elevation_bin_deg: float = 10.0
    envelope_samples: int = 600
    envelope_min_samples: int = 20
    envelope_refresh: int = 5
    spread_floor_m: float = 0.3
    tau_s: float = 3.0
    max_gap_s: float = DEFAULT_MAX_GAP_S
    max_track_age_s: float = 300.0
    sats_window_epochs: int = 300
    heading_baseline_s: float = 10.0
    heading_min_move_m: float = 20.0

    def __post_init__(self):
        if not 0.0 < self.envelope_quantile < 1.0:
            raise ValueError(f"envelope_quantile must be in (0, 1), got {self.envelope_quantile}")
        if not 0.0 < self.elevation_bin_deg <= 90.0:
            raise ValueError(f"elevation_bin_deg must be in (0, 90], got {self.elevation_bin_deg}")
        for name in ("envelope_samples", "envelope_min_samples", "envelope_refresh",
                     "sats_window_epochs"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("spread_floor_m", "tau_s", "max_gap_s", "max_track_age_s",
                     "heading_baseline_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")


def signal_key(gnss: str, freq_hz: float) -> str:
    """The envelope's signal: constellation letter + carrier in units of 20 MHz (GLONASS G1
    channels share one key), e.g. ``G79`` for GPS L1, ``C78`` for BeiDou B1I; the
    constellation's usual carrier where ``freq_hz`` is unknown (NaN or 0)."""
    f = freq_hz if freq_hz > 0 else _DEFAULT_FREQ_HZ.get(gnss, F_L1_HZ)
    return f"{gnss}{int(round(f / 20e6))}"


# ---------------------------------------------------------------------- shared kernels
# Kernels of the many-epoch step (InvariantFeatureState.update_epochs, which the offline
# table runs); the one-epoch step (update, the online path) does the same arithmetic on one
# epoch with plain numpy calls: tests pin the two, value for value.

def fill_nearest(curves: np.ndarray) -> np.ndarray:
    """Rows of per-bin values with each NaN replaced by the nearest finite bin of its row
    (the lower one on a tie); rows with no finite bin stay NaN."""
    ok = np.isfinite(curves)
    rows = ok.any(axis=1) & ~ok.all(axis=1)
    if not rows.any():
        return curves
    sub, okr = curves[rows], ok[rows]
    nb = curves.shape[1]
    j = np.arange(nb)
    left = np.maximum.accumulate(np.where(okr, j, -1), axis=1)
    right = np.minimum.accumulate(np.where(okr, j, nb)[:, ::-1], axis=1)[:, ::-1]
    d_left = np.where(left >= 0, j - left, nb + 1)
    d_right = np.where(right < nb, right - j, nb + 1)
    near = np.where(d_left <= d_right, left, right)
    out = curves.copy()
    out[rows] = np.take_along_axis(sub, near, axis=1)
    return out


def interp_rows(x: np.ndarray, xp: np.ndarray, fp: np.ndarray, row: np.ndarray) -> np.ndarray:
    """``np.interp(x[i], xp, fp[row[i]])`` for every i, with numpy's arithmetic and edge
    rules (``fp[0]`` left of ``xp``, ``fp[-1]`` right of it, NaN where ``x`` is NaN)."""
    x = np.asarray(x, np.float64)
    if len(xp) == 1:
        return fp[row, 0].copy()
    j = np.clip(np.searchsorted(xp, x, side="right") - 1, -1, len(xp) - 1)
    jl = np.clip(j, 0, len(xp) - 2)
    y0, y1 = fp[row, jl], fp[row, jl + 1]
    x0, x1 = xp[jl], xp[jl + 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        slope = (y1 - y0) / (x1 - x0)
        out = slope * (x - x0) + y0
        bad = np.isnan(out)
        if bad.any():
            alt = slope * (x - x1) + y1
            out = np.where(bad, alt, out)
            out = np.where(np.isnan(out) & (y0 == y1), y0, out)
    exact = x == xp[np.clip(j, 0, None)]
    out = np.where(exact, fp[row, np.clip(j, 0, None)], out)
    out = np.where(j < 0, fp[row, 0], out)
    out = np.where(j == len(xp) - 1, fp[row, len(xp) - 1], out)
    return np.where(np.isnan(x), x, out)


def _sliding_max(history, counts: np.ndarray, window: int) -> np.ndarray:
    """The most of the last ``window`` values (``history`` then ``counts``) at each of
    ``counts``."""
    seq = np.concatenate([np.zeros(window - 1, np.int64), np.asarray(history, np.int64),
                          np.asarray(counts, np.int64)])
    h = window - 1 + len(history)
    views = np.lib.stride_tricks.sliding_window_view(seq, window)
    return views[h - window + 1:].max(axis=1)


class _Envelope:
    """Ring buffers of C/N0 per elevation bin for one signal (or for the whole receiver).
    A bin's quantile is recomputed once ``refresh`` new samples have arrived (every sample
    until it first has ``min_samples``)."""

    #: windows partitioned at once (bounded memory)
    CHUNK = 1024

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

    def extend(self, bins: np.ndarray, cn0: np.ndarray, epoch: np.ndarray,
               n_epochs: int) -> np.ndarray:
        """Add samples (``epoch``: non-decreasing index of the epoch of each, in
        ``range(n_epochs)``) as if epoch by epoch, each bin recomputed at the end of an
        epoch that touched it; returns the bins' values after each epoch,
        (n_epochs, n_bins)."""
        vals = np.repeat(self.value[None, :], n_epochs, axis=0)
        if not len(bins):
            return vals
        size = self.size
        by_bin = np.argsort(bins, kind="stable")      # each bin's samples in their order
        sb = bins[by_bin]
        cuts = np.flatnonzero(sb[1:] != sb[:-1]) + 1
        for b, i0, i1 in zip(sb[np.r_[0, cuts]].tolist(), [0, *cuts.tolist()],
                             [*cuts.tolist(), len(sb)]):
            take = by_bin[i0:i1]
            x, ep = cn0[take], epoch[take]
            n0, p0, k = self.count[b], self.pos[b], len(x)
            if ep[0] == ep[-1]:                        # one epoch touches the bin
                starts, ends = [0], [n0 + k]
            else:
                starts = [0, *(np.flatnonzero(ep[1:] != ep[:-1]) + 1).tolist()]
                ends = [n0 + s for s in starts[1:]] + [n0 + k]   # samples after each epoch
            # recomputed at the first epoch with min_samples (or at once if it has a
            # value), then whenever refresh samples have come since the last time
            events = []
            if self.min_samples <= size:
                i = bisect.bisect_left(ends, self.min_samples)
                if np.isfinite(self.value[b]):
                    i = max(i, bisect.bisect_left(ends, n0 + self.refresh - self.fresh[b]))
                while i < len(ends):
                    events.append(i)
                    i = bisect.bisect_left(ends, ends[i] + self.refresh, i + 1)
            fresh = (ends[-1] - ends[events[-1]] if events
                     else self.fresh[b] + ends[-1] - n0)
            # earlier refreshes read the ring as it was then: the bin's samples in order
            q_early = None
            if len(events) > 1 or (events and events[-1] != len(ends) - 1):
                hist = self.buf[b, :n0] if n0 < size else np.roll(self.buf[b], -p0)
                q_early = self._window_quantiles(np.concatenate([hist, x]),
                                                 np.asarray([ends[i] for i in events]))
            # the new samples into the ring (the last `size` of them)
            w = min(k, size)
            self.buf[b, (p0 + k - w + np.arange(w)) % size] = x[k - w:]
            self.pos[b] = (p0 + k) % size
            self.count[b] = min(n0 + k, size)
            self.fresh[b] = fresh
            if not events:
                continue
            if q_early is None:                        # one refresh, at the batch's end
                q = quantile_rows(self.buf[b, None, :self.count[b]], self.q)
            else:
                q = q_early
            ev_epoch = ep[[starts[i] for i in events]]
            if n_epochs == 1:
                vals[0, b] = q[-1]
            else:
                at = np.full(n_epochs, -1, np.int64)
                at[ev_epoch] = np.arange(len(ev_epoch))
                at = np.maximum.accumulate(at)
                vals[:, b] = np.where(at >= 0, q[np.maximum(at, 0)], vals[:, b])
            self.value[b] = q[-1]
        return vals

    def _window_quantiles(self, seq: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """The quantile of the ring's content when it held ``seq[:end]``, for each end."""
        size = self.size
        out = np.empty(len(ends))
        full = ends >= size
        for i in np.flatnonzero(~full).tolist():
            out[i] = quantile_rows(seq[None, :ends[i]], self.q)[0]
        idx = np.flatnonzero(full)
        if not len(idx):
            return out
        windows = np.lib.stride_tricks.sliding_window_view(seq, size)   # windows[i]: seq[i:i+size]
        for a in range(0, len(idx), self.CHUNK):
            ii = idx[a:a + self.CHUNK]
            out[ii] = quantile_rows(windows[ends[ii] - size], self.q, overwrite=True)
        return out


class InvariantFeatureState:
    """The causal state of one receiver's invariant features (see the module docstring).

    ``update(...)`` takes one epoch (arrays over its satellites) and returns the feature
    columns for them; memory is bounded by the settings whatever the drive's length.
    ``update_epochs(...)`` takes many epochs at once (rows sorted by time, then satellite)
    and computes the values (and the state) epoch-by-epoch updates give, vectorised over
    the epochs: the same quantities and the same floating-point operations in the same
    order (tests pin the two equal on generated and real drives).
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
        if ok.any() and not ok.all():     # as fill_nearest, for one curve
            idx = np.flatnonzero(ok)
            near = idx[np.argmin(np.abs(np.arange(self.n_bins)[:, None] - idx[None, :]), axis=1)]
            v = v[near]
        return v

    def envelope(self, key: str, el_deg) -> np.ndarray:
        """The envelope of signal ``key`` at elevations ``el_deg``, interpolated between
        bin centres (NaN before any bin of the receiver is filled); as interp_rows, for
        one curve."""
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
            spread = max(_MAD_TO_SIGMA * median(np.abs(r - median(r))), s.spread_floor_m)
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
                    code_dop[m] = rate_a[m] - median(rate_a[m])
        out["code_doppler_mps"] = code_dop
        self._forget(t)
        return out

    def _check_after(self, t: float) -> None:
        if self.t_last is not None and t <= self.t_last:
            raise ValueError(f"epoch {t} s is not after the previous epoch {self.t_last} s")

    # ------------------------------------------------------------------ many epochs
    def update_epochs(self, time_gps_s, sv_id, gnss, cn0_dbhz, el_deg, az_deg, residual_m,
                      rss_m, freq_hz=None, pseudorange_m=None, doppler_hz=None,
                      receiver_xyz=None) -> dict[str, np.ndarray]:
        """Features of the rows of several consecutive epochs, exactly as :meth:`update`
        epoch by epoch would give them (and leaving the same state).

        Rows are sorted by time, then ``sv_id`` (one row per satellite and epoch): numpy
        arrays of equal length (``sv_id``, ``gnss`` as str). ``receiver_xyz``: one position
        (or None) per distinct time, in time order. Returns the columns in row order."""
        s = self.s
        t_row = np.asarray(time_gps_s, np.float64)
        n = len(t_row)
        new_epoch = np.r_[True, t_row[1:] != t_row[:-1]]
        ep = np.cumsum(new_epoch) - 1                     # epoch index of each row
        starts = np.flatnonzero(new_epoch)
        t_ep = t_row[starts]
        n_ep = len(t_ep)
        if n_ep > 1 and not np.all(np.diff(t_ep) > 0):
            raise ValueError("update_epochs: rows are not sorted by time")
        self._check_after(float(t_ep[0]))
        counts = np.diff(np.r_[starts, n])
        sv, gn = np.asarray(sv_id, dtype=object), np.asarray(gnss, dtype=object)

        def col(v):
            return np.full(n, np.nan) if v is None else np.asarray(v, np.float64).reshape(n)

        cn0, el, az, res, rss = (col(v) for v in (cn0_dbhz, el_deg, az_deg, residual_m, rss_m))
        freq = np.zeros(n) if freq_hz is None else np.nan_to_num(col(freq_hz))
        pr, dop = col(pseudorange_m), col(doppler_hz)
        out = {}

        # signals: constellation letter + carrier band, and the carrier's wavelength
        g_code, g_uniq = pd.factorize(gn)
        f_code, f_uniq = pd.factorize(freq)
        pair_u, pair_inv = np.unique(g_code * len(f_uniq) + f_code, return_inverse=True)
        key_names: list[str] = []
        key_of_pair, f_eff = [], []
        for p in pair_u.tolist():
            g, f = str(g_uniq[p // len(f_uniq)]), f_uniq[p % len(f_uniq)]
            key = signal_key(g, f)
            if key not in key_names:
                key_names.append(key)
            key_of_pair.append(key_names.index(key))
            f_eff.append(f if f > 0 else _DEFAULT_FREQ_HZ.get(g, F_L1_HZ))
        key_row = np.asarray(key_of_pair, np.int64)[pair_inv]
        lam = C_MPS / np.asarray(f_eff, np.float64)[pair_inv]

        # C/N0 envelope: each epoch's samples first (data at t may be used), then the curve
        bins = self._bins(el)
        good = np.isfinite(cn0) & np.isfinite(el)
        values = []
        for k, key in enumerate(key_names):
            m = (key_row == k) & good
            env = self.signals.get(key)
            if env is None and m.any():
                env = self.signals[key] = self._new_envelope()
            values.append(np.full((n_ep, self.n_bins), np.nan) if env is None else
                          env.extend(bins[m], cn0[m], ep[m], n_ep))
        pooled = self.pooled.extend(bins[good], cn0[good], ep[good], n_ep)
        pair = ep * len(key_names) + key_row
        pu, pinv = np.unique(pair, return_inverse=True)
        pe, pk = pu // len(key_names), pu % len(key_names)
        curves = np.empty((len(pu), self.n_bins))
        for k in range(len(key_names)):
            m = pk == k
            curves[m] = values[k][pe[m]]
        curves = np.where(np.isfinite(curves), curves, pooled[pe])
        ref = interp_rows(el, self.centres, fill_nearest(curves), pinv)
        lacking = np.unique(ep[~np.isfinite(ref)])
        for e in lacking.tolist():     # no envelope yet: the epoch's own quantile
            sl = slice(starts[e], starts[e] + counts[e])
            g = good[sl]
            if g.any():
                r = ref[sl]
                ref[sl] = np.where(np.isfinite(r), r, np.quantile(cn0[sl][g],
                                                                  s.envelope_quantile))
        out["cn0_rel_dbhz"] = cn0 - ref

        # residuals over the epoch's robust spread
        fin = np.isfinite(res)
        spread = np.full(n_ep, s.spread_floor_m)
        ge, med = group_quantile(res[fin], ep[fin], 0.5)
        med_row = np.empty(n)
        med_row[fin] = med[np.searchsorted(ge, ep[fin])]
        ge, mad = group_quantile(np.abs(res[fin] - med_row[fin]), ep[fin], 0.5)
        spread[ge] = np.maximum(_MAD_TO_SIGMA * mad, s.spread_floor_m)
        rz = res / spread[ep]
        out["residual_z"] = rz
        out["rss_z"] = rss / spread[ep]

        # satellites in view, relative to the receiver's recent most
        most = _sliding_max(list(self.n_recent), counts, s.sats_window_epochs)
        self.n_recent.extend(counts.tolist())
        out["sats_in_view_frac"] = (counts / most)[ep]

        # direction of travel
        xyz = receiver_xyz if receiver_xyz is not None else [None] * n_ep
        if len(xyz) != n_ep:
            raise ValueError(f"update_epochs: {len(xyz)} positions for {n_ep} epochs")
        heading = np.array([np.nan if h is None else h for h in
                            (self._heading(t, p) for t, p in zip(t_ep.tolist(), xyz))])
        h_row = heading[ep]
        with np.errstate(invalid="ignore"):
            across = np.abs(np.sin(np.radians(az) - h_row))
        out["across_track"] = np.where(np.isnan(h_row), 0.5, across)

        # per-satellite history
        self._tracks_update(out, t_row, ep, starts, counts, sv, g_code, cn0, rz, pr, dop, lam)
        out["residual_change_z"] = np.where(fin, out["residual_change_z"], np.nan)
        self.t_last = float(t_ep[-1])
        self._forget(self.t_last)
        return {c: out[c] for c in INVARIANT_COLUMNS}

    def _tracks_update(self, out, t_row, ep, starts, counts, sv, g_code, cn0, rz, pr, dop,
                       lam):
        """Track age, the C/N0 and residual changes against their exponential averages,
        and the code-Doppler inconsistency; updates ``self.tracks``."""
        s = self.s
        n = len(t_row)
        code, svu = pd.factorize(sv)
        m = len(svu)
        t0, acq0 = np.full(m, np.nan), np.full(m, np.nan)
        lvl = np.full((m, 2), np.nan)
        p0, d0 = np.full(m, np.nan), np.full(m, np.nan)
        known = np.zeros(m, bool)
        for j, k in enumerate(svu.tolist()):
            st = self.tracks.get(k)
            if st is not None:
                known[j] = True
                t0[j], acq0[j], lvl[j, 0], lvl[j, 1], p0[j], d0[j] = st
        o = np.argsort(code, kind="stable")       # by satellite, then time
        c_o, t_o = code[o], t_row[o]
        first = np.r_[True, c_o[1:] != c_o[:-1]]
        prev = np.r_[0, np.arange(n - 1)]

        def before(v, v0):                        # the satellite's previous value
            vo = v[o]
            return np.where(first, v0[c_o], vo[prev])

        t_prev = before(t_row, t0)
        p_prev, d_prev = before(pr, p0), before(dop, d0)
        dt = t_o - t_prev
        with np.errstate(invalid="ignore"):
            new = np.where(first, ~known[c_o] | (dt > s.max_gap_s), dt > s.max_gap_s)
        seg = first | new
        acq_start = np.where(new, t_o, acq0[c_o])
        acq = acq_start[np.maximum.accumulate(np.where(seg, np.arange(n), 0))]
        age_o = np.where(new, 0.0, np.minimum(t_o - acq, s.max_track_age_s))
        cont = ~new
        du, dinv = np.unique(dt[cont], return_inverse=True)
        alpha_o = np.zeros(n)
        alpha_o[cont] = np.asarray([1.0 - math.exp(-u / s.tau_s) for u in du.tolist()],
                                   np.float64)[dinv] if len(du) else 0.0
        pr_o, dop_o = pr[o], dop[o]
        with np.errstate(invalid="ignore", divide="ignore"):
            has_o = cont & np.isfinite(pr_o + dop_o + p_prev + d_prev)
            rate_o = np.where(has_o, (pr_o - p_prev) / dt + lam[o] * 0.5 * (dop_o + d_prev),
                              0.0)
        new_r, alpha_r = np.empty(n, bool), np.empty(n)
        new_r[o], alpha_r[o] = new, alpha_o
        age, rate, has = np.empty(n), np.empty(n), np.empty(n, bool)
        age[o], rate[o], has[o] = age_o, rate_o, has_o
        # the exponential averages: a recursion in time, vectorised over each epoch's
        # satellites, on an (epoch, satellite) grid (absent cells hold NaN: no update)
        n_ep = len(starts)
        xg = np.full((n_ep, m, 2), np.nan)
        xg[ep, code] = np.column_stack([cn0, rz])
        fx = np.isfinite(xg)
        reset_new = np.zeros((n_ep, m, 2), bool)
        reset_new[ep, code] = new_r[:, None]
        ok_old = fx & ~reset_new
        ag = np.zeros((n_ep, m, 2))
        ag[ep, code] = alpha_r[:, None]
        change_g = np.zeros((n_ep, m, 2))
        diff, step = np.empty((m, 2)), np.empty((m, 2))
        for e in range(n_ep):
            xe = xg[e]
            fl = np.isfinite(lvl)
            upd = ok_old[e] & fl                      # level += alpha * (x - level)
            np.subtract(xe, lvl, out=diff)
            np.copyto(change_g[e], diff, where=upd)
            np.multiply(ag[e], diff, out=step)
            np.add(lvl, step, out=lvl, where=upd)
            np.copyto(lvl, xe, where=reset_new[e] | (fx[e] > fl))   # a new track, a first value
        change = change_g[ep, code]
        out["track_age_s"] = age
        out["cn0_change_dbhz"] = change[:, 0]
        out["residual_change_z"] = change[:, 1]
        code_dop = np.zeros(n)
        if has.any():
            # less the median of the epoch's constellation, where it has two or more
            grp = ep[has] * (int(g_code.max()) + 1) + g_code[has]
            gu, med = group_quantile(rate[has], grp, 0.5)
            at = np.searchsorted(gu, grp)
            size = np.bincount(at, minlength=len(gu))
            code_dop[has] = np.where(size[at] >= 2, rate[has] - med[at], 0.0)
        out["code_doppler_mps"] = code_dop
        last = np.r_[c_o[1:] != c_o[:-1], True]
        for j, i in zip(c_o[last].tolist(), np.flatnonzero(last).tolist()):
            self.tracks[svu[j]] = [float(t_o[i]), float(acq[i]), float(lvl[j, 0]),
                                   float(lvl[j, 1]), float(pr_o[i]), float(dop_o[i])]

    def _heading(self, t: float, xyz) -> float | None:
        """Direction of travel (rad from north, clockwise) from positions about
        ``heading_baseline_s`` apart; the last one while the receiver stands still."""
        s = self.s
        if xyz is not None:
            p = np.asarray(xyz, np.float64).reshape(3)
            if math.isfinite(p[0]) and math.isfinite(p[1]) and math.isfinite(p[2]):
                self.positions.append((t, p))
        while self.positions and t - self.positions[0][0] > s.heading_baseline_s:
            self.positions.popleft()
        if len(self.positions) >= 2:
            (t0, p0), (t1, p1) = self.positions[0], self.positions[-1]
            if t1 - t0 >= 0.5 * s.heading_baseline_s:
                # |p1 - origin| as np.linalg.norm computes it (sqrt of the dot product)
                if self._enu is None or math.sqrt((p1 - self._enu[0]).dot(
                        p1 - self._enu[0])) > 1.0e4:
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


def _column(df: pd.DataFrame, name: str, order: np.ndarray):
    return df[name].to_numpy(np.float64)[order] if name in df.columns else None


#: epochs per call of the many-epoch step in :func:`invariant_features` (bounded memory)
CHUNK_EPOCHS = 2000
#: the observation columns :func:`invariant_features` reads (the last three if present)
INVARIANT_INPUTS = ("gnss", "cn0_dbhz", "el_deg", "az_deg", "residual_ls_m", "rss_ls_m",
                    "freq_hz", "pseudorange_m", "doppler_hz")


def invariant_features(observations: pd.DataFrame, positions: pd.DataFrame | None = None,
                       settings: InvariantSettings = InvariantSettings(),
                       state: InvariantFeatureState | None = None) -> pd.DataFrame:
    """The invariant feature columns of one receiver's observations table (needs
    ``residual_ls_m`` and ``rss_ls_m``), through one :class:`InvariantFeatureState` (its
    many-epoch step over consecutive blocks of epochs: the values epoch-by-epoch updates
    give); rows in the order of ``observations``.

    ``positions``: receiver positions per epoch (a WLS table: ``time_gps_s``, ``x_m``,
    ``y_m``, ``z_m``, optional ``ok``) for ``across_track``; without it that column is 0.5.
    ``state``: a state to continue (a drive processed in time chunks), else a new one with
    ``settings``.
    """
    missing = [c for c in ("time_gps_s", "sv_id", *INVARIANT_INPUTS[:6])
               if c not in observations.columns]
    if missing:
        raise ValueError(f"observations lack {missing} for the invariant features")
    t_all = observations["time_gps_s"].to_numpy(np.float64)
    sv_all = observations["sv_id"].astype(str).to_numpy()
    sv_rank, _ = pd.factorize(sv_all, sort=True)     # the order of the sv_id strings
    order = np.lexsort((sv_rank, t_all))
    t = t_all[order]
    sv = sv_all[order]
    gn = observations["gnss"].astype(str).to_numpy()[order]
    cols = {c: _column(observations, c, order) for c in INVARIANT_INPUTS[1:]}
    pos_at = {}
    if positions is not None and len(positions):
        p = positions
        if "ok" in p.columns:
            p = p[p["ok"].to_numpy(bool)]
        xyz = p[["x_m", "y_m", "z_m"]].to_numpy(np.float64)
        pos_at = dict(zip(p["time_gps_s"].to_numpy(np.float64).tolist(), xyz))
    state = state if state is not None else InvariantFeatureState(settings)
    out = {c: np.empty(len(t)) for c in INVARIANT_COLUMNS}
    starts = np.flatnonzero(np.r_[True, t[1:] != t[:-1]]) if len(t) else np.zeros(0, int)
    rank = sv_rank[order]
    # a satellite twice in one epoch: its rows one after the other, as the epoch step does
    per_epoch = bool(np.any((t[1:] == t[:-1]) & (rank[1:] == rank[:-1])))
    bounds = np.r_[starts if per_epoch else starts[::CHUNK_EPOCHS], len(t)]
    for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist()):
        sl = slice(a, b)
        args = (sv[sl], gn[sl], *(None if v is None else v[sl] for v in cols.values()))
        if per_epoch:
            f = state.update(t[a], *args, receiver_xyz=pos_at.get(float(t[a])))
        else:
            f = state.update_epochs(t[sl], *args,
                                    receiver_xyz=[pos_at.get(x) for x in np.unique(t[sl]).tolist()])
        for c in INVARIANT_COLUMNS:
            out[c][sl] = f[c]
    inverse = np.empty(len(order), np.int64)
    inverse[order] = np.arange(len(order))
    return pd.DataFrame({c: v[inverse] for c, v in out.items()}, index=observations.index)
