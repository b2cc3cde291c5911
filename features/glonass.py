"""GLONASS broadcast orbits: the state vector at t_b integrated to any time (ICD GLONASS 5.1,
A.3.1.2), the GLONASS satellite clock and the FDMA carrier frequencies.

Equations of motion in the rotating PZ-90 frame, with the J2 term, the centrifugal and
Coriolis accelerations and the lunisolar acceleration of the broadcast message held
constant over the interval::

    r'' = -mu r / |r|^3 - 3/2 J2 mu a^2 / |r|^5 (x (1 - 5 z^2/r^2), y (1 - 5 z^2/r^2),
          z (3 - 5 z^2/r^2)) + w^2 (x, y, 0) + 2 w (v_y, -v_x, 0) + a_ls

integrated by 4th-order Runge-Kutta from t_b, with equal steps of at most 60 s.
PZ-90.11 and WGS-84 / ITRF agree to centimetres: positions are used as ECEF as they are.
Clock: dt_sv = -tau_n + gamma_n (t - t_b) (RINEX stores -tau_n and +gamma_n).
"""

from __future__ import annotations

import numpy as np

from .constants import F_G1_BASE_HZ, F_G1_STEP_HZ, GM_GLO, J2_GLO, OMEGA_E_GLO_RADPS, RE_GLO_M

MAX_STEP_S = 60.0


def glonass_acceleration(state: np.ndarray, lunisolar: np.ndarray) -> np.ndarray:
    """Time derivative (N, 6) of states (N, 6) = (x, y, z, vx, vy, vz) in m, m/s."""
    return np.ascontiguousarray(_acceleration_t(np.ascontiguousarray(state.T),
                                                np.ascontiguousarray(lunisolar.T)).T)


def _acceleration_t(s: np.ndarray, lunisolar: np.ndarray) -> np.ndarray:
    """:func:`glonass_acceleration` of states held as rows (6, N) (lunisolar (3, N)): the same
    arithmetic on contiguous components."""
    x, y, z = s[0], s[1], s[2]
    vx, vy = s[3], s[4]
    r2 = x * x + y * y + z * z
    r = np.sqrt(r2)
    mu_r3 = GM_GLO / (r2 * r)
    j2 = 1.5 * J2_GLO * GM_GLO * RE_GLO_M ** 2 / (r2 * r2 * r)      # 3/2 J2 mu a^2 / r^5
    z5 = 5.0 * z * z / r2
    w2 = OMEGA_E_GLO_RADPS ** 2
    out = np.empty_like(s)
    out[:3] = s[3:]
    out[3] = (-mu_r3 - j2 * (1.0 - z5) + w2) * x + 2.0 * OMEGA_E_GLO_RADPS * vy + lunisolar[0]
    out[4] = (-mu_r3 - j2 * (1.0 - z5) + w2) * y - 2.0 * OMEGA_E_GLO_RADPS * vx + lunisolar[1]
    out[5] = (-mu_r3 - j2 * (3.0 - z5)) * z + lunisolar[2]
    return out


def integrate_glonass(state0, lunisolar, dt_s, max_step_s: float = MAX_STEP_S) -> np.ndarray:
    """States (N, 6) at t_b + ``dt_s`` from states ``state0`` (N, 6) at t_b: RK4 with
    ceil(|dt| / max_step) equal steps per satellite (forwards or backwards). Internally the
    states are rows (6, N), in order of decreasing step count, so that the satellites still
    stepping are a leading slice (satellite by satellite the same arithmetic)."""
    s = np.array(state0, dtype=np.float64, copy=True).reshape(-1, 6)
    acc = np.broadcast_to(np.asarray(lunisolar, dtype=np.float64), (len(s), 3))
    dt = np.broadcast_to(np.asarray(dt_s, dtype=np.float64), (len(s),))
    steps = np.ceil(np.abs(dt) / max_step_s).astype(np.int64)
    h = np.where(steps > 0, dt / np.maximum(steps, 1), 0.0)
    n_max = int(steps.max()) if len(steps) else 0
    if n_max == 0:
        return s
    order = np.argsort(-steps, kind="stable")
    st, acc_t, h_t = s[order].T.copy(), acc[order].T.copy(), h[order][None, :]
    # satellites with more than k steps: the first active[k]
    active = np.searchsorted(-steps[order], -np.arange(n_max), side="left")
    for m in active.tolist():
        x, ha, la = st[:, :m], h_t[:, :m], acc_t[:, :m]
        k1 = _acceleration_t(x, la)
        k2 = _acceleration_t(x + 0.5 * ha * k1, la)
        k3 = _acceleration_t(x + 0.5 * ha * k2, la)
        k4 = _acceleration_t(x + ha * k3, la)
        st[:, :m] = x + ha / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    s[order] = st.T
    return s


def glonass_clock_s(clock_bias_s, rel_freq_bias, dt_s) -> np.ndarray:
    """Satellite clock offset (s) at t_b + dt: -tau_n + gamma_n dt."""
    return np.asarray(clock_bias_s) + np.asarray(rel_freq_bias) * np.asarray(dt_s)


def glonass_g1_hz(channel) -> np.ndarray:
    """G1 carrier frequency (Hz) of FDMA frequency number(s) ``channel`` (-7..6)."""
    return F_G1_BASE_HZ + F_G1_STEP_HZ * np.asarray(channel, dtype=np.float64)
