"""Exact Euclidean distance transform and the likelihood field built on it.

The distance transform is Felzenszwalb and Huttenlocher's separable algorithm ("Distance
Transforms of Sampled Functions", Theory of Computing 8, 2012): squared distances along each
column by two linear sweeps, then, per row, the lower envelope of the parabolas
``(x - q)^2 + g[q]``. It is exact (cell centre to nearest obstacle cell centre) and O(cells).

The likelihood field stores, per cell, the log-likelihood of a beam endpoint falling in it:
``log(z_hit * N(d; 0, sigma_hit) + z_rand / max_range)`` with ``d`` the distance to the nearest
obstacle clamped at ``max_field_distance``. Squared cell distances are integers, so the value is
a table lookup rather than an exp and a log per cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mbotd.maps import OccupancyGrid
from mbotd.slam._nb import kernel
from mbotd.slam.params import SensorModelParams

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
I8 = npt.NDArray[np.int8]

_INF = np.inf


@kernel
def _envelope_1d(f: F64, n: int, out: F64, v: I64, z: F64) -> None:
    """Lower envelope of parabolas ``(q - p)^2 + f[p]`` for finite f[p]; ``out[q]`` its value."""
    k = -1
    for q in range(n):
        fq = f[q]
        if fq == _INF:
            continue
        if k < 0:
            k = 0
            v[0] = q
            z[0] = -_INF
            z[1] = _INF
            continue
        while True:
            p = v[k]
            s = ((fq + q * q) - (f[p] + p * p)) / (2.0 * (q - p))
            if s <= z[k]:
                k -= 1
            else:
                break
        k += 1
        v[k] = q
        z[k] = s
        z[k + 1] = _INF
    if k < 0:
        for q in range(n):
            out[q] = _INF
        return
    k = 0
    for q in range(n):
        while z[k + 1] < q:
            k += 1
        p = v[k]
        out[q] = (q - p) * (q - p) + f[p]


@kernel
def _sq_edt_window(occ_src: I8, thr: int, x0: int, y0: int, x1: int, y1: int,
                   cap: float) -> F64:
    """Squared EDT (cells^2) of ``occ_src > thr`` restricted to the window [x0, x1) x [y0, y1).

    Obstacles outside the window are ignored; ``inf`` where the window holds none. With a finite
    ``cap`` the result is exact wherever it is <= cap and somewhere above cap (possibly inf)
    elsewhere: column distances beyond the cap are dropped, which makes the row envelopes in
    open space nearly empty and the transform several times faster.
    """
    ww = x1 - x0
    wh = y1 - y0
    g = np.empty((wh, ww), dtype=np.float64)
    # Columns: distance to the nearest obstacle in the column, downward then upward sweep,
    # walked row by row (per-column state) so memory is read in order.
    last = np.full(ww, -1, dtype=np.int64)
    for j in range(wh):
        for i in range(ww):
            if occ_src[y0 + j, x0 + i] > thr:
                last[i] = j
                g[j, i] = 0.0
            elif last[i] >= 0 and (j - last[i]) * (j - last[i]) <= cap:
                d = j - last[i]
                g[j, i] = d * d
            else:
                g[j, i] = _INF
    last[:] = -1
    for j in range(wh - 1, -1, -1):
        for i in range(ww):
            if g[j, i] == 0.0:
                last[i] = j
            elif last[i] >= 0:
                d = last[i] - j
                dd = d * d
                if dd <= cap and dd < g[j, i]:
                    g[j, i] = dd
    # Rows: lower envelope of the parabolas through the column results.
    out = np.empty((wh, ww), dtype=np.float64)
    v = np.empty(ww, dtype=np.int64)
    z = np.empty(ww + 1, dtype=np.float64)
    for j in range(wh):
        _envelope_1d(g[j], ww, out[j], v, z)
    return out


@kernel
def _field_window(log_odds: I8, thr: int, x0: int, y0: int, x1: int, y1: int, table: F64,
                  padded: F32, ox0: int, oy0: int, ox1: int, oy1: int) -> None:
    """Write the field over the output window [ox0, ox1) x [oy0, oy1), from the obstacles of
    the source window [x0, x1) x [y0, y1), into ``padded`` (the grid plus a 1-cell border)."""
    kmax = table.shape[0] - 1
    d2 = _sq_edt_window(log_odds, thr, x0, y0, x1, y1, float(kmax))
    for j in range(oy0 - y0, oy1 - y0):
        for i in range(ox0 - x0, ox1 - x0):
            d = d2[j, i]
            k = kmax if d >= kmax else int(d)
            padded[y0 + j + 1, x0 + i + 1] = table[k]


def squared_distance_cells(occupied: npt.NDArray[np.bool_]) -> F64:
    """Exact squared Euclidean distance (in cells^2) from each cell to the nearest True cell.

    ``inf`` everywhere if there is no True cell.
    """
    occ = np.ascontiguousarray(occupied, dtype=np.int8)
    h, w = occ.shape
    if h == 0 or w == 0:
        return np.zeros((h, w), dtype=np.float64)
    return np.asarray(_sq_edt_window(occ, 0, 0, 0, w, h, _INF))


def distance_field(grid: OccupancyGrid, obstacle_threshold: int = 0) -> F32:
    """Distance (m) from each cell centre to the nearest cell with log-odds > threshold."""
    d2 = squared_distance_cells(grid.log_odds > obstacle_threshold)
    return (np.sqrt(d2) * grid.resolution).astype(np.float32)


def likelihood_table(params: SensorModelParams, resolution: float) -> F64:
    """Log-likelihood of an endpoint at squared cell distance k, for k = 0..kmax.

    kmax is the first squared distance at or beyond ``max_field_distance``; larger distances
    use the last entry.
    """
    kmax = int(math.ceil((params.max_field_distance / resolution) ** 2))
    d = np.sqrt(np.arange(kmax + 1, dtype=np.float64)) * resolution
    sig = params.sigma_hit
    gauss = np.exp(-0.5 * (d / sig) ** 2) / (math.sqrt(2.0 * math.pi) * sig)
    p = params.z_hit * gauss + params.z_rand / params.max_range
    with np.errstate(divide="ignore"):
        table = np.log(p)
    # A zero-probability cell (z_rand = 0, far away) must still compare: use a finite floor.
    return np.maximum(table, -1e6)


@dataclass(slots=True, eq=False)
class LikelihoodField:
    """Per-cell endpoint log-likelihood over a grid's geometry (mutable: refreshed in place).

    Stored with a one-cell border of ``far_logp`` around the grid (``padded``), so the sensor
    kernel can clamp any endpoint into the array instead of branching on the grid bounds.
    """

    padded: F32
    origin_x: float
    origin_y: float
    resolution: float
    far_logp: float
    """Value for endpoints off the grid (as far from any obstacle as the field clamps)."""
    margin_cells: int
    """Clamp distance in cells: an obstacle affects the field only this close."""
    table: F64

    @classmethod
    def empty(cls, grid: OccupancyGrid, params: SensorModelParams) -> LikelihoodField:
        """A field with no obstacles (every cell at ``far_logp``)."""
        table = likelihood_table(params, grid.resolution)
        # Stored as float32: the value the kernel will read, so far_logp matches the border.
        far = float(np.float32(table[-1]))
        h, w = grid.log_odds.shape
        padded = np.full((h + 2, w + 2), far, dtype=np.float32)
        margin = int(math.ceil(params.max_field_distance / grid.resolution)) + 1
        return cls(padded, float(grid.origin_x), float(grid.origin_y), float(grid.resolution),
                   far, margin, table)

    @property
    def logp(self) -> F32:
        """The field over the grid's cells (a view into ``padded``)."""
        return self.padded[1:-1, 1:-1]

    def score(self, particles: F64, ex: F64, ey: F64, out: F64 | None = None) -> F64:
        """Summed endpoint log-likelihood per particle (the cell model's kernel)."""
        from mbotd.slam.sensor_model import score_particles

        return score_particles(particles, ex, ey, self, out)

    def refresh(self, grid: OccupancyGrid, threshold: int,
                window: tuple[int, int, int, int] | None = None,
                changed: tuple[int, int, int, int] | None = None) -> None:
        """Recompute the field from ``grid``: over ``window`` (inclusive bounds of every cell
        that may be an obstacle; ``None`` = the whole grid), or around ``changed`` (inclusive
        bounds of every cell changed since the last refresh); see
        :func:`~mbotd.slam.point_field.refresh_bounds`.

        Exact, not approximate: cells farther than the clamp distance from every obstacle, or
        from every change, keep the value they hold.
        """
        from mbotd.slam.point_field import refresh_bounds

        h, w = grid.log_odds.shape
        bounds = refresh_bounds(w, h, self.margin_cells, window, changed)
        if bounds is None:
            return
        (x0, y0, x1, y1), (ox0, oy0, ox1, oy1) = bounds
        _field_window(grid.log_odds, int(threshold), x0, y0, x1, y1, self.table, self.padded,
                      ox0, oy0, ox1, oy1)


def likelihood_field(grid: OccupancyGrid, params: SensorModelParams) -> LikelihoodField:
    """The likelihood field of a whole grid."""
    field = LikelihoodField.empty(grid, params)
    field.refresh(grid, params.obstacle_threshold)
    return field
