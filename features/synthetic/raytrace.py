"""Vectorised ray tests against a synthetic city: LOS / NLOS (specular facade reflection) /
blocked, plus knife-edge diffraction near roof edges.

Rays start at points in the city frame (m) and go along unit directions (satellites at
infinity). A 2-D grid walk (Amanatides-Woo) over the city's uniform cell index steps all rays
at once: one numpy pass per grid step, over the active rays and the buildings of their cell.
Rays always rise (elevation > 0), so a ray meets a box iff it enters the footprint below the
roof; a ray is done once it is higher than the tallest building or leaves the grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .city import City

L1_WAVELENGTH_M = 0.1903


@dataclass(frozen=True)
class TraceResult:
    """Per ray: ``blocked`` (a wall is met below its roof); ``hit_s_m`` horizontal distance
    to the first wall met (inf if none); ``hit_building`` (-1 if none); ``hit_face`` 0 for a
    wall of constant x, 1 for constant y (-1 if none); ``edge_v`` the largest knife-edge
    Fresnel-Kirchhoff parameter over the roof edges the ray passes (-inf if none: >0 means
    the edge is above the ray)."""

    blocked: np.ndarray
    hit_s_m: np.ndarray
    hit_building: np.ndarray
    hit_face: np.ndarray
    edge_v: np.ndarray


def _horizontal(dirs):
    d = np.asarray(dirs, dtype=np.float64)
    ch = np.hypot(d[:, 0], d[:, 1])
    safe = np.maximum(ch, 1e-12)
    hx = np.where(ch > 1e-12, d[:, 0] / safe, 1.0)
    hy = np.where(ch > 1e-12, d[:, 1] / safe, 0.0)
    tan_el = d[:, 2] / safe
    return hx, hy, tan_el, ch


def trace(city: City, origins, dirs, s_max=np.inf, stop_at_first_hit: bool = False,
          wavelength_m: float = L1_WAVELENGTH_M) -> TraceResult:
    """Trace rays from ``origins`` (N,3) along unit ``dirs`` (N,3) (z component > 0) for at most
    ``s_max`` m of horizontal distance (scalar or (N,)). With ``stop_at_first_hit`` a ray stops
    at its first wall (``edge_v`` then covers the edges before it only)."""
    o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    n = len(o)
    hx, hy, tan_el, cos_el = _horizontal(dirs)
    blocked = np.zeros(n, dtype=bool)
    hit_s = np.full(n, np.inf)
    hit_b = np.full(n, -1, dtype=np.int64)
    hit_f = np.full(n, -1, dtype=np.int8)
    edge_v = np.full(n, -np.inf)
    if n == 0 or city.n_buildings == 0:
        return TraceResult(blocked, hit_s, hit_b, hit_f, edge_v)

    cell = city.cell_m
    gx0, gy0 = city.grid_x0, city.grid_y0
    gx1, gy1 = gx0 + city.grid_nx * cell, gy0 + city.grid_ny * cell
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_x = 1.0 / np.where(np.abs(hx) > 1e-12, hx, np.copysign(1e-12, hx))
        inv_y = 1.0 / np.where(np.abs(hy) > 1e-12, hy, np.copysign(1e-12, hy))
        # horizontal distance after which the ray is above every roof
        s_top = np.where(tan_el > 0, (city.max_height_m - o[:, 2]) / tan_el, np.inf)
    # entry into / exit from the grid rectangle
    tx1, tx2 = (gx0 - o[:, 0]) * inv_x, (gx1 - o[:, 0]) * inv_x
    ty1, ty2 = (gy0 - o[:, 1]) * inv_y, (gy1 - o[:, 1]) * inv_y
    s_enter = np.maximum(np.maximum(np.minimum(tx1, tx2), np.minimum(ty1, ty2)), 0.0)
    s_leave = np.minimum(np.maximum(tx1, tx2), np.maximum(ty1, ty2))
    s_end = np.minimum(np.minimum(s_leave, s_top), np.broadcast_to(s_max, (n,)))

    act = np.nonzero(s_enter < s_end)[0]
    s_cur = s_enter[act] + 1e-9
    px = o[act, 0] + s_cur * hx[act]
    py = o[act, 1] + s_cur * hy[act]
    ix = np.clip(np.floor((px - gx0) / cell).astype(np.int64), 0, city.grid_nx - 1)
    iy = np.clip(np.floor((py - gy0) / cell).astype(np.int64), 0, city.grid_ny - 1)
    step_x = np.where(hx[act] > 0, 1, -1)
    step_y = np.where(hy[act] > 0, 1, -1)
    ox, oy = o[act, 0], o[act, 1]
    nxt_x = (gx0 + (ix + (step_x > 0)) * cell - ox) * inv_x[act]
    nxt_y = (gy0 + (iy + (step_y > 0)) * cell - oy) * inv_y[act]
    dlt_x = cell * np.abs(inv_x[act])
    dlt_y = cell * np.abs(inv_y[act])
    table, cmax = city.cell_buildings, city.cell_max_h
    bx0, bx1, by0, by1, bh = city.xmin, city.xmax, city.ymin, city.ymax, city.height

    while len(act):
        r = act
        cid = iy * city.grid_nx + ix
        s_exit = np.minimum(nxt_x, nxt_y)
        z_cur = o[r, 2] + s_cur * tan_el[r]
        test = cmax[cid] > z_cur                    # some roof in this cell above the ray
        if test.any():
            tr = r[test]
            cand = table[cid[test]]                 # (A, K)
            valid = cand >= 0
            cb = np.where(valid, cand, 0)
            ivx, ivy = inv_x[tr][:, None], inv_y[tr][:, None]
            ax1 = (bx0[cb] - o[tr, 0][:, None]) * ivx
            ax2 = (bx1[cb] - o[tr, 0][:, None]) * ivx
            ay1 = (by0[cb] - o[tr, 1][:, None]) * ivy
            ay2 = (by1[cb] - o[tr, 1][:, None]) * ivy
            inx, iny = np.minimum(ax1, ax2), np.minimum(ay1, ay2)
            s_in = np.maximum(inx, iny)
            s_out = np.minimum(np.maximum(ax1, ax2), np.maximum(ay1, ay2))
            crossed = valid & (s_in < s_out) & (s_out > 0) & (s_in < s_end[tr][:, None])
            s_e = np.maximum(s_in, 0.0)
            depth = bh[cb] - (o[tr, 2][:, None] + s_e * tan_el[tr][:, None])
            dist = np.maximum(s_e / cos_el[tr][:, None].clip(1e-9), 0.5)
            v = np.where(crossed, depth * np.sqrt(2.0 / (wavelength_m * dist)), -np.inf)
            edge_v[tr] = np.maximum(edge_v[tr], v.max(axis=1))
            hit = crossed & (depth > 0)
            s_hit = np.where(hit, s_e, np.inf)
            k = np.argmin(s_hit, axis=1)
            rows = np.arange(len(tr))
            best = s_hit[rows, k]
            better = best < hit_s[tr]
            if better.any():
                w = tr[better]
                kb = k[better]
                hit_s[w] = best[better]
                hit_b[w] = cand[better, kb]
                hit_f[w] = np.where(inx[better, kb] >= iny[better, kb], 0, 1)
                blocked[w] = True
        # advance one cell
        go_x = nxt_x < nxt_y
        s_cur = s_exit
        ix = ix + np.where(go_x, step_x, 0)
        iy = iy + np.where(go_x, 0, step_y)
        nxt_x = np.where(go_x, nxt_x + dlt_x, nxt_x)
        nxt_y = np.where(go_x, nxt_y, nxt_y + dlt_y)
        keep = ((s_cur < s_end[r]) & (ix >= 0) & (ix < city.grid_nx) & (iy >= 0)
                & (iy < city.grid_ny))
        if stop_at_first_hit:
            keep &= hit_s[r] > s_cur
        act, s_cur, ix, iy = r[keep], s_cur[keep], ix[keep], iy[keep]
        nxt_x, nxt_y, dlt_x, dlt_y = nxt_x[keep], nxt_y[keep], dlt_x[keep], dlt_y[keep]
        step_x, step_y = step_x[keep], step_y[keep]
    return TraceResult(blocked, hit_s, hit_b, hit_f, edge_v)


@dataclass(frozen=True)
class Reflection:
    """Best single specular facade reflection per ray: ``valid``; ``extra_m`` the extra path
    over the direct one (m; inf if none); ``arrival_dir`` (N,3) the unit direction the
    reflected signal arrives from (the mirrored satellite direction); ``building``."""

    valid: np.ndarray
    extra_m: np.ndarray
    arrival_dir: np.ndarray
    building: np.ndarray


def reflect(city: City, origins, dirs, max_reflect_s_m: float = np.inf) -> Reflection:
    """Image-method reflection off vertical facades for satellites at infinity.

    For walls of constant x (y) the signal that reaches the receiver after one specular bounce
    arrives from the satellite direction with its x (y) component negated. The bounce point
    is the first wall met along that mirrored direction (it must be a wall of the right
    orientation, below the roof), and the leg from it to the satellite must be clear. The
    extra path is 2 d (u . n), d the receiver's distance to the wall plane and n its normal.
    """
    o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    u = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    n = len(o)
    best = np.full(n, np.inf)
    arr_dir = u.copy()
    bld = np.full(n, -1, dtype=np.int64)
    hx, hy, tan_el, cos_el = _horizontal(u)
    for axis in (0, 1):
        m = u.copy()
        m[:, axis] = -m[:, axis]
        # a wall can only be met when the mirrored direction moves along the axis
        cand = np.nonzero(np.abs(u[:, axis]) > 1e-9)[0]
        if not len(cand):
            continue
        first = trace(city, o[cand], m[cand], s_max=max_reflect_s_m, stop_at_first_hit=True)
        ok = first.blocked & (first.hit_face == axis)
        idx = cand[ok]
        if not len(idx):
            continue
        s = first.hit_s_m[ok]
        hmx, hmy = (hx[idx], hy[idx])
        hmx = -hmx if axis == 0 else hmx
        hmy = -hmy if axis == 1 else hmy
        q = np.stack([o[idx, 0] + s * hmx, o[idx, 1] + s * hmy, o[idx, 2] + s * tan_el[idx]],
                     axis=1)
        # step back off the wall, towards the receiver side, before tracing to the satellite
        q[:, axis] += np.sign(u[idx, axis]) * 1e-6
        leg = trace(city, q, u[idx], stop_at_first_hit=True)
        clear = ~leg.blocked
        idx, s = idx[clear], s[clear]
        d_plane = s * np.abs(u[idx, axis]) / cos_el[idx]
        extra = 2.0 * d_plane * np.abs(u[idx, axis])
        better = extra < best[idx]
        w = idx[better]
        best[w] = extra[better]
        arr_dir[w] = m[w]
        bld[w] = first.hit_building[cand[ok][clear][better]]
    return Reflection(np.isfinite(best), best, arr_dir, bld)


def knife_edge_loss_db(v) -> np.ndarray:
    """ITU-R P.526 single knife-edge diffraction loss (dB, >= 0) for Fresnel parameter v."""
    v = np.asarray(v, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        loss = 6.9 + 20.0 * np.log10(np.sqrt((v - 0.1) ** 2 + 1.0) + v - 0.1)
    return np.where(v > -0.78, loss, 0.0)
