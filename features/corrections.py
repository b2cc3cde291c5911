"""Broadcast atmospheric corrections: Klobuchar ionosphere and Saastamoinen troposphere (m)."""

from __future__ import annotations

import numpy as np

from .constants import C_MPS, F_L1_HZ, SECONDS_PER_DAY

# rows per block: arrays of 4096 float64 (32 KiB) stay in the cache and in the allocator's
# heap (the values are the same as over whole arrays)
_BLOCK = 4096


def klobuchar_iono_m(alpha, beta, lat_rad, lon_rad, el_rad, az_rad, tow_s,
                     freq_hz: float = F_L1_HZ) -> np.ndarray:
    """Klobuchar (IS-GPS-200 20.3.3.5.2.5) slant ionospheric delay in m, scaled to ``freq_hz``.

    ``alpha``, ``beta``: the four broadcast coefficients each (s/semicircle^n), or (4, N)
    arrays of them, row by row (the same values as one call per set); receiver
    geodetic ``lat_rad``, ``lon_rad``; satellite ``el_rad``, ``az_rad``; ``tow_s`` GPS seconds
    of week (any continuous GPS time works: only the time of day is used). Arrays broadcast to
    (N,). The L1 delay is multiplied by (F_L1/freq)^2.
    """
    a, b = (np.asarray(v, dtype=np.float64) for v in (alpha, beta))
    a, b = (v.reshape(4, -1) if v.size > 4 else v.reshape(4) for v in (a, b))
    lat, lon, el, az, t = np.broadcast_arrays(*(np.atleast_1d(np.asarray(v, dtype=np.float64))
                                                for v in (lat_rad, lon_rad, el_rad, az_rad,
                                                          tow_s)))
    freq = np.asarray(freq_hz, dtype=np.float64)
    n = len(lat) if lat.ndim == 1 else -1
    if n <= _BLOCK or (freq.ndim and freq.shape != (n,)) or any(
            v.ndim == 2 and v.shape[1] != n for v in (a, b)):
        return _klobuchar(a, b, lat, lon, el, az, t, freq)
    if freq.ndim == 0:
        freq = np.broadcast_to(freq, (n,))
    out = np.empty(n)
    for lo in range(0, n, _BLOCK):
        s = slice(lo, lo + _BLOCK)
        out[s] = _klobuchar(a[..., s] if a.ndim == 2 else a, b[..., s] if b.ndim == 2 else b,
                            lat[s], lon[s], el[s], az[s], t[s], freq[s])
    return out


def _klobuchar(a, b, lat, lon, el, az, t, freq_hz) -> np.ndarray:
    e_sc = el / np.pi                                   # elevation, semicircles
    psi = 0.0137 / (e_sc + 0.11) - 0.022                # Earth-centred angle, semicircles
    phi_i = lat / np.pi + psi * np.cos(az)
    phi_i = np.clip(phi_i, -0.416, 0.416)
    lam_i = lon / np.pi + psi * np.sin(az) / np.cos(phi_i * np.pi)
    phi_m = phi_i + 0.064 * np.cos((lam_i - 1.617) * np.pi)
    t_local = np.mod(4.32e4 * lam_i + t, SECONDS_PER_DAY)
    amp = np.maximum(a[0] + phi_m * (a[1] + phi_m * (a[2] + phi_m * a[3])), 0.0)
    per = np.maximum(b[0] + phi_m * (b[1] + phi_m * (b[2] + phi_m * b[3])), 72000.0)
    x = 2.0 * np.pi * (t_local - 50400.0) / per
    f = 1.0 + 16.0 * (0.53 - e_sc) ** 3                 # obliquity factor
    delay = f * 5e-9                                    # night: the constant term
    day = np.abs(x) < 1.57                              # day: the cosine's series too
    if day.any():
        xd = x[day]
        delay[day] = f[day] * (5e-9 + amp[day] * (1.0 - xd * xd / 2.0 + xd ** 4 / 24.0))
    return C_MPS * delay * (F_L1_HZ / freq_hz) ** 2


def saastamoinen_zenith_m(lat_rad, h_m, humidity: float = 0.7) -> np.ndarray:
    """The zenith delay (hydrostatic + wet, m) of :func:`saastamoinen_tropo_m`."""
    lat, h = np.broadcast_arrays(*(np.atleast_1d(np.asarray(v, dtype=np.float64))
                                   for v in (lat_rad, h_m)))
    h = np.clip(h, -100.0, 1.0e4)
    pres = 1013.25 * (1.0 - 2.2557e-5 * h) ** 5.2568                  # hPa
    temp = 15.0 - 6.5e-3 * h + 273.16                                   # K
    e = 6.108 * humidity * np.exp((17.15 * temp - 4684.0) / (temp - 38.45))  # hPa
    zhd = 0.0022768 * pres / (1.0 - 0.00266 * np.cos(2.0 * lat) - 0.00028 * h / 1e3)
    zwd = 0.002277 * (1255.0 / temp + 0.05) * e
    return zhd + zwd


def black_eisner_mapping(el_rad) -> np.ndarray:
    """The mapping function of :func:`saastamoinen_tropo_m`: 1.001/sqrt(0.002001 + sin^2 el),
    elevations below 1 deg as 1 deg."""
    el = np.maximum(np.atleast_1d(np.asarray(el_rad, dtype=np.float64)), np.radians(1.0))
    return 1.001 / np.sqrt(0.002001 + np.sin(el) ** 2)


def saastamoinen_tropo_m(lat_rad, h_m, el_rad, humidity: float = 0.7) -> np.ndarray:
    """Slant tropospheric delay in m: Saastamoinen zenith delays from a standard atmosphere
    (1013.25 hPa, 15 C at sea level, relative ``humidity``), mapped with the Black-Eisner
    function 1.001/sqrt(0.002001 + sin^2 el). Heights are clipped to [-100, 1e4] m and
    elevations below 1 deg are treated as 1 deg (the model is meaningless under that).
    The product of :func:`saastamoinen_zenith_m` and :func:`black_eisner_mapping` (a caller
    with many satellites per receiver position may take the zenith delay once per
    position)."""
    lat, h, el = np.broadcast_arrays(*(np.atleast_1d(np.asarray(v, dtype=np.float64))
                                       for v in (lat_rad, h_m, el_rad)))
    return saastamoinen_zenith_m(lat, h, humidity) * black_eisner_mapping(el)
