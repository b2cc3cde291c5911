"""Broadcast-ephemeris satellite states (IS-GPS-200 / BDS-SIS-ICD / Galileo OS-SIS-ICD /
ICD GLONASS).

Positions are ECEF in the frame of the transmit instant (no Earth rotation during flight:
the pseudorange model adds the Sagnac term). Keplerian clock offsets include the
relativistic term and subtract the single-frequency group delay (``NavData.tgd_s``); Keplerian
velocities are the time derivative of the orbit equations (closed form, one evaluation).
GLONASS states come from integrating the broadcast state vector (``features.glonass``), whose
clock already holds the relativistic term.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .columns import distinct_codes, str_array, string_keys
from .constants import (F_REL_BDS, F_REL_GAL, F_REL_GPS, GM_BDS, GM_GAL, GM_GPS,
                        OMEGA_E_BDS_RADPS, OMEGA_E_RADPS)
from .glonass import glonass_clock_s, integrate_glonass

if TYPE_CHECKING:      # the navigation reader screens its records with this module
    from .readers.rinex_nav import NavData

BDS_GEO_PRNS = frozenset([1, 2, 3, 4, 5, 59, 60, 61, 62, 63])
# GLONASS sends a state every 30 min for +-15 min around t_b; an hour away the integration
# is off by tens of metres, so a missing record may be bridged for 30 min at most
MAX_AGE_S = {"G": 4 * 3600.0, "J": 4 * 3600.0, "C": 4 * 3600.0, "E": 4 * 3600.0,
             "R": 1800.0}


def _per_satellite(sv_ids, test) -> np.ndarray:
    """``test(str(sv))`` for each satellite id, evaluated once per distinct id."""
    uniques, codes = distinct_codes(sv_ids)
    if not len(uniques):
        return np.zeros(len(codes), dtype=bool)
    return np.array([test(str(s)) for s in uniques], dtype=bool)[codes]


def is_bds_geo(sv_ids) -> np.ndarray:
    """True for BeiDou GEO satellites by PRN (C01-C05, C59-C63)."""
    return _per_satellite(sv_ids, lambda c: c[0] == "C" and int(c[1:]) in BDS_GEO_PRNS)


def _first_char_is(sv_ids: np.ndarray, letter: str) -> np.ndarray:
    """``sv_ids`` (a ``U`` array) starting with ``letter``, without string operations."""
    if sv_ids.dtype.itemsize == 0 or len(sv_ids) == 0:
        return np.zeros(len(sv_ids), dtype=bool)
    u = np.ascontiguousarray(sv_ids).view(np.uint32).reshape(len(sv_ids), -1)
    return u[:, 0] == ord(letter)


def _is_glonass(sv_ids: np.ndarray) -> np.ndarray:
    return _first_char_is(str_array(sv_ids), "R")


def _codes(tab_sv: np.ndarray, q_sv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Integer codes of the records' and the queries' satellite ids, equal where the ids
    are (one sort of int64 keys; strings only where the ids are longer than 3 characters)."""
    kt, kq = string_keys(tab_sv), string_keys(q_sv)
    if kt is None or kq is None:
        _, inv = np.unique(np.concatenate([tab_sv, q_sv]), return_inverse=True)
        return inv[:len(tab_sv)], inv[len(tab_sv):]
    return kt, kq


def select_ephemeris(eph: NavData, sv_ids, t_gps_s, max_age_s: dict | None = None) -> np.ndarray:
    """Row index into ``eph.kepler_records`` (``eph.glonass_records`` for GLONASS satellites)
    of the healthy record with toe nearest ``t_gps_s`` per query; -1 where the satellite has
    none within ``max_age_s[gnss]`` (defaults in ``MAX_AGE_S``). Among records equally near
    (the same toe twice, or a query halfway between two) the first in the table's order."""
    sv_ids = str_array(sv_ids)
    return _select(eph, sv_ids, np.asarray(t_gps_s, dtype=np.float64), max_age_s,
                   _is_glonass(sv_ids))


def _select(eph: NavData, sv_ids: np.ndarray, t: np.ndarray, max_age_s, is_r: np.ndarray):
    if not is_r.any():
        return _select_rows(eph.kepler_records, sv_ids, t, max_age_s)
    out = np.full(len(sv_ids), -1, dtype=np.int64)
    for tab, sel in ((eph.kepler_records, ~is_r), (eph.glonass_records, is_r)):
        if sel.any():
            out[sel] = _select_rows(tab, sv_ids[sel], t[sel], max_age_s)
    return out


def _select_rows(tab, sv_ids: np.ndarray, t: np.ndarray, max_age_s: dict | None) -> np.ndarray:
    """Per query the record of its satellite with toe nearest ``t`` (see select_ephemeris).

    Records sorted by (satellite, toe) and keyed ``rank * (span + 4) + (toe - t0)`` (rank:
    the satellite's among the records'; every satellite's keys apart from the next one's); a
    query's key (its time clipped to the records' span +- 1 s) is searched among them once,
    and of the records at the position found and its two neighbours, within the satellite's
    own, the nearest is taken (distances from the exact times; the neighbours cover the
    key's rounding). Records without a finite toe are never taken."""
    ages = MAX_AGE_S if max_age_s is None else {**MAX_AGE_S, **max_age_s}
    out = np.full(len(sv_ids), -1, dtype=np.int64)
    if len(tab) == 0 or len(sv_ids) == 0:
        return out
    toe = np.asarray(tab["toe_gps_s"], dtype=np.float64)
    tab_sv = str_array(tab["sv_id"])
    usable = np.flatnonzero(np.asarray(tab["healthy"], dtype=bool) & np.isfinite(toe))
    if not len(usable):
        return out
    rec_code, q_code = _codes(tab_sv[usable], sv_ids)
    order = np.lexsort((toe[usable], rec_code))          # stable: equal toe in table order
    rec_code, rec_toe, rec_row = rec_code[order], toe[usable][order], usable[order]
    # each satellite's records: [first, last] of the sorted records
    new_sv = np.r_[True, rec_code[1:] != rec_code[:-1]]
    starts = np.flatnonzero(new_sv)
    lasts = np.r_[starts[1:], len(rec_code)] - 1
    rank = np.cumsum(new_sv) - 1
    # the first record of each run of equal (satellite, toe): ties go to the table's first
    run_first = np.flatnonzero(new_sv | np.r_[True, rec_toe[1:] != rec_toe[:-1]])
    first_of = np.repeat(run_first, np.diff(np.r_[run_first, len(rec_code)]))
    t0 = rec_toe.min()
    span = float(rec_toe.max() - t0)
    width = span + 4.0                                  # keys of a satellite: [-1, span + 1]
    rec_key = rank * width + (rec_toe - t0)
    age = np.array([ages.get(str(tab_sv[rec_row[i]])[0], 4 * 3600.0) for i in starts])
    # the queries' satellites among the records', block by block of queries
    ucode = rec_code[starts]
    for b0 in range(0, len(sv_ids), _BLOCK):
        qc, tq = q_code[b0:b0 + _BLOCK], t[b0:b0 + _BLOCK]
        q_rank = np.minimum(np.searchsorted(ucode, qc), len(ucode) - 1)
        known = ucode[q_rank] == qc
        lo, hi = starts[q_rank], lasts[q_rank]
        i = np.searchsorted(rec_key, q_rank * width + np.clip(tq - t0, -1.0, span + 1.0))
        best = best_d = None
        for c in (i - 1, i, i + 1):
            k = first_of[np.clip(c, lo, hi)]
            d = np.abs(tq - rec_toe[k])
            if best is None:
                best, best_d = k, d
                continue
            # nearer, or as near and earlier in the table
            better = (d < best_d) | ((d == best_d) & (rec_row[k] < rec_row[best]))
            best = np.where(better, k, best)
            best_d = np.where(better, d, best_d)
        ok = known & (best_d <= age[q_rank])
        out[b0 + np.flatnonzero(ok)] = rec_row[best[ok]]
    return out


# rows per block of the orbit evaluation: arrays of 4096 float64 (32 KiB) stay in the cache
# and in the allocator's heap (arrays over 128 KiB are mapped and faulted in anew each time)
_BLOCK = 4096


def _record_params(tab, names=None) -> dict:
    """Per Keplerian record (a few hundred, then indexed per query): the parameters ``names``
    (default ``_PARAMS``) as float64, and the system's GM, Earth rotation rate, relativistic
    F and the BeiDou GEO flag; then the terms of the orbit and clock equations that depend
    on the record alone (:data:`_DERIVED`: each the expression the per-row equations had,
    evaluated once per record: the same values)."""
    out = {k: np.asarray(tab[k], dtype=np.float64) for k in (names or _PARAMS)}
    gnss = str_array(tab["gnss"])
    is_c, is_e = gnss == "C", gnss == "E"
    out["gm"] = np.where(is_c, GM_BDS, np.where(is_e, GM_GAL, GM_GPS))
    out["we"] = np.where(is_c, OMEGA_E_BDS_RADPS, OMEGA_E_RADPS)
    out["frel"] = np.where(is_c, F_REL_BDS, np.where(is_e, F_REL_GAL, F_REL_GPS))
    out["geo"] = is_bds_geo(tab["sv_id"])
    out["a"] = out["sqrt_a"] ** 2
    out["n"] = np.sqrt(out["gm"] / out["a"] ** 3) + out["delta_n"]
    out["fes"] = out["frel"] * out["e"] * out["sqrt_a"]          # F e sqrt(A)
    if "omega0" in out:
        with np.errstate(invalid="ignore"):      # a damaged record (e >= 1): NaN states
            out["sqrt_1me2"] = np.sqrt(1.0 - out["e"] * out["e"])
        out["ae"] = out["a"] * out["e"]
        out["we_toe"] = out["we"] * out["toe_sow"]
        # the node's rate in ECEF (GEO: in the inertial-like frame)
        out["om_dot"] = np.where(out["geo"], out["omega_dot"], out["omega_dot"] - out["we"])
    return out


def _kepler(rec: dict, rows: np.ndarray, tt: np.ndarray, what: str):
    """Keplerian states of records ``rows`` (of ``rec``, from :func:`_record_params`) at the
    times ``tt``: (positions (N,3) or None, velocities (N,3) or None, clocks (N,)).
    ``what``: "velocity" (all three), "position" (no velocities: NaN), "clock" (clocks only).

    Eccentric anomaly: Newton on Kepler's equation until every row's step is under 1e-14
    rad (all rows in lockstep, block by block); then the orbit of IS-GPS-200 table 20-IV
    (BDS-SIS-ICD 5.2.4.12 for GEO) block by block (:func:`_orbit_block`), the GEO rows in
    blocks of their own."""
    return _kepler_at(_kepler_blocks(rec, rows), len(rows), tt, what)


def _kepler_blocks(rec: dict, rows: np.ndarray) -> list:
    """The records' parameters gathered per row, in the blocks of :func:`_kepler` (time-free:
    several evaluations at other times share them)."""
    n = len(rows)
    names = [k for k in _ROW_PARAMS if k in rec]
    table = np.stack([rec[k] for k in names])            # (parameters, records)
    geo_q = rec["geo"][rows]
    n_geo = int(np.count_nonzero(geo_q))
    perm = np.argsort(geo_q, kind="stable") if 0 < n_geo < n else None
    bounds = [*range(0, n - n_geo, _BLOCK), *range(n - n_geo, n, _BLOCK), n]
    blocks = []
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        q = slice(lo, hi) if perm is None else perm[lo:hi]
        b = dict(zip(names, np.take(table, rows[q], axis=1)))
        b["q"], b["geo"] = q, lo >= n - n_geo
        blocks.append(b)
    return blocks


def _kepler_at(blocks: list, n: int, tt: np.ndarray, what: str):
    """:func:`_kepler` of the gathered ``blocks`` (:func:`_kepler_blocks`, ``n`` rows) at
    ``tt``."""
    for b in blocks:
        b["tt"] = tt[b["q"]]
        b["tk"] = b["tt"] - b["toe_gps_s"]
        b["mk"] = b["m0"] + b["n"] * b["tk"]
        b["ek"] = b["mk"]                  # never written: each step makes a new array
    for _ in range(30 if blocks else 0):
        step = []
        for b in blocks:
            ek, e = b["ek"], b["e"]
            b["sin"], b["cos"] = np.sin(ek), np.cos(ek)
            d = (ek - e * b["sin"] - b["mk"]) / (1.0 - e * b["cos"])
            b["ek"], b["last"] = ek - d, ek
            step.append(np.max(np.abs(d)))
        if np.max(step) < 1e-14:     # NaN in any row: all 30 iterations, as one array would
            break
    pos = np.empty((n, 3)) if what != "clock" else None
    vel = np.empty((n, 3)) if what == "velocity" else None
    clk = np.empty(n)
    for b in blocks:
        # sin E and cos E of the last iteration where its step left E as it was
        moved = np.flatnonzero(b["ek"] != b["last"])
        sin_e = b["sin"]
        sin_e[moved] = np.sin(b["ek"][moved])
        if pos is not None:
            b["cos"][moved] = np.cos(b["ek"][moved])
            _orbit_block(b, sin_e, pos, vel)
        dt = b["tt"] - b["toc_gps_s"]
        clk[b["q"]] = (b["af0"] + b["af1"] * dt + b["af2"] * dt * dt
                       + b["fes"] * sin_e - b["tgd_s"])
    if what == "position":
        vel = np.full((n, 3), np.nan)
    return pos, vel, clk


def _orbit_block(p: dict, sin_e: np.ndarray, pos: np.ndarray, vel: np.ndarray | None):
    """ECEF positions of one block (rows ``p["q"]``, all GEO or none: ``p["geo"]``) into
    ``pos`` from its eccentric anomaly (``sin_e``, ``p["cos"]``: its sine and cosine); with ``vel`` the ECEF velocities (m/s)
    too, the time derivatives of the same equations: dE/dt = n/(1 - e cos E),
    dnu/dt = sqrt(1 - e^2) dE/dt / (1 - e cos E), du, dr, di from the harmonic terms, the
    node rate, and for GEO the derivative of the rotation by the Earth rotation since toe."""
    e, tk, a, we, geo = p["e"], p["tk"], p["a"], p["we"], p["geo"]
    cos_e = p["cos"]                                    # cos E (sin E: ``sin_e``)
    vk = np.arctan2(p["sqrt_1me2"] * sin_e, cos_e - e)
    phi = vk + p["omega"]
    phi2 = 2 * phi
    s2, c2 = np.sin(phi2), np.cos(phi2)
    uk = phi + p["cus"] * s2 + p["cuc"] * c2
    one_e = 1.0 - e * cos_e
    rk = a * one_e + p["crs"] * s2 + p["crc"] * c2
    ik = p["i0"] + p["idot"] * tk + p["cis"] * s2 + p["cic"] * c2
    cu, su = np.cos(uk), np.sin(uk)
    xp, yp = rk * cu, rk * su
    # MEO/IGSO: longitude of the node in ECEF; GEO: node in the inertial-like frame, then
    # rotate by -5 deg about x and by the Earth rotation since toe (BDS-SIS-ICD 5.2.4.12)
    om = p["omega0"] + p["om_dot"] * tk - p["we_toe"]
    co, so, ci, si = np.cos(om), np.sin(om), np.cos(ik), np.sin(ik)
    yp_ci = yp * ci
    x = xp * co - yp_ci * so
    y = xp * so + yp_ci * co
    z = yp * si
    if vel is not None:
        ek_dot = p["n"] / one_e
        phi_dot = p["sqrt_1me2"] * ek_dot / one_e
        uk_dot = phi_dot * (1.0 + 2.0 * (p["cus"] * c2 - p["cuc"] * s2))
        rk_dot = p["ae"] * sin_e * ek_dot + 2.0 * phi_dot * (p["crs"] * c2 - p["crc"] * s2)
        ik_dot = p["idot"] + 2.0 * phi_dot * (p["cis"] * c2 - p["cic"] * s2)
        xp_dot = rk_dot * cu - yp * uk_dot
        yp_dot = rk_dot * su + xp * uk_dot
        om_dot = p["om_dot"]
        yp_si_di = z * ik_dot
        yp_dot_ci = yp_dot * ci
        vx = xp_dot * co - yp_dot_ci * so + yp_si_di * so - om_dot * y
        vy = xp_dot * so + yp_dot_ci * co - yp_si_di * co + om_dot * x
        vz = yp_dot * si + yp_ci * ik_dot
    if geo:
        c5, s5 = np.cos(np.radians(-5.0)), np.sin(np.radians(-5.0))
        xg, yg, zg = x, y * c5 + z * s5, -y * s5 + z * c5
        ang = we * tk
        ca, sa = np.cos(ang), np.sin(ang)
        x, y, z = ca * xg + sa * yg, -sa * xg + ca * yg, zg
        if vel is not None:
            vxg, vyg, vzg = vx, vy * c5 + vz * s5, -vy * s5 + vz * c5
            vx = ca * vxg + sa * vyg + we * y
            vy = -sa * vxg + ca * vyg - we * x
            vz = vzg
    q = p["q"]
    pos[q, 0], pos[q, 1], pos[q, 2] = x, y, z
    if vel is not None:
        vel[q, 0], vel[q, 1], vel[q, 2] = vx, vy, vz


# what the per-row equations read (the other parameters only enter the per-record terms)
_ROW_PARAMS = ("toe_gps_s", "m0", "n", "e", "toc_gps_s", "af0", "af1", "af2", "fes", "tgd_s",
               "sqrt_1me2", "omega", "cus", "cuc", "crs", "crc", "i0", "idot", "cis", "cic",
               "omega0", "om_dot", "we_toe", "a", "ae", "we")
_GLONASS_STATE = ("x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps")
_GLONASS_ACC = ("ax_mps2", "ay_mps2", "az_mps2")
_PARAMS = ("sqrt_a", "delta_n", "m0", "e", "omega", "cus", "cuc", "crs", "crc", "i0", "idot",
           "cis", "cic", "omega0", "omega_dot", "toe_sow", "toe_gps_s", "toc_gps_s", "af0", "af1",
           "af2", "tgd_s")


def _neighbour_pairs(sv: np.ndarray, toe: np.ndarray, window_s: float):
    """(i, j): the pairs of distinct records of one satellite with toe within ``window_s``
    (each pair both ways), from one sort by (satellite, toe): each record's candidates are a
    run of the sorted records (a search with a second's margin), then tested exactly."""
    if not len(sv):
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    _, code = distinct_codes(sv)
    if not np.isfinite(toe).all():
        return _neighbour_pairs_by_satellite(code, toe, window_s)
    order = np.lexsort((toe, code))
    c, t = code[order], toe[order]
    t0 = float(t.min())
    width = float(t.max()) - t0 + 2.0 * window_s + 4.0   # a satellite's keys apart from the next
    key = c * width + (t - t0)
    lo = np.searchsorted(key, key - (window_s + 1.0), side="left")
    hi = np.searchsorted(key, key + (window_s + 1.0), side="right")
    count = hi - lo
    a = np.repeat(np.arange(len(c)), count)
    b = lo[a] + (np.arange(len(a)) - np.repeat(np.cumsum(count) - count, count))
    near = (a != b) & (c[a] == c[b]) & (np.abs(t[a] - t[b]) <= window_s)
    return order[a[near]], order[b[near]]


def _neighbour_pairs_by_satellite(code: np.ndarray, toe: np.ndarray, window_s: float):
    """:func:`_neighbour_pairs` satellite by satellite (any toe, NaN included)."""
    order = np.argsort(code, kind="stable")
    bounds = np.flatnonzero(np.r_[True, np.diff(code[order]) != 0, True])
    pi, pj = [], []
    for lo, hi in zip(bounds[:-1].tolist(), bounds[1:].tolist()):
        if hi - lo < 2:
            continue
        idx = order[lo:hi]
        t = toe[idx]
        near = np.abs(t[:, None] - t[None, :]) <= window_s
        np.fill_diagonal(near, False)
        a, b = np.nonzero(near)
        pi.append(idx[a])
        pj.append(idx[b])
    if not pi:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    return np.concatenate(pi), np.concatenate(pj)


def _agree_with_a_neighbour(sv: np.ndarray, toe: np.ndarray, window_s: float,
                            tolerance_m: float, position_at, own_position=None) -> np.ndarray:
    """Records kept by the neighbour check: ``position_at(i, t)`` gives record i's position
    at times t; record k passes when, at the reference time of some other record of its
    satellite within ``window_s``, it lies within ``tolerance_m`` of that record's own
    position, or when it has no such neighbour. ``own_position(i, j)``, when given, gives
    (record i at toe[j], record j at its own toe) instead of two ``position_at``."""
    i, j = _neighbour_pairs(sv, toe, window_s)
    if not len(i):
        return np.ones(len(sv), dtype=bool)
    if own_position is None:
        there, own = position_at(i, toe[j]), position_at(j, toe[j])
    else:
        there, own = own_position(i, j)
    agree = np.linalg.norm(there - own, axis=1) <= tolerance_m
    checked = np.bincount(i, minlength=len(sv)) > 0
    agreed = np.bincount(i, weights=agree, minlength=len(sv)) > 0
    return ~checked | agreed


def consistent_kepler_records(table, window_s: float = 4 * 3600.0,
                              tolerance_m: float = 1000.0) -> np.ndarray:
    """Which Keplerian records (rows of ``NavData.kepler_records``) fit their satellite's orbit as its
    neighbouring records give it (see :func:`_agree_with_a_neighbour`). Merged broadcast
    files carry strays: on 2016-06-06 a record labelled G14 with sqrt(A) = 6493 m^1/2 (a
    QZSS orbit), healthy; good neighbours agree to metres."""
    sv = np.asarray(table["sv_id"])
    rec = _record_params(table)
    toe = rec["toe_gps_s"]

    def position_at(rows, t):
        return _kepler(rec, rows, t, "position")[0]

    def own_position(i, j):
        # one evaluation: the pairs' records at the neighbours' toe, every record at its own
        n = len(toe)
        p = _kepler(rec, np.r_[i, np.arange(n)], np.r_[toe[j], toe], "position")[0]
        return p[:len(i)], p[len(i):][j]

    return _agree_with_a_neighbour(sv, toe, window_s, tolerance_m, position_at, own_position)


def consistent_glonass_records(table, window_s: float = 3600.0,
                               tolerance_m: float = 1000.0) -> np.ndarray:
    """Which GLONASS records (rows of ``NavData.glonass_records``) fit their satellite's orbit: each
    state integrated to its neighbours' t_b (see :func:`_agree_with_a_neighbour`). Merged
    broadcast files carry copies of a state vector under a wrong epoch (17 s or 15 min off:
    tens to thousands of km); consecutive good records agree to tens of metres."""
    state = np.column_stack([np.asarray(table[k], dtype=np.float64) for k in _GLONASS_STATE])
    acc = np.column_stack([np.asarray(table[k], dtype=np.float64) for k in _GLONASS_ACC])
    toe = np.asarray(table["toe_gps_s"], dtype=np.float64)

    def position_at(rows, t):
        return integrate_glonass(state[rows], acc[rows], t - toe[rows])[:, :3]

    return _agree_with_a_neighbour(np.asarray(table["sv_id"]), toe, window_s, tolerance_m,
                                   position_at)


def satellite_states(eph: NavData, sv_ids, t_tx_gps_s, max_age_s: dict | None = None,
                     velocity: bool = True):
    """Satellite ECEF position (N,3) m, velocity (N,3) m/s and clock offset (N,) s at the
    transmit times ``t_tx_gps_s`` (continuous GPS s).

    Keplerian: clock_s = af0 + af1*dt + af2*dt^2 + F*e*sqrt(A)*sin(E) - tgd (dt from toc),
    velocities the time derivative of the orbit equations (closed form); GLONASS:
    -tau_n + gamma_n (t - t_b). Rows whose satellite has no healthy ephemeris within the
    maximum age are NaN. ``velocity=False`` leaves the Keplerian velocities NaN (positions and
    clocks are the same).
    """
    return _states(eph, sv_ids, t_tx_gps_s, max_age_s, "velocity" if velocity else "position")


def satellite_clocks(eph: NavData, sv_ids, t_tx_gps_s, max_age_s: dict | None = None):
    """The clock offsets (N,) s of :func:`satellite_states` alone (the same values; no orbit
    beyond the eccentric anomaly, no GLONASS integration)."""
    return _states(eph, sv_ids, t_tx_gps_s, max_age_s, "clock")[2]


def _states(eph: NavData, sv_ids, t_tx_gps_s, max_age_s, what: str):
    """(positions, velocities, clocks) of :func:`satellite_states`; ``what`` as in
    :func:`_kepler` ("clock": positions and velocities None)."""
    t = np.asarray(t_tx_gps_s, dtype=np.float64)
    return SatelliteQueries(eph, sv_ids, t, max_age_s).evaluate(t, what)


class SatelliteQueries:
    """Satellites ``sv_ids`` queried at several nearby times (the transmit-time iteration):
    the ephemeris selection and the records' parameters gathered per row are kept between
    evaluations. ``evaluate(t, what)`` gives what :func:`satellite_states` (``what``
    "velocity" or "position") or :func:`satellite_clocks` ("clock": positions and velocities
    None) give at ``t``, the same values: a row keeps its record where that record is
    provably still the one selected at ``t`` (strictly nearer than its satellite's
    neighbouring records, within the age limit), and the other rows are selected anew."""

    def __init__(self, eph: NavData, sv_ids, t_gps_s, max_age_s: dict | None = None):
        self.eph, self.max_age_s = eph, max_age_s
        self.sv_ids = str_array(sv_ids)
        self.is_r = _is_glonass(self.sv_ids)
        self._select_at(np.asarray(t_gps_s, dtype=np.float64))

    def _tables(self):
        """(record table, the queries it serves): the Keplerian records for every system but
        GLONASS, the GLONASS records for GLONASS."""
        return ((self.eph.kepler_records, ~self.is_r), (self.eph.glonass_records, self.is_r))

    def _select_at(self, t: np.ndarray) -> None:
        """The selection at ``t``: each query's record of nearest toe by the midpoints
        between its satellite's records (a guess), kept where it is provably the record
        :func:`select_ephemeris` selects (:func:`_still_selected`); the search itself for
        the others (none for satellites without usable records)."""
        self.t_sel, self._toes, self._blocks = t, {}, None
        idx = np.full(len(self.sv_ids), -1, dtype=np.int64)
        redo = []
        for k, (tab, sel) in enumerate(self._tables()):
            rows = np.flatnonzero(sel)
            if not len(rows):
                continue
            guess = _nearest_guess(tab, self.sv_ids[rows], t[rows])
            found = np.flatnonzero(guess >= 0)
            if len(found):
                self._toes[k] = _neighbour_toes(tab, self.max_age_s)
                good = _still_selected(tab, self._toes[k], guess[found], t[rows[found]])
                idx[rows[found[good]]] = guess[found[good]]
                redo.append(rows[found[~good]])
        redo = np.concatenate(redo) if redo else np.zeros(0, dtype=np.int64)
        if len(redo):
            idx[redo] = _select(self.eph, self.sv_ids[redo], t[redo], self.max_age_s,
                                self.is_r[redo])
        self.idx = idx

    def _reselect(self, t: np.ndarray) -> None:
        """Make ``idx`` the selection at ``t``."""
        if t is self.t_sel:
            return
        idx = self.idx
        keep = np.zeros(len(idx), dtype=bool)
        for k, (tab, sel) in enumerate(self._tables()):
            rows = np.flatnonzero(sel & (idx >= 0))
            if len(rows):
                if k not in self._toes:
                    self._toes[k] = _neighbour_toes(tab, self.max_age_s)
                keep[rows] = _still_selected(tab, self._toes[k], idx[rows], t[rows])
            # a satellite without usable records has none at any time
            lost = np.flatnonzero(sel & (idx < 0))
            if len(lost):
                toe = np.asarray(tab["toe_gps_s"], dtype=np.float64)
                usable = np.asarray(tab["healthy"], dtype=bool) & np.isfinite(toe)
                have = set(str_array(tab["sv_id"])[usable].tolist())
                ids = self.sv_ids[lost].tolist()
                keep[lost] = [i not in have for i in ids]
        redo = np.flatnonzero(~keep)
        if len(redo):
            new = _select(self.eph, self.sv_ids[redo], t[redo], self.max_age_s,
                          self.is_r[redo])
            if (new != idx[redo]).any():
                self._select_at(t)
                return
        self.t_sel = t

    def evaluate(self, t: np.ndarray, what: str = "velocity"):
        rows, p, v, c = self.evaluate_selected(t, what)
        n = len(self.idx)
        if len(rows) == n:    # every row has a record: no scatters
            return p, v, c
        pos = vel = None
        if p is not None:
            pos = np.full((n, 3), np.nan)
            pos[rows] = p
        if v is not None:
            vel = np.full((n, 3), np.nan)
            vel[rows] = v
        clk = np.full(n, np.nan)
        clk[rows] = c
        return pos, vel, clk

    def evaluate_selected(self, t: np.ndarray, what: str = "velocity"):
        """(rows with a record at ``t``, in order; their positions, velocities, clocks as
        :meth:`evaluate` gives them: the other rows' NaN left out)."""
        t = np.asarray(t, dtype=np.float64)
        self._reselect(t)
        eph, idx, is_r = self.eph, self.idx, self.is_r
        n = len(idx)
        ok = (idx >= 0) & ~is_r
        all_ok = bool(n and ok.all())
        if self._blocks is None:
            rows = idx if all_ok else idx[ok]
            self._blocks = _kepler_blocks(_record_params(eph.kepler_records), rows) \
                if len(rows) else []
        if all_ok:    # every row Keplerian, with a record: no gathers or scatters
            return (np.arange(n), *_kepler_at(self._blocks, n, t, what))
        ok_r = (idx >= 0) & is_r
        if not ok_r.any():
            rows = np.flatnonzero(ok)
            p, v, c = _kepler_at(self._blocks, len(rows), t[rows], what)
            return rows, p, (np.full((len(rows), 3), np.nan) if v is None and p is not None
                             else v), c
        rows = np.flatnonzero(idx >= 0)
        m = len(rows)
        kep, glo = ok[rows], ok_r[rows]
        pos = vel = None
        if what != "clock":
            pos = np.full((m, 3), np.nan)
            vel = np.full((m, 3), np.nan)
        clk = np.full(m, np.nan)
        if kep.any():
            p, v, c = _kepler_at(self._blocks, int(kep.sum()), t[ok], what)
            if p is not None:
                pos[kep] = p
            if what == "velocity":
                vel[kep] = v
            clk[kep] = c
        if what == "clock":
            clk[glo] = _glonass_clocks(eph, idx[ok_r], t[ok_r])
        else:
            pos[glo], vel[glo], clk[glo] = _glonass_satellite_states(eph, idx[ok_r], t[ok_r])
        return rows, pos, vel, clk


def _still_selected(tab, toes, rec: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Whether record ``rec`` (rows of ``tab``, each selected for its query at some time) is
    the one :func:`_select_rows` selects at ``t``: within the age limit and strictly nearer
    (distances as that search computes them) than the previous and the next distinct toe
    among its satellite's usable records (the nearest of all then, ties impossible);
    ``toes``: :func:`_neighbour_toes` of the table."""
    prev, nxt, age = toes
    toe = np.asarray(tab["toe_gps_s"], dtype=np.float64)[rec]
    d = np.abs(t - toe)
    return (d <= age[rec]) & (d < np.abs(t - prev[rec])) & (d < np.abs(t - nxt[rec]))


def _nearest_guess(tab, sv_ids: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Per query a usable record of its satellite (rows of ``tab``) whose toe is nearest
    ``t`` by the midpoints between the satellite's distinct toes (the first in table order
    among equal toe); -1 where the satellite has no usable record. A guess: rounding and
    ties are left to :func:`_still_selected` and the age limit is not applied."""
    out = np.full(len(sv_ids), -1, dtype=np.int64)
    toe = np.asarray(tab["toe_gps_s"], dtype=np.float64)
    tab_sv = str_array(tab["sv_id"])
    usable = np.flatnonzero(np.asarray(tab["healthy"], dtype=bool) & np.isfinite(toe))
    if not len(usable) or not len(sv_ids):
        return out
    rec_code, q_code = _codes(tab_sv[usable], sv_ids)
    order = np.lexsort((toe[usable], rec_code))          # stable: equal toe in table order
    c, tt, row = rec_code[order], toe[usable][order], usable[order]
    new_sv = np.r_[True, c[1:] != c[:-1]]
    starts = np.flatnonzero(new_sv | np.r_[True, tt[1:] != tt[:-1]])   # runs of equal toe
    run_toe, run_new_sv = tt[starts], new_sv[starts]
    run_sat = np.cumsum(run_new_sv) - 1
    first_run = np.flatnonzero(run_new_sv)               # each satellite's first run
    last_run = np.r_[first_run[1:], len(starts)] - 1
    ucode = c[starts[first_run]]
    inner = run_sat[1:] == run_sat[:-1]                  # between two runs of a satellite
    t0 = float(run_toe.min())
    span = float(run_toe.max()) - t0
    width = span + 4.0                                   # a satellite's keys: [-1, span + 1]
    mid_key = run_sat[1:][inner] * width + (0.5 * (run_toe[1:] + run_toe[:-1])[inner] - t0)
    q_sat = np.minimum(np.searchsorted(ucode, q_code), len(ucode) - 1)
    known = ucode[q_sat] == q_code
    pos = np.searchsorted(mid_key, q_sat * width + np.clip(t - t0, -1.0, span + 1.0),
                          side="right")
    # the midpoints before a satellite's: one fewer than its runs, per satellite before it
    run = first_run[q_sat] + pos - (first_run[q_sat] - q_sat)
    run = np.clip(run, first_run[q_sat], last_run[q_sat])
    out[known] = row[starts[run[known]]]
    return out


def _neighbour_toes(tab, max_age_s):
    """Per record of ``tab``: the previous and the next distinct toe among its satellite's
    usable (healthy, finite toe) records (-inf / inf where none; NaN for unusable records)
    and its age limit."""
    ages = MAX_AGE_S if max_age_s is None else {**MAX_AGE_S, **max_age_s}
    n = len(tab)
    prev, nxt = np.full(n, np.nan), np.full(n, np.nan)
    toe = np.asarray(tab["toe_gps_s"], dtype=np.float64)
    tab_sv = str_array(tab["sv_id"])
    usable = np.flatnonzero(np.asarray(tab["healthy"], dtype=bool) & np.isfinite(toe))
    age = np.array([ages.get(str(s)[:1], 4 * 3600.0) for s in tab_sv.tolist()]) \
        if n else np.zeros(0)
    if not len(usable):
        return prev, nxt, age
    code = _codes(tab_sv[usable], tab_sv[:0])[0]
    order = np.lexsort((toe[usable], code))
    c, tt, row = code[order], toe[usable][order], usable[order]
    new_sv = np.r_[True, c[1:] != c[:-1]]
    new_run = new_sv | np.r_[True, tt[1:] != tt[:-1]]
    run = np.cumsum(new_run) - 1
    starts = np.flatnonzero(new_run)
    run_toe, run_new_sv = tt[starts], new_sv[starts]
    run_prev = np.where(run_new_sv, -np.inf, np.r_[-np.inf, run_toe[:-1]])
    run_next = np.where(np.r_[run_new_sv[1:], True], np.inf, np.r_[run_toe[1:], np.inf])
    prev[row], nxt[row] = run_prev[run], run_next[run]
    return prev, nxt, age


def _glonass_clocks(eph: NavData, rows: np.ndarray, tt: np.ndarray):
    g = eph.glonass_records
    dt = tt - g["toe_gps_s"].astype(np.float64)[rows]
    return glonass_clock_s(g["clock_bias_s"].astype(np.float64)[rows],
                           g["rel_freq_bias"].astype(np.float64)[rows], dt)


def _glonass_satellite_states(eph: NavData, rows: np.ndarray, tt: np.ndarray):
    g = eph.glonass_records
    state0 = np.column_stack([g[k][rows] for k in _GLONASS_STATE]).astype(np.float64)
    acc = np.column_stack([g[k][rows] for k in _GLONASS_ACC]).astype(np.float64)
    dt = tt - g["toe_gps_s"].astype(np.float64)[rows]
    state = integrate_glonass(state0, acc, dt)
    clk = glonass_clock_s(g["clock_bias_s"].astype(np.float64)[rows],
                          g["rel_freq_bias"].astype(np.float64)[rows], dt)
    return state[:, :3], state[:, 3:], clk
