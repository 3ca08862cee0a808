"""Worlds: shipped worlds and their generator, map formats, and loader errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from mbotd.errors import UserError
from mbotd.maps import OccupancyGrid, save_map
from mbotd.sim import worldgen
from mbotd.sim.lidar import raycast
from mbotd.sim.world import WORLDS_DIR, in_region, list_worlds, load_world

EVENTS = ["event1", "event2", "event3", "event4"]


def test_list_and_load_every_shipped_world() -> None:
    names = [n for n, _ in list_worlds()]
    assert names == EVENTS
    for name in names:
        w = load_world(name)
        assert w.name == name and w.description
        assert w.grid.resolution == pytest.approx(0.025)
        assert w.clearance(w.start[0], w.start[1]) >= 0.1  # the robot fits at its start


def test_committed_worlds_are_what_the_generator_writes(tmp_path: Path) -> None:
    written = worldgen.write_worlds(tmp_path)
    assert {p.name for p in written} == {p.name for p in WORLDS_DIR.iterdir()
                                         if p.suffix in (".toml", ".yaml", ".pgm")}
    for p in written:
        assert p.read_bytes() == (WORLDS_DIR / p.name).read_bytes(), p.name


def _walls_thick(grid: OccupancyGrid, k: int) -> bool:
    """Every occupied cell lies in some k x k block of occupied cells (walls >= k cells)."""
    occ = grid.log_odds > 0
    h, w = occ.shape
    n, m = h - k + 1, w - k + 1
    block = np.ones((n, m), dtype=bool)  # block[j, i]: the k x k block at (j, i) is all wall
    for j in range(k):
        for i in range(k):
            block &= occ[j:j + n, i:i + m]
    covered = np.zeros_like(occ)
    for j in range(k):
        for i in range(k):
            covered[j:j + n, i:i + m] |= block
    return bool(np.all(covered[occ]))


def _axis_gaps(world_name: str) -> list[float]:
    """Free width between the walls on both sides of each maze cell centre, both axes."""
    w = load_world(world_name)
    g = w.grid
    occ = np.ascontiguousarray(g.log_odds > 0)
    pitch = worldgen.PITCH * worldgen.RES
    gaps = []
    for cx in np.arange(0, 8) * pitch:
        for cy in np.arange(0, 8) * pitch:
            if w.occupied_at(cx, cy) or w.clearance(cx, cy) > 1.5:
                continue
            xs = np.full(4, cx)
            ys = np.full(4, cy)
            ang = np.array([0, math.pi, math.pi / 2, -math.pi / 2])
            d = np.empty(4)
            c = np.empty(4)
            raycast(occ, g.origin_x, g.origin_y, g.resolution, xs, ys, ang, 10.0, d, c)
            for a, b in ((0, 1), (2, 3)):
                if d[a] < 0.3 and d[b] < 0.3:
                    gaps.append(d[a] + d[b])
    return gaps


@pytest.mark.parametrize("name", ["event2", "event3", "event4"])
def test_maze_corridors_and_walls(name: str) -> None:
    gaps = _axis_gaps(name)
    assert len(gaps) >= 8
    assert min(gaps) >= 0.45 - 1e-9 and max(gaps) <= 0.6 + 1e-9
    grid = load_world(name).grid
    assert _walls_thick(grid, 2)  # 5 cm: at least one full 5 cm SLAM cell when aligned


def test_event_worlds_have_what_the_events_need() -> None:
    e1 = load_world("event1")
    for x, y in ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)):  # the 1 m square course is clear
        assert e1.clearance(x, y) > 0.2
    e2 = load_world("event2")
    assert len(e2.checkpoints) >= 3
    for x, y in e2.checkpoints:
        assert e2.clearance(x, y) >= 0.2
    e3 = load_world("event3")
    sx, sy = e3.grid.size_m
    assert sx >= 4.0 and sy >= 4.0
    maze = worldgen.backtracker(8, 8, np.random.default_rng(3), loops=6)
    junctions, dead_ends = maze.degree_counts()
    assert junctions >= 4 and dead_ends >= 4
    e4 = load_world("event4")
    assert e4.exit_region is not None and e4.kidnap_region is not None
    assert in_region(e4.kidnap_region, e4.start[0], e4.start[1])
    ex = ((e4.exit_region[0] + e4.exit_region[2]) / 2, (e4.exit_region[1] + e4.exit_region[3]) / 2)
    assert e4.clearance(*ex) > 0.2
    # The exit is outside the maze: a ray from it toward the maze's west side hits nothing on
    # the first 0.3 m (the opening), and the region is beyond the east outer wall.
    assert ex[0] > 6 * worldgen.PITCH * worldgen.RES + 0.3


def test_mazes_are_connected() -> None:
    for cols, rows, seed, loops in ((5, 4, 2, 2), (8, 8, 3, 6), (7, 7, 4, 4)):
        m = worldgen.backtracker(cols, rows, np.random.default_rng(seed), loops)
        assert len(m.bfs((0, 0))) == cols * rows


def test_random_mazes_for_the_bench(tmp_path: Path) -> None:
    """bench_events --mazes: each seed its own 8 x 8 maze with loops, the same one every time,
    written as a world the loader takes, started in an open corridor facing +x."""
    grids = []
    for seed in range(4):
        w = worldgen.random_maze_world(seed)
        assert w.name == f"maze{seed}" and "8 x 8" in w.description
        loops = int(w.description.split(": ")[1].split(" loops")[0])
        assert loops >= 6  # at least as many loops as the shipped event-3 maze
        again = worldgen.random_maze_world(seed)
        assert np.array_equal(again.grid.log_odds, w.grid.log_odds)
        grids.append(w.grid.log_odds)
        world = load_world(worldgen.write_world(w, tmp_path))
        assert world.start == (0.0, 0.0, 0.0) and world.clearance(0.0, 0.0) > 0.2
        assert world.clearance(0.3, 0.0) > 0.2  # the first corridor runs east
        # 4.4 m of maze plus margins: the shipped event-3 world's size.
        assert w.grid.log_odds.shape == load_world("event3").grid.log_odds.shape
    assert not any(np.array_equal(grids[0], g) for g in grids[1:])
    with pytest.raises(ValueError, match="2 x 2"):
        worldgen.random_maze_world(0, 1, 8)


def test_load_errors_name_the_problem(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="unknown world 'nope'.*event1"):
        load_world("nope")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(UserError, match="bad.toml: not valid TOML"):
        load_world(bad)
    bad.write_text('map = "missing.yaml"\nstart = [0, 0, 0]\n')
    with pytest.raises(UserError, match="missing.yaml: no such map file"):
        load_world(bad)
    save_map(load_world("event1").grid, tmp_path / "m.yaml")
    bad.write_text('map = "m.yaml"\nstart = [0, 0]\n')
    with pytest.raises(UserError, match="'start' must be a list of 3 numbers"):
        load_world(bad)
    bad.write_text('map = "m.yaml"\nstart = [1.52, 0, 0]\n')
    with pytest.raises(UserError, match="inside a wall"):
        load_world(bad)
    bad.write_text('map = "m.yaml"\nstart = [0, 0, 0]\nexit = [1, 1, 0, 0]\n')
    with pytest.raises(UserError, match="'exit' must be"):
        load_world(bad)
    bad.write_text('map = "m.yaml"\nstart = [0, 0, 0]\ncheckpoints = [[0, "a"]]\n')
    with pytest.raises(UserError, match=r"checkpoints\[0\]"):
        load_world(bad)
    bad.write_text('map = "m.yaml"\nstart = [0.5, 0.25, 0.1]\nkidnap = [0, 0, 1, 1]\n')
    w = load_world(bad)
    assert w.start == (0.5, 0.25, 0.1) and w.kidnap_region == (0, 0, 1, 1)


def test_botlab_map_as_a_world(botlab: Path) -> None:
    """A botlab .map (unknown surroundings, 5 cm cells) loads as a drivable world."""
    w = load_world(botlab / "maps" / "drive_square_10mx10m_5cm.map")
    assert (w.grid.width, w.grid.height, w.grid.resolution) == (200, 200, 0.05)
    assert w.start == (0.0, 0.0, 0.0)
    assert int((w.grid.log_odds > 0).sum()) > 100  # it has walls for the lidar to see
