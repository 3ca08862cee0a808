"""The truth scorer's exploration figures on the event-3 world: a complete map covers all of
the reachable free space, half a map about half of it."""

from __future__ import annotations

import numpy as np
import pytest

from mbotd.events.score import exploration_figures, reachable_free
from mbotd.maps import OccupancyGrid
from mbotd.scoring import truth_on_grid
from mbotd.sim.world import load_world


@pytest.fixture(scope="module")
def world():  # type: ignore[no-untyped-def]
    return load_world("event3").grid


def slam_like(world: OccupancyGrid) -> OccupancyGrid:
    """The world resampled onto a 5 cm grid a little larger than it, as SLAM's map would be."""
    like = OccupancyGrid.empty(110, 110, 0.05, -1.2, -1.2)
    return truth_on_grid(world, like)


def test_reachable_free_space_of_the_maze(world: OccupancyGrid) -> None:
    reach = reachable_free(world, (0.0, 0.0), 0.1)
    free = world.log_odds < 0
    assert reach.any() and not (reach & ~free).any()
    # The maze is one connected region: nearly all the free floor inside its outer wall is
    # reachable (not the odd pocket a footprint cannot enter), none outside it.
    ys, xs = np.nonzero(world.log_odds > 0)
    inside = np.zeros_like(free)
    inside[ys.min():ys.max() + 1, xs.min():xs.max() + 1] = True
    assert 0.99 < reach.sum() / (free & inside).sum() <= 1.0
    assert not (reach & ~inside).any()
    cx, cy = world.world_to_cell(-0.85, -0.85)  # outside the maze's outer wall
    assert not reach[cy, cx]
    out = reachable_free(world, (-0.85, -0.85), 0.1)  # from outside: the outside only
    assert out.any() and not (out & reach).any()
    assert not reachable_free(world, (-2.0, 0.0), 0.1).any()  # off the world


def test_a_complete_map_explores_everything_half_a_map_half(world: OccupancyGrid) -> None:
    reach = reachable_free(world, (0.0, 0.0), 0.1)
    full = slam_like(world)
    fig = exploration_figures(full, world, reach)
    assert fig["explored_fraction"] == pytest.approx(1.0)
    assert fig["seen_fraction"] == pytest.approx(1.0)
    assert fig["recall_reachable"] == pytest.approx(1.0)
    # Walls mapped a cell thick: less of the floor marked free, all of it seen.
    thick = OccupancyGrid(full.log_odds.copy(), full.origin_x, full.origin_y, full.resolution)
    wall = full.log_odds > 0
    grown = wall.copy()
    grown[:, 1:] |= wall[:, :-1]
    thick.log_odds[grown] = 100
    fig = exploration_figures(thick, world, reach)
    assert fig["explored_fraction"] < 0.97 and fig["seen_fraction"] == pytest.approx(1.0)
    # Away from the walls (the diagnostic) it is all free.
    assert fig["explored_off_walls"] == pytest.approx(1.0)
    # What is missing is all beside the walls.
    assert fig["missing_unseen"] == 0 and fig["missing_elsewhere"] == 0
    assert fig["missing_beside_wall"] == pytest.approx(1 - fig["explored_fraction"], abs=1e-5)
    # A wall drawn onto the floor away from the walls counts as "elsewhere".
    ghost = OccupancyGrid(full.log_odds.copy(), full.origin_x, full.origin_y, full.resolution)
    gx, gy = ghost.world_to_cell(0.0, 0.0)
    ghost.log_odds[gy - 2:gy + 3, gx] = 100
    fig = exploration_figures(ghost, world, reach)
    assert fig["missing_elsewhere"] > 0 and fig["missing_beside_wall"] == 0
    assert fig["missing_elsewhere"] == pytest.approx(1 - fig["explored_fraction"], abs=1e-5)
    half = OccupancyGrid(full.log_odds.copy(), full.origin_x, full.origin_y, full.resolution)
    half.log_odds[:, 55:] = 0  # east of x = 1.55 m never seen
    fig = exploration_figures(half, world, reach)
    assert 0.3 < fig["explored_fraction"] < 0.7
    assert fig["seen_fraction"] == pytest.approx(fig["explored_fraction"])
    assert 0.3 < fig["recall_reachable"] < 0.75
    assert fig["missing_unseen"] == pytest.approx(1 - fig["explored_fraction"], abs=1e-5)
    empty = OccupancyGrid(np.zeros_like(full.log_odds), full.origin_x, full.origin_y, 0.05)
    assert exploration_figures(empty, world, reach) == {
        "explored_fraction": 0.0, "seen_fraction": 0.0, "explored_off_walls": 0.0,
        "recall_reachable": 0.0, "missing_unseen": 1.0, "missing_beside_wall": 0.0,
        "missing_elsewhere": 0.0}
