"""Factor-graph builder: per-epoch states and the native GTSAM factors that link them.

States of epoch k: position ``X(k)`` (Point3, ECEF m), velocity ``V(k)`` (Point3, m/s), one
receiver clock bias per constellation ``<letter>(k)`` (double, **seconds**, as GTSAM's
``PseudorangeFactor`` wants) and a shared clock drift ``D(k)`` (double, s/s).

Factors (all native C++; the linear ones are ``JacobianFactor`` rows wrapped in a
``LinearContainerFactor`` linearised at zero, which is exact for a linear model):

- pseudorange: ``PseudorangeFactor(X, clock, rho - shift, sat, 0, noise)``;
- clock: ``b_g(k+1) - b_g(k) - D(k) dt = 0`` per constellation (random walk q_b), cut at a
  receiver reset (there: the reset size from the initialisation, loosely, plus the
  inter-system bias held by ``b_g - b_ref``); drift random walk ``D(k+1) - D(k) = 0`` (q_d);
- motion: ``WnoaMotionFactorPoint3`` (white noise on acceleration, PSD q per axis);
- odometry: travelled distance ``|X(k+1) - X(k)| = integral of speed`` (``RangeFactor3``),
  heading change ``s_k H V(k+1) - s_{k+1} R(dpsi) H V(k) = 0`` (linear; H: ECEF -> local
  east/north, dpsi: integrated yaw rate) and zero velocity when stopped;
- land vehicle: local up velocity ~ 0;
- priors on the first epoch (or on ground-truth positions for the reference).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
import pandas as pd

from gnss_outliers.features.constants import C_MPS
from gnss_outliers.features.geometry import ecef_to_geodetic, enu_rotation, sagnac_m

from .clock import corrected_pseudorange
from .noise_models import FactorNoise
from .sigma import pseudorange_sigma, range_rate_sigma_from_cn0


def X(k: int) -> int:
    return gtsam.symbol("x", k)


def V(k: int) -> int:
    return gtsam.symbol("v", k)


def D(k: int) -> int:
    return gtsam.symbol("d", k)


def B(gnss: str, k: int) -> int:
    """Receiver clock key of constellation ``gnss`` (letter) at epoch k."""
    return gtsam.symbol(gnss.lower(), k)


def _iso(dim: int, sigma: float):
    return gtsam.noiseModel.Isotropic.Sigma(dim, float(sigma))


def linear_factor(terms: list[tuple[int, np.ndarray, object]], b, sigma) -> gtsam.NonlinearFactor:
    """A native linear factor sum_i A_i x_i - b, whitened by ``sigma`` (scalar or per row).

    terms: (key, A (m, n), zero value of the key's type: 0.0 or np.zeros(3)); at most 3."""
    b = np.atleast_1d(np.asarray(b, np.float64))
    sig = np.broadcast_to(np.asarray(sigma, np.float64), b.shape)
    model = gtsam.noiseModel.Diagonal.Sigmas(np.array(sig, np.float64))
    args = []
    zero = gtsam.Values()
    for key, a, z in terms:
        args += [key, np.atleast_2d(np.asarray(a, np.float64))]
        zero.insert(key, z)
    return gtsam.LinearContainerFactor(gtsam.JacobianFactor(*args, b, model), zero)


@dataclass
class Epochs:
    """Observations grouped by epoch (rows sorted by time; epoch k = rows start[k]:start[k+1]).

    rho_m is the corrected pseudorange (satellite clock, iono, tropo and ``pr_correction_m``
    applied); usable is False for rows below the elevation mask, flagged ``exclude`` or
    non-finite."""

    times: np.ndarray
    start: np.ndarray
    sv_id: np.ndarray
    gnss: np.ndarray
    sat: np.ndarray
    rho_m: np.ndarray
    sigma_m: np.ndarray
    usable: np.ndarray
    row_index: np.ndarray  # position of each sorted row in the caller's DataFrame
    #: measured range rate (m/s, -wavelength x Doppler; NaN where the row has no Doppler,
    #: carrier frequency or satellite velocity), the satellite velocity (ECEF m/s) and the
    #: a-priori range-rate sigma (m/s)
    rate_mps: np.ndarray | None = None
    sat_vel: np.ndarray | None = None
    rate_sigma_mps: np.ndarray | None = None

    @property
    def n(self) -> int:
        return len(self.times)

    def rows(self, k: int) -> slice:
        return slice(int(self.start[k]), int(self.start[k + 1]))

    def constellations(self) -> list[str]:
        return sorted(set(self.gnss[self.usable].tolist()) or set(self.gnss.tolist()))


def prepare_epochs(observations: pd.DataFrame, elevation_mask_deg: float = 0.0,
                   use_source_variance: bool = True) -> Epochs:
    """Group ``observations`` (OBSERVATIONS schema, optional ``sigma_scale``,
    ``pr_correction_m``, ``exclude`` columns) into epochs; sigmas from
    ``sigma.pseudorange_sigma`` (``use_source_variance``: the file's ``pr_var_m2``)."""
    obs = observations.reset_index(drop=True)
    order = np.lexsort((obs["sv_id"].to_numpy().astype(str), obs["time_gps_s"].to_numpy()))
    obs = obs.iloc[order].reset_index(drop=True)
    t = obs["time_gps_s"].to_numpy(np.float64)
    times, start = np.unique(t, return_index=True)
    start = np.append(start, len(t))
    sat = obs[["x_sv_m", "y_sv_m", "z_sv_m"]].to_numpy(np.float64)
    rho = corrected_pseudorange(obs)
    sigma = pseudorange_sigma(obs, use_source_variance)
    usable = np.isfinite(rho) & np.isfinite(sat).all(axis=1) & np.isfinite(sigma)
    if "el_deg" in obs.columns and elevation_mask_deg > 0:
        el = obs["el_deg"].to_numpy(np.float64)
        usable &= ~(np.isfinite(el) & (el < elevation_mask_deg))
    if "exclude" in obs.columns:
        usable &= ~obs["exclude"].fillna(False).to_numpy(bool)
    n = len(obs)
    rate = np.full(n, np.nan)
    sat_vel = np.full((n, 3), np.nan)
    if {"doppler_hz", "freq_hz", "vx_sv_mps", "vy_sv_mps", "vz_sv_mps"} <= set(obs.columns):
        sat_vel = obs[["vx_sv_mps", "vy_sv_mps", "vz_sv_mps"]].to_numpy(np.float64)
        rate = -C_MPS / obs["freq_hz"].to_numpy(np.float64) * obs["doppler_hz"].to_numpy(
            np.float64)
        rate = np.where(np.isfinite(sat_vel).all(axis=1), rate, np.nan)
    return Epochs(times=times, start=start, sv_id=obs["sv_id"].to_numpy().astype(str),
                  gnss=obs["gnss"].to_numpy().astype(str), sat=sat, rho_m=rho,
                  sigma_m=sigma, usable=usable, row_index=order, rate_mps=rate,
                  sat_vel=sat_vel,
                  rate_sigma_mps=range_rate_sigma_from_cn0(obs["cn0_dbhz"].to_numpy()))


def modelled_range_m(sat: np.ndarray, rx: np.ndarray) -> np.ndarray:
    """|sat - rx| + Sagnac (m), vectorised; rx (3,) or (N,3)."""
    return np.linalg.norm(sat - rx, axis=-1) + sagnac_m(np.broadcast_to(rx, sat.shape), sat)


def pseudorange_factors(ep: Epochs, k: int, mask: np.ndarray, noises: list[FactorNoise]
                        ) -> list[gtsam.NonlinearFactor]:
    """PseudorangeFactors of epoch k for rows ``mask`` (bool over the epoch's rows), one
    FactorNoise per selected row (its shift subtracted from the pseudorange)."""
    sl = ep.rows(k)
    idx = np.flatnonzero(mask) + sl.start
    out = []
    xk = X(k)
    for i, fn in zip(idx, noises):
        out.append(gtsam.PseudorangeFactor(xk, B(ep.gnss[i], k), float(ep.rho_m[i] - fn.shift_m),
                                           ep.sat[i], 0.0, fn.noise))
    return out


def epoch_residuals(ep: Epochs, k: int, x: np.ndarray, clocks_m: dict[str, float]
                    ) -> np.ndarray:
    """Measured minus modelled (m) for every row of epoch k at position x and clocks (m)."""
    sl = ep.rows(k)
    clk = np.array([clocks_m.get(g, 0.0) for g in ep.gnss[sl]])
    return ep.rho_m[sl] - modelled_range_m(ep.sat[sl], x) - clk


@dataclass
class ProcessNoise:
    """Process-model densities: motion q (m^2/s^3 per axis), clock bias random walk
    (m^2/s), clock drift random walk (m^2/s^3), the loose sigma of a reset (m) and of the
    inter-system bias pinned at a reset (m)."""

    motion_q: float = 1.0
    clock_bias_q: float = 1.0
    clock_drift_q: float = 1.0
    jump_sigma_m: float = 1000.0
    isb_sigma_m: float = 10.0


def motion_factor(k0: int, k1: int, t0: float, t1: float, q: float) -> gtsam.NonlinearFactor:
    """White-noise-on-acceleration prior between epochs k0 and k1."""
    return gtsam.WnoaMotionFactorPoint3(gtsam.StateData(X(k0), V(k0), float(t0)),
                                        gtsam.StateData(X(k1), V(k1), float(t1)),
                                        np.full(3, float(q)))


def clock_sigmas(dt: float, pn: ProcessNoise) -> tuple[float, float]:
    """Sigmas of the clock bias (m) and drift (m/s) random walks over dt seconds."""
    return max(np.sqrt(pn.clock_bias_q * dt), 1e-3), max(np.sqrt(pn.clock_drift_q * dt), 1e-4)


def clock_factors(k0: int, k1: int, dt: float, gnss: list[str], ref: str, jump_m: float | None,
                  isb_m: dict[str, float], pn: ProcessNoise) -> list[gtsam.NonlinearFactor]:
    """Bias + drift process between epochs k0 and k1 (dt s); ``jump_m`` not None: a receiver
    reset of about that size (m) happened, so the bias chain is only held loosely and the
    inter-system biases keep the constellations together."""
    out = []
    sig_b, sig_d = (v / C_MPS for v in clock_sigmas(dt, pn))
    for g in gnss:
        if jump_m is None:
            b, s = 0.0, sig_b
        else:
            b, s = jump_m / C_MPS, pn.jump_sigma_m / C_MPS
        out.append(linear_factor([(B(g, k0), [[-1.0]], 0.0), (B(g, k1), [[1.0]], 0.0),
                                  (D(k0), [[-dt]], 0.0)], b, s))
        if jump_m is not None and g != ref:
            out.append(linear_factor([(B(g, k1), [[1.0]], 0.0), (B(ref, k1), [[-1.0]], 0.0)],
                                     isb_m.get(g, 0.0) / C_MPS, pn.isb_sigma_m / C_MPS))
    out.append(linear_factor([(D(k0), [[-1.0]], 0.0), (D(k1), [[1.0]], 0.0)], 0.0, sig_d))
    return out


@dataclass
class OdometryAtEpochs:
    """Odometry resampled to epoch times: speed (m/s), cumulative distance (m), cumulative
    heading (rad, counter-clockwise), their variances, whether an epoch is covered, and the
    yaw rate (rad/s) at the epochs."""

    speed: np.ndarray
    dist: np.ndarray
    heading: np.ndarray
    var_speed: np.ndarray
    var_yaw_rate: np.ndarray
    valid: np.ndarray
    yaw_rate: np.ndarray | None = None


def odometry_at_epochs(odometry: pd.DataFrame | None, times: np.ndarray,
                       max_gap_s: float = 1.0) -> OdometryAtEpochs | None:
    """Integrate speed and yaw rate of the ODOMETRY table and sample them at ``times``,
    causally: an epoch reads the last odometry sample at or before it (no later than
    ``max_gap_s`` before), the distance and heading integrated up to that sample and carried
    on to the epoch by its speed and yaw rate (never an interpolation towards a later
    sample)."""
    if odometry is None or len(odometry) < 2:
        return None
    od = odometry.sort_values("time_gps_s")
    t = od["time_gps_s"].to_numpy(np.float64)
    s = od["v_fwd_mps"].to_numpy(np.float64)
    w = od["yaw_rate_radps"].to_numpy(np.float64)
    ok = np.isfinite(s) & np.isfinite(w)
    t, s, w = t[ok], s[ok], w[ok]
    vs = od["var_v_fwd_m2ps2"].to_numpy(np.float64)[ok]
    vw = od["var_yaw_rate_rad2ps2"].to_numpy(np.float64)[ok]
    if len(t) < 2:
        return None
    dt = np.diff(t)
    dist = np.concatenate([[0.0], np.cumsum(0.5 * (s[1:] + s[:-1]) * dt)])
    head = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * dt)])
    # the last sample at or before each epoch (1e-6 s: a sample stamped at the epoch)
    j = np.searchsorted(t, np.asarray(times, np.float64) + 1e-6, side="right") - 1
    valid = j >= 0
    j = np.maximum(j, 0)
    ahead = np.where(valid, times - t[j], 0.0)
    valid &= ahead <= max_gap_s
    fin = lambda a, d: np.where(np.isfinite(a), a, d)  # noqa: E731
    return OdometryAtEpochs(speed=np.abs(s[j]), dist=dist[j] + s[j] * ahead,
                            heading=head[j] + w[j] * ahead, var_speed=fin(vs[j], 0.1),
                            var_yaw_rate=fin(vw[j], 1e-3), valid=valid, yaw_rate=w[j])


@dataclass
class OdometryNoise:
    """Extra noise of the odometry factors: distance slip (fraction of the distance),
    heading random walk (rad^2/s), speed below which the vehicle counts as stopped (m/s),
    zero-velocity sigma (m/s), and the sigma of the local up velocity while the odometry
    runs (m/s; None: only the localizer's loose land-vehicle factor). On Berlin the
    integrated speed is 0.7 % long: 2 % slip holds the shape without forcing the drift. A
    wheel odometer measures no vertical speed in the body frame (smartLoc's files give
    0 +- 0.03 m/s); holding it ties the height of every epoch to its neighbours, which took
    the Berlin batch error from 10.3 to 8.6 m (Fair 90 %).

    split_heading: the heading factor's two rows taken along and across the direction of
    travel (the predicted velocity), each with its own sigma -- the speed ratio along it
    (odometry speed noise), the turn across it (yaw-rate noise and ``heading_q``) -- instead
    of one isotropic sigma that charges the speed noise to the turn as well (at 6 m/s the
    isotropic sigma let the heading wander 0.02 rad per 0.2-s epoch where the yaw rate
    allows 0.0005). The default, rows split with heading_q = 1e-5 rad^2/s (0.0014 rad per
    0.2-s epoch), was chosen with the other localizer defaults (``docs/localizer.md``,
    "Defaults")."""

    slip_fraction: float = 0.02
    heading_q: float = 1e-5
    #: heading-change error as a fraction of the yaw-rate change between two epochs times
    #: their interval: the trapezoid integration of a sampled yaw rate misses a turn's start
    #: or end between the samples by up to half of that (a 1-Hz drive entering a 0.5 rad/s
    #: turn: 0.25 rad, which heading_q alone charged 0.003 rad, ``docs/localizer.md``)
    yaw_rate_step_fraction: float = 0.5
    stop_speed_mps: float = 0.2
    zero_velocity_sigma_mps: float = 0.05
    vertical_sigma_mps: float | None = 0.03
    split_heading: bool = True


def rotation_2d(angle_rad: float) -> np.ndarray:
    """(2,2) counter-clockwise rotation in the east/north plane."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s], [s, c]])


@dataclass
class OdometryStep:
    """The odometry between epochs k0 and k1 as factor terms (any of them None when absent):

    vertical: (up (3,) ECEF unit vector, sigma m/s) -- up velocity of k1 held at 0;
    stop_sigma_mps: V(k1) = 0 with this sigma (stopped);
    distance: (d m, sigma m) -- |X(k1) - X(k0)| = d;
    heading: (A1, A0, sigma): linear rows A1 V(k1) + A0 V(k0) = 0, A (m, 3), sigma (m,)."""

    vertical: tuple[np.ndarray, float] | None = None
    stop_sigma_mps: float | None = None
    distance: tuple[float, float] | None = None
    heading: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None


def odometry_step(k0: int, k1: int, t0: float, t1: float, od: OdometryAtEpochs,
                  frame: np.ndarray, on: OdometryNoise,
                  direction: np.ndarray | None = None) -> OdometryStep | None:
    """The odometry terms between epochs k0 and k1 (None without odometry at both): distance
    travelled, heading change ``s_k0 H V(k1) - s_k1 R(dpsi) H V(k0) = 0`` (H: ECEF -> local
    east/north; its rows along and across ``direction`` (ECEF velocity) when
    ``on.split_heading``), zero velocity when stopped, the up velocity of k1.
    frame: (3,3) ECEF -> east, north, up rows."""
    if not (od.valid[k0] and od.valid[k1]):
        return None
    vertical = (frame[2], float(on.vertical_sigma_mps)) if on.vertical_sigma_mps else None
    dt = max(t1 - t0, 1e-3)
    s0, s1 = od.speed[k0], od.speed[k1]
    d = od.dist[k1] - od.dist[k0]
    if s1 < on.stop_speed_mps:
        return OdometryStep(vertical, on.zero_velocity_sigma_mps + np.sqrt(od.var_speed[k1]))
    distance = None
    if d > 0.3:
        sig_d = np.sqrt(od.var_speed[k1] * dt * dt + (on.slip_fraction * d) ** 2) + 0.02
        distance = (float(d), float(sig_d))
    heading = None
    if s0 >= on.stop_speed_mps:
        h_en = frame[:2]
        dpsi = od.heading[k1] - od.heading[k0]
        rot = rotation_2d(dpsi)
        step = 0.0 if od.yaw_rate is None else od.yaw_rate[k1] - od.yaw_rate[k0]
        sig_psi = np.sqrt(od.var_yaw_rate[k1] * dt * dt + on.heading_q * dt
                          + (on.yaw_rate_step_fraction * step * dt) ** 2)
        a1, a0 = s0 * h_en, -s1 * rot @ h_en
        u = None if direction is None else h_en @ np.asarray(direction, np.float64)
        if on.split_heading and u is not None and np.linalg.norm(u) > 0.5:
            u = u / np.linalg.norm(u)
            rows = np.array([u, [-u[1], u[0]]])
            sig = np.array([np.sqrt((s0 * s0 + s1 * s1) * od.var_speed[k1]),
                            s0 * s1 * sig_psi]) + 1e-3
            heading = (rows @ a1, rows @ a0, sig)
        else:
            sig = np.sqrt((s0 * s1 * sig_psi) ** 2 + (s0 + s1) ** 2 * od.var_speed[k1]) + 1e-3
            heading = (a1, a0, np.full(2, sig))
    return OdometryStep(vertical, None, distance, heading)


def odometry_factors(k0: int, k1: int, step: OdometryStep | None
                     ) -> list[gtsam.NonlinearFactor]:
    """The native GTSAM factors of an ``OdometryStep`` between epochs k0 and k1."""
    out = []
    if step is None:
        return out
    if step.vertical is not None:
        out.append(vertical_velocity_factor(k1, *step.vertical))
    if step.stop_sigma_mps is not None:
        out.append(linear_factor([(V(k1), np.eye(3), np.zeros(3))], np.zeros(3),
                                 step.stop_sigma_mps))
    if step.distance is not None:
        out.append(gtsam.RangeFactor3(X(k0), X(k1), step.distance[0], _iso(1, step.distance[1])))
    if step.heading is not None:
        a1, a0, sig = step.heading
        out.append(linear_factor([(V(k1), a1, np.zeros(3)), (V(k0), a0, np.zeros(3))],
                                 np.zeros(len(sig)), sig))
    return out


@dataclass
class HeadingAnchor:
    """Last known direction of travel: unit east/north vector and the odometry's integrated
    heading (rad) at that epoch. Kept across stops, where the velocity carries no direction."""

    direction_en: np.ndarray
    heading: float


def update_heading_anchor(anchor: HeadingAnchor | None, od: OdometryAtEpochs | None, k: int,
                          v: np.ndarray, frame: np.ndarray, on: OdometryNoise
                          ) -> HeadingAnchor | None:
    """The anchor after epoch k's estimate ``v`` (ECEF m/s): renewed while the vehicle moves
    and the estimate agrees in speed, else kept."""
    if od is None or not od.valid[k] or od.speed[k] < on.stop_speed_mps:
        return anchor
    v_en = frame[:2] @ np.asarray(v, np.float64)
    n = float(np.linalg.norm(v_en))
    if n < 0.5 * od.speed[k]:
        return anchor
    return HeadingAnchor(v_en / n, float(od.heading[k]))


def predicted_velocity(v_prev: np.ndarray, anchor: HeadingAnchor | None,
                       od: OdometryAtEpochs | None, k: int, frame: np.ndarray,
                       on: OdometryNoise) -> np.ndarray:
    """Velocity (ECEF m/s) at epoch k predicted from the odometry: its speed along the
    anchor's direction turned by the heading change since; ``v_prev`` without odometry or
    anchor. After a stop a zero velocity leaves the distance factor without a direction and
    the heading factor then holds whichever one the solver picked: backwards as often as not."""
    if anchor is None or od is None or not od.valid[k]:
        return v_prev
    if od.speed[k] < on.stop_speed_mps:
        return np.zeros(3)
    dpsi = od.heading[k] - anchor.heading
    d = rotation_2d(dpsi) @ anchor.direction_en
    up = float(frame[2] @ np.asarray(v_prev, np.float64))
    return frame[:2].T @ (od.speed[k] * d) + frame[2] * up


def vertical_velocity_factor(k: int, up: np.ndarray, sigma_mps: float) -> gtsam.NonlinearFactor:
    """Land vehicle: local up component of V(k) ~ 0 (up: (3,) ECEF unit vector)."""
    return linear_factor([(V(k), up[None, :], np.zeros(3))], [0.0], sigma_mps)


def local_frame(xyz: np.ndarray) -> np.ndarray:
    """(3,3) ECEF -> east/north/up rotation at an ECEF point."""
    lat, lon, _ = ecef_to_geodetic(np.asarray(xyz, np.float64))
    return enu_rotation(float(lat), float(lon))


def epoch_keys(k: int, gnss: list[str]) -> list[int]:
    """Keys of epoch k's states, in the order position, velocity, drift, clocks."""
    return [X(k), V(k), D(k)] + [B(g, k) for g in gnss]


def insert_epoch_values(values: gtsam.Values, k: int, x: np.ndarray, v: np.ndarray,
                        clocks_m: dict[str, float], drift_mps: float, gnss: list[str]) -> None:
    """Initial values of epoch k (clocks given in metres, stored in seconds)."""
    values.insert(X(k), np.asarray(x, np.float64))
    values.insert(V(k), np.asarray(v, np.float64))
    for g in gnss:
        values.insert(B(g, k), float(clocks_m[g]) / C_MPS)
    values.insert(D(k), float(drift_mps) / C_MPS)


def epoch_prior_factors(k: int, x: np.ndarray, v: np.ndarray, clocks_m: dict[str, float],
                        drift_mps: float, gnss: list[str], sig_x: float, sig_v: float,
                        sig_clock_m: float, sig_drift_mps: float) -> list[gtsam.NonlinearFactor]:
    """Loose priors that anchor a chain's first epoch."""
    out = [gtsam.PriorFactorPoint3(X(k), np.asarray(x, np.float64), _iso(3, sig_x)),
           gtsam.PriorFactorPoint3(V(k), np.asarray(v, np.float64), _iso(3, sig_v)),
           gtsam.PriorFactorDouble(D(k), float(drift_mps) / C_MPS, _iso(1, sig_drift_mps / C_MPS))]
    for g in gnss:
        out.append(gtsam.PriorFactorDouble(B(g, k), float(clocks_m[g]) / C_MPS,
                                           _iso(1, sig_clock_m / C_MPS)))
    return out


def read_epoch(values: gtsam.Values, k: int, gnss: list[str]) -> tuple[np.ndarray, np.ndarray,
                                                                         dict[str, float], float]:
    """Position, velocity, clocks (m) and drift (m/s) of epoch k from ``values``."""
    x = values.atPoint3(X(k))
    v = values.atPoint3(V(k))
    clk = {g: values.atDouble(B(g, k)) * C_MPS for g in gnss}
    return np.asarray(x), np.asarray(v), clk, values.atDouble(D(k)) * C_MPS


def isam2_params(gnss: list[str], pos_m: float = 0.02, vel_mps: float = 0.02,
                 clock_m: float = 0.02, drift_mps: float = 0.01) -> gtsam.ISAM2Params:
    """ISAM2 parameters with relinearisation thresholds per variable type in physical units
    (clocks are stored in seconds, so one scalar threshold would never relinearise them)."""
    th = gtsam.ISAM2ThresholdMap()
    th.insert(("x", np.full(3, pos_m)))
    th.insert(("v", np.full(3, vel_mps)))
    th.insert(("d", np.array([drift_mps / C_MPS])))
    for g in gnss:
        th.insert((g.lower(), np.array([clock_m / C_MPS])))
    p = gtsam.ISAM2Params()
    p.setRelinearizeThreshold(th)
    p.relinearizeSkip = 1
    return p
