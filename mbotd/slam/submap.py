"""Submaps: small occupancy grids of a run of consecutive scans, the units graph SLAM moves.

A submap has its own frame ``S``: in the local (front-end) frame it sits at its first node's
position, axis-aligned (``frame``). Its grid is a log-odds :class:`OccupancyGrid` in ``S``,
built by the same :class:`~mbotd.slam.mapping.Mapper` (Bresenham rays, hit/miss steps, hit
centroids) as the particle filter's map, and spanning ``mapping.max_range +
graph.submap_radius_m`` on every side of the start. Its *match field* (stored in a
:class:`~mbotd.slam.distance.LikelihoodField`) holds ``exp(-d^2 / 2 sigma^2)``, ``d`` the
distance from the cell centre to the nearest wall piece through the hit centroids
(:func:`~mbotd.slam.point_field.match_field_window`, on the exact nearest-obstacle transform
the point field uses), refreshed around the cells whose occupancy changed.

Finishing a submap (it has seen its share of scans) crops the grid to the cells it knows,
recomputes the field over the crop, builds the branch-and-bound pyramid for loop closure and
drops the mapper's per-cell bookkeeping: a finished submap costs ``cells * (1 + 4 + levels)``
bytes and never changes again, so a backend thread may read it while the front end runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mbotd.geometry import Pose2
from mbotd.maps import OccupancyGrid
from mbotd.slam.bnb_kernels import build_pyramid
from mbotd.slam.distance import LikelihoodField
from mbotd.slam.mapping import Mapper
from mbotd.slam.params import MappingParams
from mbotd.slam.point_field import SEG, match_field_window, refresh_bounds
from mbotd.slam.scan import ScanGeometry
from mbotd.slam.submap_kernels import occupancy_changes

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]

MATCH_FIELD_SIGMAS = 3.0
"""The match field is cut to 0 beyond this many sigmas."""


def densify(geom: ScanGeometry, min_range: float, max_range: float, max_gap: float,
            step: float) -> ScanGeometry:
    """``geom`` plus virtual beams between neighbouring returns whose endpoints lie less
    than ``max_gap`` apart, one every ``step`` along the segment joining them.

    A wall seen at a glancing angle is hit every 10-20 cm at a few metres (beams 1 degree
    apart), so the submap holds a dotted wall, and a later scan's endpoints, which land
    between the dots, are pulled onto them: towards the viewpoint the submap was built from.
    Surfaces are continuous between returns that close, so the segment is mapped as well;
    a depth jump (an object's edge) is wider than ``max_gap`` and stays open.
    """
    r = geom.r
    ok = np.isfinite(r) & (r >= min_range) & (r <= max_range) & (r > 0)
    ex = geom.ox + r * geom.dx
    ey = geom.oy + r * geom.dy
    i = np.flatnonzero(ok[:-1] & ok[1:])
    if i.size == 0 or max_gap <= 0:
        return geom
    j = i + 1
    gap = np.hypot(ex[j] - ex[i], ey[j] - ey[i])
    sel = (gap > step) & (gap <= max_gap)
    i, j, gap = i[sel], j[sel], gap[sel]
    if i.size == 0:
        return geom
    k = np.ceil(gap / step).astype(np.int64) - 1
    rep = np.repeat(np.arange(i.size), k)
    frac = (np.concatenate([np.arange(1, n + 1) for n in k]) / np.repeat(k + 1, k))
    a, b = i[rep], j[rep]
    vx = ex[a] + frac * (ex[b] - ex[a])
    vy = ey[a] + frac * (ey[b] - ey[a])
    ox = geom.ox[a] + frac * (geom.ox[b] - geom.ox[a])
    oy = geom.oy[a] + frac * (geom.oy[b] - geom.oy[a])
    rr = np.hypot(vx - ox, vy - oy)
    dx = (vx - ox) / rr
    dy = (vy - oy) / rr
    return ScanGeometry(np.concatenate([geom.ox, ox]), np.concatenate([geom.oy, oy]),
                        np.concatenate([geom.dx, dx]), np.concatenate([geom.dy, dy]),
                        np.concatenate([r, rr]))


def match_table(sigma: float, resolution: float) -> F64:
    """``exp(-k res^2 / 2 sigma^2)`` for squared cell distances k = 0..kmax, 0 at kmax."""
    kmax = int(math.ceil((MATCH_FIELD_SIGMAS * sigma / resolution) ** 2))
    k = np.arange(kmax + 1, dtype=np.float64)
    t = np.exp(-0.5 * k * resolution * resolution / (sigma * sigma))
    t[-1] = 0.0
    return t


def match_field(grid: OccupancyGrid, sigma: float) -> LikelihoodField:
    """An empty (all 0) match field over ``grid``'s geometry."""
    table = match_table(sigma, grid.resolution)
    h, w = grid.log_odds.shape
    padded = np.zeros((h + 2, w + 2), dtype=np.float32)
    margin = int(math.ceil(MATCH_FIELD_SIGMAS * sigma / grid.resolution)) + 2
    return LikelihoodField(padded, float(grid.origin_x), float(grid.origin_y),
                           float(grid.resolution), 0.0, margin, table)


@dataclass(slots=True, eq=False)
class Buffers:
    """The full-size per-cell arrays of an active submap, handed on when it is finished."""

    grid: npt.NDArray[np.int8]
    mapper: Mapper
    occupied: npt.NDArray[np.bool_]
    segs: npt.NDArray[np.float32]
    padded: npt.NDArray[np.float32]

    def reset(self) -> None:
        """Back to a new submap's state (done by the backend job, off the front end)."""
        self.grid.fill(0)
        self.mapper.reset()
        self.occupied.fill(False)
        self.padded.fill(0.0)


class Submap:
    """One submap (see the module docstring). Mutable until :meth:`finish`, frozen after."""

    def __init__(self, index: int, anchor: int, frame: Pose2, half_m: float, resolution: float,
                 mapping: MappingParams, sigma: float, threshold: int,
                 pieces: bool = False, buffers: Buffers | None = None,
                 published: bool = False) -> None:
        """``buffers``: the reset per-cell arrays of a finished submap of the same size
        (:meth:`take_buffers`), used instead of allocating tens of MB within one scan.
        ``published``: also keep the published map of the same scans (hits
        ``mapping.hit_depth`` behind each face, as the particle filter's ``Mapper(...,
        published=True)``; only when ``hit_depth`` > 0), which :attr:`map_grid` then is."""
        self.index = index
        self.pieces = pieces
        """Match field from wall pieces through the hit centroids, else from occupied cell
        centres (the exact distance transform of :mod:`mbotd.slam.distance`)."""
        self.anchor = anchor
        """The node whose local pose the submap frame was taken from (its first node)."""
        self.frame = frame
        """The submap frame in the local frame: the first node's position, heading 0."""
        n = int(math.ceil(half_m / resolution))
        spare = buffers if buffers is not None and buffers.grid.shape == (2 * n, 2 * n) \
            else None
        lo = spare.grid if spare is not None else np.zeros((2 * n, 2 * n), dtype=np.int8)
        self.grid = OccupancyGrid(lo, -n * resolution, -n * resolution, resolution)
        self.half_m = n * resolution
        self.threshold = int(threshold)
        self.sigma = float(sigma)
        self.mapper: Mapper | None = Mapper(self.grid, mapping, self.threshold,
                                            reuse=spare.mapper if spare else None,
                                            published=published)
        self._published: OccupancyGrid | None = self.mapper.published
        self._occupied = spare.occupied if spare is not None else np.zeros(
            self.grid.log_odds.shape, dtype=np.bool_)
        # only ever read where _cell_segments wrote it first
        self._segs = spare.segs if spare is not None else np.empty(
            (*self.grid.log_odds.shape, SEG), dtype=np.float32)
        """Scratch: each occupied cell's wall piece (while active)."""
        self.field = match_field(self.grid, sigma)
        if spare is not None:
            self.field.padded = spare.padded
        self._spare: Buffers | None = None
        self.has_obstacles = False
        self._dirty = np.array([1 << 40, 1 << 40, -1, -1], dtype=np.int64)
        self.nodes: list[int] = []
        self.finished = False
        self.retired = False
        self.pyramid: U8 | None = None
        self.pyramid_pad = 0

    @property
    def map_grid(self) -> OccupancyGrid:
        """The grid to place into the global map: the published one when kept, else
        :attr:`grid` (the one matched against)."""
        return self._published if self._published is not None else self.grid

    def contains(self, q: Pose2, margin_m: float) -> bool:
        """Whether a pose in the submap frame lies ``margin_m`` inside the grid's extent."""
        lim = self.half_m - margin_m
        return abs(q.x) <= lim and abs(q.y) <= lim

    def insert(self, node: int, geom: ScanGeometry, pose_in_submap: Pose2) -> None:
        """Map one scan at its pose in the submap frame; mark where occupancy changed."""
        assert self.mapper is not None, "a finished submap is read-only"
        self.mapper.update(geom, pose_in_submap)
        self.nodes.append(node)
        lb = self.mapper.last_bbox
        if lb[2] >= lb[0]:
            occupancy_changes(self.grid.log_odds, self._occupied, self.threshold,
                              int(lb[0]), int(lb[1]), int(lb[2]), int(lb[3]), self._dirty)

    def refresh_field(self) -> None:
        """Bring the match field up to date around the cells whose occupancy changed."""
        d = self._dirty
        if d[2] < d[0]:
            return
        changed = (int(d[0]), int(d[1]), int(d[2]), int(d[3]))
        d[:] = (1 << 40, 1 << 40, -1, -1)
        self._compute_field(changed)
        self.has_obstacles = self.has_obstacles or bool(np.any(
            self._occupied[changed[1]:changed[3] + 1, changed[0]:changed[2] + 1]))

    def _compute_field(self, changed: tuple[int, int, int, int]) -> None:
        """Refresh the field around ``changed`` (inclusive cell bounds), exactly."""
        assert self.mapper is not None
        g = self.grid
        f = self.field
        if not self.pieces:
            f.refresh(g, self.threshold, None, changed=changed)
            return
        bounds = refresh_bounds(g.width, g.height, f.margin_cells, None, changed)
        if bounds is None:
            return
        (x0, y0, x1, y1), (ox0, oy0, ox1, oy1) = bounds
        mx, my, cnt = self.mapper.centroids()
        res = g.resolution
        match_field_window(g.log_odds, self.threshold, x0, y0, x1, y1, mx, my, cnt,
                           self.sigma / res, MATCH_FIELD_SIGMAS * self.sigma / res,
                           self._segs, f.padded, ox0, oy0, ox1, oy1)

    def retire(self) -> None:
        """No more scans: bring the field up to date; :meth:`finish` may follow later, on
        another thread (nothing else writes the submap from now on)."""
        self.refresh_field()
        self.retired = True

    def finish(self, pyramid_depth: int) -> None:
        """Crop to the known cells (the field with them), build the loop-closure pyramid."""
        self.refresh_field()
        g = self.grid
        known = np.flatnonzero(np.any(g.log_odds != 0, axis=0))
        rows = np.flatnonzero(np.any(g.log_odds != 0, axis=1))
        full = Buffers(g.log_odds, self.mapper, self._occupied, self._segs, self.field.padded) \
            if self.mapper is not None else None
        if known.size and rows.size:
            m = self.field.margin_cells
            x0 = max(int(known[0]) - m, 0)
            x1 = min(int(known[-1]) + m + 1, g.width)
            y0 = max(int(rows[0]) - m, 0)
            y1 = min(int(rows[-1]) + m + 1, g.height)
            lo = np.ascontiguousarray(g.log_odds[y0:y1, x0:x1])
            self.grid = OccupancyGrid(lo, g.origin_x + x0 * g.resolution,
                                      g.origin_y + y0 * g.resolution, g.resolution)
            if self._published is not None:
                # its hits lie a little behind the faces: a cell beyond the known ones at most
                pg = self._published.log_odds
                self._published = OccupancyGrid(np.ascontiguousarray(pg[y0:y1, x0:x1]),
                                                self.grid.origin_x, self.grid.origin_y,
                                                g.resolution)
            old = self.field
            self.field = match_field(self.grid, self.sigma)
            self.field.padded[1:-1, 1:-1] = old.padded[y0 + 1:y1 + 1, x0 + 1:x1 + 1]
        self.mapper = None
        self._occupied = np.zeros((0, 0), dtype=np.bool_)
        self._segs = np.zeros((0, 0, SEG), dtype=np.float32)
        if full is not None and not np.shares_memory(full.grid, self.grid.log_odds) \
                and not np.shares_memory(full.padded, self.field.padded):
            full.reset()
            self._spare = full
        self.has_obstacles = bool(np.any(self.grid.log_odds > self.threshold))
        pad = 1 << pyramid_depth
        self.pyramid = build_pyramid(self.field.logp, pyramid_depth, pad)
        self.pyramid_pad = pad
        # The float field is 4 bytes a cell and the pyramid's level 0 holds the same values
        # in one: a finished submap keeps only the bytes (refine_field rebuilds the floats
        # for the few searches that refine a candidate).
        self.field.padded = np.zeros((0, 0), dtype=np.float32)
        self.finished = True

    def refine_field(self) -> LikelihoodField:
        """The match field to refine a match in: the live field, or for a finished submap
        one rebuilt from the pyramid's level 0 (the field quantised to 1/255)."""
        if self.pyramid is None or self.field.padded.size:
            return self.field
        h, w = self.grid.log_odds.shape
        pad = self.pyramid_pad
        padded = np.zeros((h + 2, w + 2), dtype=np.float32)
        padded[1:-1, 1:-1] = self.pyramid[0, pad:pad + h, pad:pad + w]
        padded *= np.float32(1.0 / 255.0)
        f = self.field
        return LikelihoodField(padded, f.origin_x, f.origin_y, f.resolution, f.far_logp,
                               f.margin_cells, f.table)

    def fresh_buffers(self) -> Buffers:
        """This new, never-used submap's arrays as spare buffers (to allocate ahead)."""
        assert self.mapper is not None and not self.nodes
        return Buffers(self.grid.log_odds, self.mapper, self._occupied, self._segs,
                       self.field.padded)

    def take_buffers(self) -> Buffers | None:
        """The full-size arrays this submap no longer needs (reset), once."""
        b = self._spare
        self._spare = None
        return b

    def nbytes(self) -> int:
        """Memory held by the grid, the field, the pyramid and (while active) the mapper."""
        n = (self.grid.log_odds.nbytes + self.field.padded.nbytes + self._occupied.nbytes
             + self._segs.nbytes)
        if self._published is not None:
            n += self._published.log_odds.nbytes
        if self.pyramid is not None:
            n += self.pyramid.nbytes
        if self.mapper is not None:
            mp = self.mapper
            n += (mp._stamp_hit.nbytes + mp._stamp_miss.nbytes + mp.mean_x.nbytes
                  + mp.mean_y.nbytes + mp.count.nbytes)
        return int(n)
