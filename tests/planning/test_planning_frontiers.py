"""Frontiers and the exploration goal on hand-made grids."""

from __future__ import annotations

import math

import numpy as np

from mbotd.maps import OccupancyGrid
from mbotd.planning.costmap import CostMap, PlannerParams
from mbotd.planning.frontiers import _sees, exploration_goal, find_frontiers, frontier_reach

RES = 0.05
P = PlannerParams(robot_radius=0.1, max_distance_with_cost=0.2)


def corridors() -> OccupancyGrid:
    """A 60 x 40 cell box: walls all round, free inside, except two unknown pockets: a long
    one at the far east end (x >= 50) and a short one in the north-west corner; an inner
    wall at x = 30 from y = 0 to 30 splits the box (a gap at the top joins the halves)."""
    lo = np.full((40, 60), -5, dtype=np.int8)
    lo[0, :] = lo[-1, :] = 5
    lo[:, 0] = lo[:, -1] = 5
    lo[1:39, 50:59] = 0          # unknown east end: its frontier is 38 cells long at x = 49
    lo[36:39, 1:3] = 0           # a tiny unknown speck in the north-west corner
    lo[0:31, 30] = 5             # inner wall, open above y = 31
    return OccupancyGrid(lo, 0.0, 0.0, RES)


def test_frontiers_are_free_cells_beside_unknown_grouped_and_sized() -> None:
    g = corridors()
    fr = find_frontiers(g.log_odds, g.origin_x, g.origin_y, g.resolution)
    assert [f.size for f in fr][:1] == [38]
    east = fr[0]
    assert np.all(east.xs == 49) and sorted(east.ys.tolist()) == list(range(1, 39))
    assert math.isclose(east.centroid[0], 49.5 * RES) and math.isclose(east.centroid[1], 1.0)
    # The speck's frontier (free cells beside it) is small: dropped by min_cells.
    assert any(f.size <= 6 for f in fr)
    big = find_frontiers(g.log_odds, g.origin_x, g.origin_y, g.resolution, min_cells=8)
    assert [f.size for f in big] == [38]
    # A fully known map has none.
    known = g.log_odds.copy()
    known[known == 0] = -3
    assert find_frontiers(known, 0.0, 0.0, RES) == []


def test_goal_is_the_cheapest_reachable_cell_near_a_frontier_through_free_space() -> None:
    g = corridors()
    fr = find_frontiers(g.log_odds, 0.0, 0.0, RES, min_cells=8)
    cmap = CostMap.build(g, P)
    robot = (0.5, 0.5)  # west half, south end: the east frontier is through the gap
    goal = exploration_goal(cmap, robot, fr, reach_m=0.4)
    assert goal is not None and goal.frontier == 0
    gx, gy = g.world_to_cell(goal.x, goal.y)
    assert math.isfinite(cmap.weights[gy, gx])  # the robot may stand there
    assert 49 - 8 <= gx <= 49 and gx > 30        # within reach of the frontier, east half
    f = fr[goal.frontier]
    k = int(np.argmin((f.xs - gx) ** 2 + (f.ys - gy) ** 2))
    assert _sees(g.log_odds, gx, gy, int(f.xs[k]), int(f.ys[k]), 0)  # it looks at it
    # The path goes round the inner wall's end (x = 1.5-1.55 m, up to y = 1.55 m) with the
    # robot's clearance: at least the two legs via that corner, longer than the straight line.
    corner = (1.525, 1.55 + 0.1)
    via = math.dist(robot, corner) + math.dist(corner, (goal.x, goal.y))
    assert goal.cost >= via - 0.05
    assert goal.cost > math.dist(robot, (goal.x, goal.y)) + 0.1
    # Cells just west of the inner wall are near the frontier's column as the crow flies but
    # not through free space: never candidates.
    owner = frontier_reach(g.log_odds, fr, 0.4, RES)
    assert np.all(owner[:, :30] < 0)
    assert np.all(owner[1:39, 42:50] == 0)


def test_excluded_goals_and_no_goal_when_unreachable() -> None:
    g = corridors()
    fr = find_frontiers(g.log_odds, 0.0, 0.0, RES, min_cells=8)
    cmap = CostMap.build(g, P)
    first = exploration_goal(cmap, (0.5, 0.5), fr, 0.4)
    assert first is not None
    again = exploration_goal(cmap, (0.5, 0.5), fr, 0.4, exclude=[(first.x, first.y)],
                             exclude_radius_m=0.15)
    assert again is not None
    assert math.hypot(again.x - first.x, again.y - first.y) > 0.15
    assert again.cost >= first.cost
    # Close the gap: the east half cannot be reached, so there is no goal (exploration over).
    lo = g.log_odds.copy()
    lo[:, 30] = 5
    closed = OccupancyGrid(lo, 0.0, 0.0, RES)
    assert exploration_goal(CostMap.build(closed, P), (0.5, 0.5), fr, 0.4) is None
    # No frontiers at all: none either.
    assert exploration_goal(cmap, (0.5, 0.5), [], 0.4) is None
