"""Plain vectorised NumPy versions of the sensor model, to check and to time the kernels against.

Written from the definitions (floor to a cell, off-grid is far, sum over beams; the Gaussian
plus uniform mixture), not from the kernels' tricks (padded border, clamping, shifted origin).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from mbotd.slam.distance import LikelihoodField
from mbotd.slam.point_field import PointField

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
B = npt.NDArray[np.bool_]


def _endpoint_cells(particles: F64, ex: F64, ey: F64, origin_x: float, origin_y: float,
                    res: float, h: int, w: int) -> tuple[I64, I64, B]:
    """Cell (floored) of every particle x beam endpoint, clipped into the grid, and whether it
    was inside it."""
    th = particles[:, 2:3]
    c, s = np.cos(th), np.sin(th)
    wx = particles[:, 0:1] + c * ex[None, :] - s * ey[None, :]
    wy = particles[:, 1:2] + s * ex[None, :] + c * ey[None, :]
    ix = np.floor((wx - origin_x) / res).astype(np.int64)
    iy = np.floor((wy - origin_y) / res).astype(np.int64)
    inside = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
    return np.clip(iy, 0, h - 1), np.clip(ix, 0, w - 1), inside


def score_particles_numpy(particles: F64, ex: F64, ey: F64, field: LikelihoodField) -> F64:
    """Summed endpoint log-likelihood per particle, all particles x beams at once."""
    logp = field.logp
    iy, ix, inside = _endpoint_cells(particles, ex, ey, field.origin_x, field.origin_y,
                                     field.resolution, *logp.shape)
    vals = np.where(inside, logp[iy, ix], field.far_logp)
    return np.asarray(vals.astype(np.float64).sum(axis=1))


def score_points_numpy(particles: F64, ex: F64, ey: F64, field: PointField) -> F64:
    """The point field's score: each endpoint's raster cell (``sub`` per map cell side), its
    distance code, the code's log-likelihood; far off the grid."""
    codes = field.raster[1:-1, 1:-1]
    iy, ix, inside = _endpoint_cells(particles, ex, ey, field.origin_x, field.origin_y,
                                     field.resolution / field.sub, *codes.shape)
    vals = np.where(inside, field.table[codes[iy, ix]], field.far_logp)
    return np.asarray(vals.sum(axis=1))


def endpoint_loglik_direct(d_m: F64, sigma_hit: float, z_hit: float, z_rand: float,
                           max_range: float, max_field_distance: float) -> F64:
    """The per-beam log-likelihood from its formula, given the obstacle distance in metres."""
    d = np.minimum(np.asarray(d_m, dtype=np.float64), max_field_distance)
    gauss = np.exp(-0.5 * (d / sigma_hit) ** 2) / (np.sqrt(2 * np.pi) * sigma_hit)
    return np.asarray(np.log(z_hit * gauss + z_rand / max_range))
