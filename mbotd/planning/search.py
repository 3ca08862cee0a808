"""Grid searches: A* over clearance weights, and the escape search out of the radius band.

Both are 8-connected searches over the cells of one grid, with everything in flat arrays: an
indexed binary heap (decrease-key, so it never holds more than one entry per cell) for the open
set, and per-cell cost, parent and state arrays. The arrays live in a :class:`SearchWorkspace`
that is reused from plan to plan: a generation stamp per cell says whether the cell has been
seen in the current search, so nothing is cleared between searches and no large temporary is
allocated (the page faults of a fresh grid-sized buffer cost more than a typical search).

Moves: the 8 neighbours, orthogonal steps of 1 cell and diagonal steps of sqrt(2) cells; a
diagonal step is allowed only when both cells it passes between are allowed too, so a path never
cuts the corner of a forbidden cell and every cell its segments touch has been checked.

Ordering is deterministic: the open set pops the lowest f = g + h, then the lowest h (the node
nearer the goal), then the lowest cell index. The kernels are in :mod:`mbotd.planning.kernels`.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from mbotd.planning.kernels import SQRT2, astar_kernel, escape_kernel

__all__ = ["SearchWorkspace", "astar_cells", "cost_to_all", "escape_cells", "min_weight",
           "octile"]


class SearchWorkspace:
    """Scratch arrays for searches on grids of up to ``capacity`` cells; not thread-safe.

    Reuse one per planning thread: the searches only touch the cells they visit. The arrays
    are packed into three buffers because each array handed to a kernel costs dispatch time:
    ``fbuf`` rows are (g, heap f, heap h), ``ibuf`` rows (parent, heap slot, heap cell), and
    ``stamp`` holds ``2 * generation`` for cells open in the current search, ``+ 1`` if closed.
    """

    __slots__ = ("capacity", "fbuf", "ibuf", "stamp", "generation")

    def __init__(self, capacity: int) -> None:
        if capacity <= 0:
            raise ValueError(f"capacity must be a positive number of cells, got {capacity}")
        self.capacity = int(capacity)
        self.fbuf = np.empty((3, capacity), dtype=np.float64)
        self.ibuf = np.empty((3, capacity), dtype=np.int32)
        self.stamp = np.zeros(capacity, dtype=np.int64)
        # Touch every page now, so no plan pays the first-touch page faults.
        self.fbuf.fill(0.0)
        self.ibuf.fill(0)
        self.stamp.fill(0)
        self.generation = 0

    def next_generation(self) -> int:
        """A fresh generation number; a search uses it (and the one after it for a second)."""
        self.generation += 2
        return self.generation

    def fits(self, cells: int) -> bool:
        return cells <= self.capacity


def octile(dx: float, dy: float) -> float:
    """Length of the shortest 8-connected move sequence covering (dx, dy) cells."""
    ax, ay = abs(dx), abs(dy)
    return max(ax, ay) + (SQRT2 - 1.0) * min(ax, ay)


def _workspace_for(ws: SearchWorkspace | None, cells: int) -> SearchWorkspace:
    if ws is None or not ws.fits(cells):
        return SearchWorkspace(cells)
    return ws


def min_weight(weights: npt.NDArray[np.float64]) -> float:
    """The smallest finite weight (1.0 when no cell is allowed): the A* heuristic's scale."""
    finite = weights[np.isfinite(weights)]
    return float(finite.min()) if finite.size else 1.0


def astar_cells(
    weights: npt.NDArray[np.float64],
    start: tuple[int, int],
    goal: tuple[int, int],
    workspace: SearchWorkspace | None = None,
    heuristic_scale: float | None = None,
) -> tuple[npt.NDArray[np.int32] | None, float, int]:
    """Cheapest 8-connected cell path from ``start`` to ``goal`` (both ``(x, y)``, in the grid).

    Returns ``(cells, cost, expanded)``: ``cells`` an ``(n, 2)`` array of ``(x, y)`` from start
    to goal, or ``None`` when the goal cannot be reached; ``cost`` in cells (multiply by the
    resolution for metres). The start cell's own weight is not checked. ``heuristic_scale``
    (default: :func:`min_weight`) multiplies the octile heuristic; above the smallest weight it
    would no longer be admissible.
    """
    w = np.ascontiguousarray(weights, dtype=np.float64)
    ws = _workspace_for(workspace, w.size)
    fb, ib = ws.fbuf, ws.ibuf
    hs = min_weight(w) if heuristic_scale is None else float(heuristic_scale)
    found, cost, expanded, xs, ys = astar_kernel(
        w, int(start[0]), int(start[1]), int(goal[0]), int(goal[1]),
        fb[0], ib[0], ws.stamp, ib[1], fb[1], fb[2], ib[2], ws.next_generation(), hs,
    )  # fmt: skip
    if not found:
        return None, math.inf, int(expanded)
    return np.stack((xs, ys), axis=1), float(cost), int(expanded)


def cost_to_all(weights: npt.NDArray[np.float64], start: tuple[int, int],
                workspace: SearchWorkspace | None = None) -> npt.NDArray[np.float64]:
    """Path cost (cells, as :func:`astar_cells` counts it) from ``start`` to every cell; inf
    where no path reaches. The same search and move rules as the planner's A*: a zero heuristic
    and a goal off the grid make it a Dijkstra that runs until every reachable cell is closed.
    """
    w = np.ascontiguousarray(weights, dtype=np.float64)
    ws = _workspace_for(workspace, w.size)
    fb, ib = ws.fbuf, ws.ibuf
    gen = ws.next_generation()
    astar_kernel(w, int(start[0]), int(start[1]), -w.shape[1], -w.shape[0],
                 fb[0], ib[0], ws.stamp, ib[1], fb[1], fb[2], ib[2], gen, 0.0)
    closed = ws.stamp[:w.size] == 2 * gen + 1
    out = np.full(w.size, np.inf)
    out[closed] = fb[0][:w.size][closed]
    return out.reshape(w.shape)


def escape_cells(
    distance: npt.NDArray[np.float64],
    weights: npt.NDArray[np.float64],
    start: tuple[int, int],
    workspace: SearchWorkspace | None = None,
) -> tuple[npt.NDArray[np.int32] | None, float]:
    """Shortest path (in cells) from ``start`` through non-obstacle cells to the nearest cell
    with a finite weight; ``(None, inf)`` when no such cell can be reached."""
    d = np.ascontiguousarray(distance, dtype=np.float64)
    w = np.ascontiguousarray(weights, dtype=np.float64)
    ws = _workspace_for(workspace, w.size)
    fb, ib = ws.fbuf, ws.ibuf
    found, length, xs, ys = escape_kernel(
        d, w, int(start[0]), int(start[1]),
        fb[0], ib[0], ws.stamp, ib[1], fb[1], fb[2], ib[2], ws.next_generation(),
    )  # fmt: skip
    if not found:
        return None, math.inf
    return np.stack((xs, ys), axis=1), float(length)
