"""Generates the shipped simulator worlds: ``python -m mbotd.sim.worldgen [--out DIR]``.

Every world is drawn at 2.5 cm per cell with walls 5 cm (two cells) thick, so a 5 cm SLAM grid
always has a full cell of wall to mark, and the lidar (which visits every cell a ray crosses)
never sees through. Maze corridors are 0.5 m wide between walls (Botlab arenas use 0.45-0.6
m; the MBot is about 0.2 m across) on a 0.55 m pitch. The world frame puts the centre of maze
cell (0, 0) at the origin, so events 1 to 3 start at (0, 0, 0) facing +x (an open corridor).

Mazes are perfect mazes from a seeded depth-first backtracker, with walls then removed at
random to make loops (junctions); the generator checks each maze's junction and dead-end
counts. Output is deterministic: rerunning rewrites identical files.
"""

from __future__ import annotations

import argparse
import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mbotd.files import atomic_write_bytes
from mbotd.io import save_map
from mbotd.maps import LOG_ODDS_FREE, LOG_ODDS_OCCUPIED, OccupancyGrid
from mbotd.sim.world import WORLDS_DIR

RES = 0.025
WALL = 2  # cells (5 cm)
PITCH = 22  # cells (0.55 m): 0.5 m corridor + one wall
MARGIN = 24  # cells (0.6 m) of open floor outside a maze's outer wall


@dataclass
class Maze:
    """Walls of a cols x rows maze: ``east[j, i]`` between (i, j) and (i+1, j), ``north[j, i]``
    between (i, j) and (i, j+1); the outer boundary is walled except at ``openings``."""

    cols: int
    rows: int
    east: np.ndarray
    north: np.ndarray
    openings: set[tuple[int, int, str]]

    def neighbours(self, i: int, j: int) -> list[tuple[int, int]]:
        out = []
        if i + 1 < self.cols and not self.east[j, i]:
            out.append((i + 1, j))
        if i > 0 and not self.east[j, i - 1]:
            out.append((i - 1, j))
        if j + 1 < self.rows and not self.north[j, i]:
            out.append((i, j + 1))
        if j > 0 and not self.north[j - 1, i]:
            out.append((i, j - 1))
        return out

    def degree_counts(self) -> tuple[int, int]:
        """(junctions: cells with 3+ open sides, dead ends: cells with one)."""
        junctions = dead_ends = 0
        for j in range(self.rows):
            for i in range(self.cols):
                d = len(self.neighbours(i, j))
                junctions += d >= 3
                dead_ends += d == 1
        return junctions, dead_ends

    def bfs(self, start: tuple[int, int]) -> dict[tuple[int, int], tuple[int, int] | None]:
        """Parent of each reachable cell on a shortest path from ``start``."""
        parent: dict[tuple[int, int], tuple[int, int] | None] = {start: None}
        q = deque([start])
        while q:
            c = q.popleft()
            for nb in self.neighbours(*c):
                if nb not in parent:
                    parent[nb] = c
                    q.append(nb)
        return parent

    def path(self, a: tuple[int, int], b: tuple[int, int]) -> list[tuple[int, int]]:
        parent = self.bfs(a)
        out = [b]
        while out[-1] != a:
            p = parent[out[-1]]
            assert p is not None
            out.append(p)
        return out[::-1]


def backtracker(cols: int, rows: int, rng: np.random.Generator, loops: int = 0) -> Maze:
    """A perfect maze (depth-first backtracker from cell (0, 0)), then ``loops`` walls removed."""
    east = np.ones((rows, cols - 1), dtype=bool) if cols > 1 else np.zeros((rows, 0), bool)
    north = np.ones((rows - 1, cols), dtype=bool) if rows > 1 else np.zeros((0, cols), bool)
    seen = np.zeros((rows, cols), dtype=bool)
    stack = [(0, 0)]
    seen[0, 0] = True
    while stack:
        i, j = stack[-1]
        options = [(i + di, j + dj) for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))
                   if 0 <= i + di < cols and 0 <= j + dj < rows and not seen[j + dj, i + di]]
        if not options:
            stack.pop()
            continue
        ni, nj = options[int(rng.integers(len(options)))]
        if nj == j:
            east[j, min(i, ni)] = False
        else:
            north[min(j, nj), i] = False
        seen[nj, ni] = True
        stack.append((ni, nj))
    maze = Maze(cols, rows, east, north, set())
    walls = [("e", j, i) for j in range(rows) for i in range(cols - 1) if east[j, i]] + \
            [("n", j, i) for j in range(rows - 1) for i in range(cols) if north[j, i]]
    for k in rng.permutation(len(walls))[:loops]:
        kind, j, i = walls[int(k)]
        (east if kind == "e" else north)[j, i] = False
    return maze


def transpose(maze: Maze) -> Maze:
    """The maze mirrored about the diagonal (so that cell (0, 0) opens toward +x)."""
    return Maze(maze.rows, maze.cols, maze.north.T.copy(), maze.east.T.copy(),
                {(j, i, {"e": "n", "n": "e", "w": "s", "s": "w"}[s]) for i, j, s in maze.openings})


def cell_centre(i: int, j: int) -> tuple[float, float]:
    """World position of maze cell (i, j)'s centre."""
    return (i * PITCH * RES, j * PITCH * RES)


def render(maze: Maze, margin: int = MARGIN) -> OccupancyGrid:
    """The maze as an occupancy grid: walls occupied, everything else free."""
    w = maze.cols * PITCH + WALL + 2 * margin
    h = maze.rows * PITCH + WALL + 2 * margin
    lo = np.full((h, w), LOG_ODDS_FREE, dtype=np.int8)

    def fill(x0: int, y0: int, x1: int, y1: int) -> None:
        lo[margin + y0:margin + y1, margin + x0:margin + x1] = LOG_ODDS_OCCUPIED

    for j in range(maze.rows):
        for i in range(maze.cols + 1):  # vertical wall lines x = i * PITCH
            boundary = i == 0 or i == maze.cols
            if boundary:
                side = "w" if i == 0 else "e"
                cell = (0 if i == 0 else maze.cols - 1, j)
                present = (cell[0], cell[1], side) not in maze.openings
            else:
                present = bool(maze.east[j, i - 1])
            if present:
                fill(i * PITCH, j * PITCH, i * PITCH + WALL, (j + 1) * PITCH + WALL)
    for j in range(maze.rows + 1):  # horizontal wall lines y = j * PITCH
        for i in range(maze.cols):
            boundary = j == 0 or j == maze.rows
            if boundary:
                side = "s" if j == 0 else "n"
                cell = (i, 0 if j == 0 else maze.rows - 1)
                present = (cell[0], cell[1], side) not in maze.openings
            else:
                present = bool(maze.north[j - 1, i])
            if present:
                fill(i * PITCH, j * PITCH, (i + 1) * PITCH + WALL, j * PITCH + WALL)
    # Cell (0, 0)'s interior starts WALL cells in from the outer wall; its centre is the origin.
    half = (PITCH + WALL) / 2.0
    return OccupancyGrid(lo, -(margin + half) * RES, -(margin + half) * RES, RES)


def arena() -> OccupancyGrid:
    """Event 1: a 2 m x 2 m walled arena around the 1 m square course (0, 0)-(1, 1), with two
    pillars outside the course so that the arena is not symmetric for SLAM."""
    margin = 8
    inner = 80  # 2.0 m
    size = inner + 2 * WALL + 2 * margin
    lo = np.full((size, size), LOG_ODDS_FREE, dtype=np.int8)
    a, b = margin, margin + inner + WALL
    lo[a:b + WALL, a:a + WALL] = LOG_ODDS_OCCUPIED
    lo[a:b + WALL, b:b + WALL] = LOG_ODDS_OCCUPIED
    lo[a:a + WALL, a:b + WALL] = LOG_ODDS_OCCUPIED
    lo[b:b + WALL, a:b + WALL] = LOG_ODDS_OCCUPIED
    # Inner floor spans world -0.5 .. 1.5 m on both axes.
    origin = -0.5 - (margin + WALL) * RES
    grid = OccupancyGrid(lo, origin, origin, RES)
    for px, py, half in ((-0.3, 1.25, 0.05), (1.3, -0.25, 0.075)):
        cx0, cy0 = grid.world_to_cell(px - half, py - half)
        cx1, cy1 = grid.world_to_cell(px + half, py + half)
        lo[cy0:cy1, cx0:cx1] = LOG_ODDS_OCCUPIED
    return grid


def _opening_east_at_start(maze: Maze) -> Maze:
    return maze if (maze.cols > 1 and not maze.east[0, 0]) else transpose(maze)


def _turning_points(path: list[tuple[int, int]]) -> list[tuple[int, int]]:
    out = []
    for k in range(1, len(path) - 1):
        d0 = (path[k][0] - path[k - 1][0], path[k][1] - path[k - 1][1])
        d1 = (path[k + 1][0] - path[k][0], path[k + 1][1] - path[k][1])
        if d0 != d1:
            out.append(path[k])
    return out + [path[-1]]


def _fmt(v: float) -> str:
    r = round(v, 4)
    return repr(r + 0.0)


@dataclass
class WorldSpec:
    name: str
    description: str
    grid: OccupancyGrid
    start: tuple[float, float, float]
    checkpoints: list[tuple[float, float]]
    exit: tuple[float, float, float, float] | None = None
    kidnap: tuple[float, float, float, float] | None = None

    def toml(self) -> str:
        lines = [f'name = "{self.name}"', f'description = "{self.description}"',
                 f'map = "{self.name}.yaml"',
                 "start = [" + ", ".join(_fmt(v) for v in self.start) + "]"]
        if self.checkpoints:
            pts = ", ".join(f"[{_fmt(x)}, {_fmt(y)}]" for x, y in self.checkpoints)
            lines.append(f"checkpoints = [{pts}]")
        if self.exit is not None:
            lines.append("exit = [" + ", ".join(_fmt(v) for v in self.exit) + "]")
        if self.kidnap is not None:
            lines.append("kidnap = [" + ", ".join(_fmt(v) for v in self.kidnap) + "]")
        return "\n".join(lines) + "\n"


def build_worlds() -> list[WorldSpec]:
    """The four event worlds (fixed seeds)."""
    worlds = [WorldSpec(
        "event1", "Event 1: 2 m x 2 m walled arena around a 1 m square course from (0, 0)",
        arena(), (0.0, 0.0, 0.0), [])]

    m2 = _opening_east_at_start(backtracker(5, 4, np.random.default_rng(2), loops=2))
    far = max(m2.bfs((0, 0)).items(), key=lambda kv: (_depth(m2, kv[0]), kv[0]))[0]
    cps = [cell_centre(*c) for c in _turning_points(m2.path((0, 0), far))]
    worlds.append(WorldSpec(
        "event2", "Event 2: 5 x 4 cell maze (2.8 m x 2.2 m) driven through its checkpoints",
        render(m2), (0.0, 0.0, 0.0), cps))

    m3 = _opening_east_at_start(backtracker(8, 8, np.random.default_rng(3), loops=6))
    junctions, dead_ends = m3.degree_counts()
    assert junctions >= 4 and dead_ends >= 4, (junctions, dead_ends)
    worlds.append(WorldSpec(
        "event3", f"Event 3: unknown 8 x 8 cell maze (4.4 m x 4.4 m), {junctions} junctions, "
        f"{dead_ends} dead ends; explore and return home",
        render(m3), (0.0, 0.0, 0.0), []))

    m4 = _opening_east_at_start(backtracker(7, 7, np.random.default_rng(4), loops=4))
    # Exit: the east-side cell farthest (by path) from the kidnap block around cell (2, 3).
    depth = {c: _depth_from(m4, (2, 3), c) for c in ((m4.cols - 1, j) for j in range(m4.rows))}
    ex = max(depth, key=lambda c: (depth[c], c[1]))
    m4.openings.add((ex[0], ex[1], "e"))
    x_out = (m4.cols - 1) * PITCH * RES + (PITCH / 2 + WALL / 2) * RES
    ey = ex[1] * PITCH * RES
    exit_region = (x_out + 0.05, ey - 0.25, x_out + 0.55, ey + 0.25)
    k0 = cell_centre(1, 2)
    k1 = cell_centre(3, 4)
    kidnap = (k0[0] - 0.15, k0[1] - 0.15, k1[0] + 0.15, k1[1] + 0.15)
    start = (*cell_centre(2, 3), math.pi / 2)
    worlds.append(WorldSpec(
        "event4", "Event 4: 7 x 7 cell maze (3.9 m x 3.9 m); kidnapped start in a 3 x 3 cell "
        "block, leave through the exit in the east wall",
        render(m4), (start[0], start[1], round(start[2], 4)), [], exit_region, kidnap))
    return worlds


def random_maze_world(seed: int, cols: int = 8, rows: int = 8) -> WorldSpec:
    """Event 3's world redrawn from ``seed``: a ``cols`` x ``rows`` maze with loops (as many
    removed walls as the shipped event-3 maze has per cell, give or take), entered at cell
    (0, 0) facing +x, with at least four junctions and four dead ends (one of each below
    6 x 6). Generated at run time for benchmarks over mazes nothing was tuned on
    (``bench/bench_events.py --mazes N``)."""
    if cols < 2 or rows < 2:
        raise ValueError(f"a maze needs at least 2 x 2 cells, not {cols} x {rows}")
    rng = np.random.default_rng([0x6D617A65, seed])
    base = max(2, round(6 * cols * rows / 64))
    need = 4 if cols * rows >= 36 else 1
    for _attempt in range(100):
        loops = int(rng.integers(base, 2 * base + 1))
        maze = _opening_east_at_start(backtracker(cols, rows, rng, loops=loops))
        junctions, dead_ends = maze.degree_counts()
        if junctions >= need and dead_ends >= need:
            break
    else:  # pragma: no cover - a 100-in-a-row miss would be a generator bug
        raise RuntimeError(f"no {cols} x {rows} maze with {need} junctions and dead ends")
    w = (cols * PITCH + WALL) * RES
    h = (rows * PITCH + WALL) * RES
    return WorldSpec(
        f"maze{seed}", f"Random {cols} x {rows} cell maze ({w:.1f} m x {h:.1f} m) from seed "
        f"{seed}: {loops} loops, {junctions} junctions, {dead_ends} dead ends",
        render(maze), (0.0, 0.0, 0.0), [])


def write_world(w: WorldSpec, out: Path) -> Path:
    """Write one world's map (PGM + YAML) and TOML sidecar into ``out``; returns the TOML."""
    save_map(w.grid, out / f"{w.name}.yaml")
    p = out / f"{w.name}.toml"
    atomic_write_bytes(p, w.toml().encode())
    return p


def _depth(maze: Maze, c: tuple[int, int]) -> int:
    return _depth_from(maze, (0, 0), c)


def _depth_from(maze: Maze, a: tuple[int, int], c: tuple[int, int]) -> int:
    return len(maze.path(a, c)) - 1


def write_worlds(out: Path = WORLDS_DIR) -> list[Path]:
    """Write every world's map (PGM + YAML) and TOML sidecar into ``out``; returns the paths."""
    written: list[Path] = []
    for w in build_worlds():
        written += save_map(w.grid, out / f"{w.name}.yaml")
        p = out / f"{w.name}.toml"
        atomic_write_bytes(p, w.toml().encode())
        written.append(p)
    return written


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mbotd.sim.worldgen", description=__doc__)
    ap.add_argument("--out", type=Path, default=WORLDS_DIR, help="output directory")
    args = ap.parse_args(argv)
    for p in write_worlds(args.out):
        print(p)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
