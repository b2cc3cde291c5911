"""Synthetic city: extruded rectangular building footprints laid out in blocks between streets.

Coordinates are the *city frame*: a local horizontal frame (m) whose origin is the scene's
reference point on the ground and whose x axis points at ENU azimuth ``rotation_deg``
(measured from east, counter-clockwise, like the ENU x/y angle); z is up from the ground.
Streets run along x and y; block ``(i, j)`` lies between street centre lines ``i, i+1`` (x)
and ``j, j+1`` (y). A uniform grid over the footprints is the spatial index of the ray tracer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class City:
    """Buildings (arrays of shape (B,), m, city frame), the street grid and a uniform cell index.

    ``cell_buildings`` (n_cells, K) lists the buildings overlapping each cell (padded with -1);
    ``cell_max_h`` (n_cells,) is the tallest of them (0 for an empty cell). Cell (ix, iy) has id
    ``iy * grid_nx + ix`` and spans ``grid_x0 + ix*cell_m`` .. ``+cell_m``.
    """

    xmin: np.ndarray
    xmax: np.ndarray
    ymin: np.ndarray
    ymax: np.ndarray
    height: np.ndarray
    street_x_m: np.ndarray      # x of the street centre lines running along y
    street_y_m: np.ndarray      # y of the street centre lines running along x
    street_m: float             # narrowest street width
    rotation_deg: float
    cell_m: float
    grid_x0: float
    grid_y0: float
    grid_nx: int
    grid_ny: int
    cell_buildings: np.ndarray
    cell_max_h: np.ndarray
    closed_edges: frozenset = frozenset()   # street segments built over: {((i,j),(k,l)), ...}

    def edge_open(self, a: tuple, b: tuple) -> bool:
        """Whether the street segment between intersections a=(i, j) and b is drivable."""
        return (tuple(a), tuple(b)) not in self.closed_edges and \
            (tuple(b), tuple(a)) not in self.closed_edges

    @property
    def n_buildings(self) -> int:
        return len(self.height)

    @property
    def max_height_m(self) -> float:
        return float(self.height.max()) if len(self.height) else 0.0

    def enu_to_city(self) -> np.ndarray:
        """(3,3) rotation taking ENU vectors to city-frame vectors."""
        t = np.radians(self.rotation_deg)
        c, s = np.cos(t), np.sin(t)
        return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def index_buildings(xmin, xmax, ymin, ymax, height, cell_m: float, margin_m: float = 1.0):
    """Uniform grid over the footprints: (x0, y0, nx, ny, cell_buildings (C,K), cell_max_h (C,))."""
    xmin, xmax, ymin, ymax, height = (np.asarray(a, dtype=np.float64)
                                      for a in (xmin, xmax, ymin, ymax, height))
    if len(height) == 0:
        return 0.0, 0.0, 1, 1, -np.ones((1, 1), dtype=np.int32), np.zeros(1)
    x0, y0 = xmin.min() - margin_m, ymin.min() - margin_m
    nx = int(np.ceil((xmax.max() + margin_m - x0) / cell_m))
    ny = int(np.ceil((ymax.max() + margin_m - y0) / cell_m))
    ix0 = np.floor((xmin - x0) / cell_m).astype(int)
    ix1 = np.floor((xmax - x0) / cell_m).astype(int)
    iy0 = np.floor((ymin - y0) / cell_m).astype(int)
    iy1 = np.floor((ymax - y0) / cell_m).astype(int)
    cells, owners = [], []
    for b in range(len(height)):            # once per building at build time, not per ray
        gx, gy = np.meshgrid(np.arange(ix0[b], ix1[b] + 1), np.arange(iy0[b], iy1[b] + 1))
        cid = (gy * nx + gx).ravel()
        cells.append(cid)
        owners.append(np.full(cid.shape, b))
    cells, owners = np.concatenate(cells), np.concatenate(owners)
    order = np.lexsort((owners, cells))
    cells, owners = cells[order], owners[order]
    n_cells = nx * ny
    counts = np.bincount(cells, minlength=n_cells)
    k = max(int(counts.max()), 1)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    slot = np.arange(len(cells)) - start[cells]
    table = -np.ones((n_cells, k), dtype=np.int32)
    table[cells, slot] = owners
    max_h = np.zeros(n_cells)
    np.maximum.at(max_h, cells, height[owners])
    return float(x0), float(y0), nx, ny, table, max_h


def build_city(n_blocks_x: int, n_blocks_y: int, block_m: float, street_m: float,
               height_median_m: float, height_sigma: float, height_min_m: float,
               height_max_m: float, lots_max: int = 3, setback_max_m: float = 2.0,
               empty_lot_fraction: float = 0.0, tall_fraction: float = 0.0,
               tall_factor: float = 2.5, rotation_deg: float = 0.0, cell_m: float = 25.0,
               avenue_m: float | None = None, avenue_every: int = 3,
               closed_street_fraction: float = 0.0, seed: int = 0) -> City:
    """Blocks of ``block_m`` x ``block_m`` separated by streets ``street_m`` wide (centre-line
    pitch ``block_m + street_m``), centred on the origin. Each block is cut into 1..lots_max
    by 1..lots_max lots; a lot stays empty with ``empty_lot_fraction``, otherwise holds one
    building set back 0..setback_max_m from the lot edges, of log-normal height (median,
    sigma of log) clipped to [min, max]; ``tall_fraction`` of buildings are ``tall_factor``
    times taller (towers). With ``avenue_m``, every ``avenue_every``-th street (counting
    from the middle one) is an avenue that wide. ``closed_street_fraction`` of the interior
    side-street segments (never avenues) are built over, which makes T-junctions: facades
    across the end of a street."""
    rng = np.random.default_rng([int(seed), 0xC17])

    def lines(n_blocks):
        w = np.full(n_blocks + 1, float(street_m))
        if avenue_m is not None:
            k = np.arange(n_blocks + 1) - n_blocks // 2
            w[k % max(avenue_every, 1) == 0] = float(avenue_m)
        c = np.concatenate([[0.0], np.cumsum(w[:-1] / 2 + block_m + w[1:] / 2)])
        return c - c[-1] / 2.0, w

    sx, wx = lines(n_blocks_x)
    sy, wy = lines(n_blocks_y)
    boxes = []
    for i in range(n_blocks_x):
        for j in range(n_blocks_y):
            bx0, by0 = sx[i] + wx[i] / 2.0, sy[j] + wy[j] / 2.0
            nlx, nly = rng.integers(1, lots_max + 1, size=2)
            cx = np.sort(np.concatenate([[0.0, block_m], rng.uniform(0.2, 0.8, nlx - 1) * block_m]))
            cy = np.sort(np.concatenate([[0.0, block_m], rng.uniform(0.2, 0.8, nly - 1) * block_m]))
            for a in range(nlx):
                for b in range(nly):
                    if rng.random() < empty_lot_fraction:
                        continue
                    sb = rng.uniform(0.0, setback_max_m, 4)
                    x0, x1 = bx0 + cx[a] + sb[0], bx0 + cx[a + 1] - sb[1]
                    y0, y1 = by0 + cy[b] + sb[2], by0 + cy[b + 1] - sb[3]
                    if x1 - x0 < 4.0 or y1 - y0 < 4.0:
                        continue
                    h = height_median_m * np.exp(height_sigma * rng.standard_normal())
                    if rng.random() < tall_fraction:
                        h *= tall_factor
                    boxes.append((x0, x1, y0, y1, float(np.clip(h, height_min_m, height_max_m))))
    closed = set()
    if closed_street_fraction > 0:
        rc = np.random.default_rng([int(seed), 0xC17, 1])
        # segment of street line x = sx[i] between y lines j, j+1 (and the transpose)
        for i in range(1, n_blocks_x):
            for j in range(n_blocks_y):
                if wx[i] == street_m and rc.random() < closed_street_fraction:
                    closed.add(((i, j), (i, j + 1)))
                    h = height_median_m * np.exp(height_sigma * rc.standard_normal())
                    boxes.append((sx[i] - wx[i] / 2, sx[i] + wx[i] / 2, sy[j] + wy[j] / 2,
                                  sy[j + 1] - wy[j + 1] / 2,
                                  float(np.clip(h, height_min_m, height_max_m))))
        for j in range(1, n_blocks_y):
            for i in range(n_blocks_x):
                if wy[j] == street_m and rc.random() < closed_street_fraction:
                    closed.add(((i, j), (i + 1, j)))
                    h = height_median_m * np.exp(height_sigma * rc.standard_normal())
                    boxes.append((sx[i] + wx[i] / 2, sx[i + 1] - wx[i + 1] / 2,
                                  sy[j] - wy[j] / 2, sy[j] + wy[j] / 2,
                                  float(np.clip(h, height_min_m, height_max_m))))
    arr = np.array(boxes, dtype=np.float64).reshape(-1, 5)
    x0g, y0g, nx, ny, table, max_h = index_buildings(arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3],
                                                     arr[:, 4], cell_m)
    return City(xmin=arr[:, 0], xmax=arr[:, 1], ymin=arr[:, 2], ymax=arr[:, 3], height=arr[:, 4],
                street_x_m=sx, street_y_m=sy, street_m=float(street_m),
                rotation_deg=float(rotation_deg), cell_m=float(cell_m), grid_x0=x0g, grid_y0=y0g,
                grid_nx=nx, grid_ny=ny, cell_buildings=table, cell_max_h=max_h,
                closed_edges=frozenset(closed))


def city_from_boxes(boxes, street_x_m=(), street_y_m=(), street_m: float = 0.0,
                    rotation_deg: float = 0.0, cell_m: float = 25.0) -> City:
    """A city from explicit boxes ``(xmin, xmax, ymin, ymax, height)`` (m) — for hand-built
    scenes and tests."""
    arr = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    x0g, y0g, nx, ny, table, max_h = index_buildings(arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3],
                                                     arr[:, 4], cell_m)
    return City(xmin=arr[:, 0], xmax=arr[:, 1], ymin=arr[:, 2], ymax=arr[:, 3], height=arr[:, 4],
                street_x_m=np.asarray(street_x_m, float), street_y_m=np.asarray(street_y_m, float),
                street_m=float(street_m), rotation_deg=float(rotation_deg), cell_m=float(cell_m),
                grid_x0=x0g, grid_y0=y0g, grid_nx=nx, grid_ny=ny, cell_buildings=table,
                cell_max_h=max_h)
