"""A*: optimal against a Dijkstra reference, safe along every segment, honest about no path."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from mbotd.maps import OccupancyGrid
from mbotd.planning.astar import NoPathReason, path_is_clear, plan_path, to_cell_units
from mbotd.planning.costmap import CostMap, PlannerParams, clearance_weights, radius_limit
from mbotd.planning.mazes import maze_grid, sprinkle
from mbotd.planning.search import SearchWorkspace, astar_cells, escape_cells
from mbotd.planning.segments import polyline_min_distance

MOVES = [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)]


def dijkstra_costs(weights: np.ndarray, start: tuple[int, int]) -> np.ndarray:
    """Cost (cells) from ``start`` to every cell on the same 8-connected graph A* searches:
    entering cell v costs step * weight[v]; forbidden (inf) cells are never entered, and a
    diagonal step needs both cells beside it allowed."""
    h, w = weights.shape
    fin = np.isfinite(weights)
    yy, xx = np.mgrid[0:h, 0:w]
    rows, cols, vals = [], [], []
    for dx, dy in MOVES:
        nx, ny = xx + dx, yy + dy
        ok = (nx >= 0) & (nx < w) & (ny >= 0) & (ny < h)
        nxc, nyc = np.clip(nx, 0, w - 1), np.clip(ny, 0, h - 1)
        ok &= fin[nyc, nxc]
        if dx and dy:
            ok &= fin[yy, nxc] & fin[nyc, xx]
        src = (yy * w + xx)[ok]
        dst = (nyc * w + nxc)[ok]
        rows.append(src)
        cols.append(dst)
        vals.append(math.hypot(dx, dy) * weights[nyc, nxc][ok])
    graph = csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(h * w, h * w)
    )
    return dijkstra(graph, indices=start[1] * w + start[0]).reshape(h, w)


def assert_safe_along_segments(cmap: CostMap, waypoints: np.ndarray, first: int = 0) -> None:
    """Independent check: dense samples along each segment all land in allowed cells."""
    r_lim = radius_limit(cmap.params.robot_radius)
    pts = to_cell_units(cmap, waypoints)
    h, w = cmap.distance.shape
    for a, b in zip(pts[first:-1], pts[first + 1 :], strict=True):
        n = max(2, int(np.ceil(np.hypot(*(b - a)) * 50)) + 1)
        t = np.linspace(0.0, 1.0, n)[:, None]
        s = a + t * (b - a)
        cx = np.floor(s[:, 0]).astype(int)
        cy = np.floor(s[:, 1]).astype(int)
        assert np.all((cx >= 0) & (cx < w) & (cy >= 0) & (cy < h)), "segment leaves the grid"
        d = cmap.distance[cy, cx]
        assert np.all(d > r_lim), f"segment {a}->{b} passes {d.min():.4f} m from an obstacle"


def random_allowed_point(
    rng: np.random.Generator, cmap: CostMap
) -> tuple[tuple[float, float], tuple[int, int]]:
    cells = np.argwhere(np.isfinite(cmap.weights))
    y, x = cells[rng.integers(len(cells))]
    g = cmap.grid
    off = rng.uniform(0.05, 0.95, 2)
    return (g.origin_x + (x + off[0]) * g.resolution, g.origin_y + (y + off[1]) * g.resolution), (
        int(x),
        int(y),
    )


def generated_case(seed: int) -> CostMap:
    """Even seeds: a maze with loops (few, long routes); odd seeds: an open room strewn with
    obstacles (many routes, close in cost). Both with a little noise and unknown space."""
    rng = np.random.default_rng(seed)
    w, h = (int(v) for v in rng.integers(30, 56, 2))
    origin = (float(rng.uniform(-2, 2)), float(rng.uniform(-2, 2)))
    if seed % 2 == 0:
        pitch = int(rng.integers(5, 9))
        grid = maze_grid(rng, w, h, pitch, wall=int(rng.integers(1, 3)),
                         loops=rng.uniform(0, 0.4), resolution=0.05, origin=origin)  # fmt: skip
        lo = sprinkle(rng, grid.log_odds, occupied=rng.uniform(0, 0.02),
                      unknown=rng.uniform(0, 0.02))  # fmt: skip
    else:
        lo = np.full((h, w), -100, dtype=np.int8)
        lo[0, :] = lo[-1, :] = lo[:, 0] = lo[:, -1] = 100
        for _ in range(int(rng.integers(5, 25))):  # rectangular obstacles
            x0, y0 = int(rng.integers(1, w - 3)), int(rng.integers(1, h - 3))
            lo[y0 : y0 + int(rng.integers(1, 6)), x0 : x0 + int(rng.integers(1, 6))] = 100
        lo = sprinkle(rng, lo, occupied=rng.uniform(0, 0.03), unknown=rng.uniform(0, 0.01))
    params = PlannerParams(
        robot_radius=float(rng.choice([0.0, 0.05, 0.06])),
        max_distance_with_cost=float(rng.choice([0.1, 0.2, 0.5])),
        distance_cost_exponent=float(rng.choice([0.5, 1.0, 2.0])),
    )
    return CostMap.build(OccupancyGrid(lo, origin[0], origin[1], 0.05), params)


def test_paths_are_optimal_safe_and_no_path_is_reported() -> None:
    found = unreachable = 0
    ws = SearchWorkspace(56 * 56)
    for seed in range(30):
        cmap = generated_case(seed)
        rng = np.random.default_rng(1000 + seed)
        res = cmap.grid.resolution
        for _ in range(4):
            start, sc = random_allowed_point(rng, cmap)
            goal, gc = random_allowed_point(rng, cmap)
            ref = dijkstra_costs(cmap.weights, sc)[gc[1], gc[0]] * res
            r = plan_path(cmap, start, goal, workspace=ws)
            if not np.isfinite(ref):
                assert not r.found and r.reason is NoPathReason.UNREACHABLE, (seed, start, goal)
                assert r.waypoints.shape == (0, 2)
                unreachable += 1
                continue
            found += 1
            assert r.found, (seed, start, goal, r.message)
            assert abs(r.cost - ref) <= 1e-3 * ref + 1e-12, (seed, r.cost, ref)
            # the reported cost is the cost of the returned cell path
            c = r.cells
            steps = np.hypot(*(c[1:] - c[:-1]).T)
            assert np.all((steps == 1) | np.isclose(steps, math.sqrt(2)))
            assert r.cost == pytest.approx(
                float((steps * cmap.weights[c[1:, 1], c[1:, 0]]).sum()) * res, rel=1e-12
            )
            assert tuple(c[0]) == sc and tuple(c[-1]) == gc
            wp = r.waypoints
            assert tuple(wp[0]) == start and tuple(wp[-1]) == goal
            assert_safe_along_segments(cmap, wp)
            assert r.clearance > radius_limit(cmap.params.robot_radius)
            # simplification shortens, and keeps clearance within a cell of the raw path
            raw = np.vstack([to_cell_units(cmap, wp[:1]), c + 0.5, to_cell_units(cmap, wp[-1:])])
            raw_len = float(np.hypot(*np.diff(raw, axis=0).T).sum()) * res
            assert r.length <= raw_len + 1e-9
            raw_clear = polyline_min_distance(cmap.distance, raw)
            assert r.clearance >= min(raw_clear, cmap.params.max_distance_with_cost) - res - 1e-12
            assert r.waypoints.shape[0] <= raw.shape[0]
    assert found >= 60 and unreachable >= 3, (found, unreachable)


def test_search_matches_dijkstra_from_one_start_to_many_goals() -> None:
    cmap = generated_case(99)
    rng = np.random.default_rng(5)
    _, sc = random_allowed_point(rng, cmap)
    ref = dijkstra_costs(cmap.weights, sc)
    ws = SearchWorkspace(cmap.weights.size)
    allowed = np.argwhere(np.isfinite(cmap.weights))
    for y, x in allowed[rng.choice(len(allowed), 40, replace=False)]:
        cells, cost, _ = astar_cells(cmap.weights, sc, (int(x), int(y)), ws)
        if np.isfinite(ref[y, x]):
            assert cells is not None and abs(cost - ref[y, x]) <= 1e-9 * ref[y, x]
        else:
            assert cells is None and cost == math.inf


@pytest.mark.parametrize("exponent", [0.5, 1.0, 2.0, 3.0])
def test_clearance_weights_follow_botlab_formula(exponent: float) -> None:
    d = np.array([[0.0, 0.05, 0.1, 0.1000001, 0.3, 0.99, 1.0, 5.0, np.inf]])
    w = clearance_weights(d, PlannerParams(robot_radius=0.1, max_distance_with_cost=1.0,
                                           distance_cost_exponent=exponent))  # fmt: skip
    assert np.all(np.isinf(w[0, :3]))  # on, near, and exactly at the radius
    for i in range(3, 6):
        assert w[0, i] == pytest.approx(1.0 + (1.0 - d[0, i]) ** exponent, rel=1e-12)
    assert np.all(w[0, 6:] == 1.0)


def test_no_corner_cutting_past_a_forbidden_cell() -> None:
    lo = np.full((3, 3), -100, dtype=np.int8)
    lo[1, 0] = 100  # blocks the west cell; diagonal (0,0)->(1,1)... only via allowed sides
    d = np.full((3, 3), 1.0)
    d[1, 0] = 0.0
    w = clearance_weights(d, PlannerParams(robot_radius=0.5, max_distance_with_cost=0.5))
    cells, cost, _ = astar_cells(w, (0, 0), (0, 2))
    assert cells is not None
    # (0,0) -> (1,1) would pass between (0,1) [forbidden] and (1,0): not allowed
    assert [tuple(c) for c in cells] == [(0, 0), (1, 0), (1, 1), (1, 2), (0, 2)]
    assert cost == pytest.approx(4.0)


def open_map(w: int = 60, h: int = 40, res: float = 0.05) -> OccupancyGrid:
    lo = np.full((h, w), -100, dtype=np.int8)
    lo[0, :] = lo[-1, :] = 100
    lo[:, 0] = lo[:, -1] = 100
    return OccupancyGrid(lo, -1.0, -1.0, res)


def test_ties_are_broken_toward_the_goal_and_deterministically() -> None:
    """In open space every staircase of 6 diagonals and 24 straight steps is optimal; with ties
    broken by the remaining distance, A* expands only cells of one such path."""
    w = np.ones((50, 50))
    cells, cost, expanded = astar_cells(w, (5, 5), (35, 11))
    assert cells is not None
    assert cost == pytest.approx(24 + 6 * math.sqrt(2))
    assert expanded == len(cells) - 1
    again = astar_cells(w, (5, 5), (35, 11))
    assert again[0] is not None and np.array_equal(again[0], cells) and again[2] == expanded


def test_heuristic_scaled_by_the_cheapest_weight_saves_expansions_not_optimality() -> None:
    rng = np.random.default_rng(4)
    w = 2.0 + rng.random((40, 60))  # every cell near a wall: no weight below 2
    w[10:30, 25] = np.inf
    ref = dijkstra_costs(w, (3, 20))[20, 55]
    plain = astar_cells(w, (3, 20), (55, 20), heuristic_scale=1.0)
    scaled = astar_cells(w, (3, 20), (55, 20))  # default: the smallest weight, > 2
    assert plain[0] is not None and scaled[0] is not None
    assert plain[1] == pytest.approx(ref, rel=1e-12) and scaled[1] == pytest.approx(ref, rel=1e-12)
    assert scaled[2] < 0.8 * plain[2]


def test_plans_are_deterministic() -> None:
    cmap = generated_case(3)
    rng = np.random.default_rng(0)
    start, _ = random_allowed_point(rng, cmap)
    goal, _ = random_allowed_point(rng, cmap)
    a = plan_path(cmap, start, goal)
    b = plan_path(cmap, start, goal, workspace=SearchWorkspace(cmap.weights.size))
    assert a.reason == b.reason and np.array_equal(a.waypoints, b.waypoints)
    assert a.cost == b.cost and a.expanded == b.expanded


def test_collinear_points_dropped_and_straight_line_when_visible() -> None:
    cmap = CostMap.build(open_map(), PlannerParams(robot_radius=0.1, max_distance_with_cost=0.2))
    r = plan_path(cmap, (-0.5, -0.4), (1.5, 0.6))
    assert r.found
    # far from the walls nothing costs extra: one straight segment
    assert r.waypoints.tolist() == [[-0.5, -0.4], [1.5, 0.6]]
    assert r.length == pytest.approx(math.hypot(2.0, 1.0))
    # clearance: the nearest obstacle over the cells the segment crosses (here the top wall,
    # 0.375 m above the goal, measured between cell centres: 0.35 m)
    t = np.linspace(0, 1, 2001)[:, None]
    s = to_cell_units(cmap, r.waypoints[:1] + t * (r.waypoints[1] - r.waypoints[0]))
    sampled = cmap.distance[np.floor(s[:, 1]).astype(int), np.floor(s[:, 0]).astype(int)]
    assert r.clearance == pytest.approx(0.35)
    assert sampled.min() - 0.05 <= r.clearance <= sampled.min()


def test_reasons_for_no_path() -> None:
    grid = open_map()
    lo = grid.log_odds.copy()
    lo[:, 30] = 100  # wall splits the map in two
    lo[10, 10] = 0  # an unknown cell
    cmap = CostMap.build(OccupancyGrid(lo, -1.0, -1.0, 0.05), PlannerParams(robot_radius=0.1))
    cases = {
        NoPathReason.START_OFF_GRID: ((-1.5, 0.0), (0.0, 0.0)),
        NoPathReason.GOAL_OFF_GRID: ((0.0, 0.0), (0.0, 9.0)),
        NoPathReason.START_IN_OBSTACLE: ((-0.475, -0.475), (0.0, 0.0)),  # the unknown cell
        NoPathReason.START_TOO_CLOSE: ((-0.9, 0.0), (0.0, 0.0)),
        NoPathReason.GOAL_TOO_CLOSE: ((-0.5, 0.0), (0.44, 0.0)),
        NoPathReason.UNREACHABLE: ((-0.5, 0.0), (1.0, 0.0)),
    }
    for reason, (s, g) in cases.items():
        r = plan_path(cmap, s, g)
        assert r.reason is reason, (reason, r.reason, r.message)
        assert not r.found and r.waypoints.shape == (0, 2) and r.message


def test_robot_radius_boundary_is_inside() -> None:
    """A cell exactly at the robot radius (2 cells at 0.05 m = 0.1 m) is forbidden."""
    lo = np.full((20, 20), -100, dtype=np.int8)
    lo[10, 10] = 100
    cmap = CostMap.build(OccupancyGrid(lo, 0.0, 0.0, 0.05), PlannerParams(robot_radius=0.1))
    assert cmap.distance[10, 12] == pytest.approx(0.1)
    assert not np.isfinite(cmap.weights[10, 12])
    assert np.isfinite(cmap.weights[11, 12])  # sqrt(5) cells
    r = plan_path(cmap, (0.125, 0.525), (0.625, 0.525))  # goal cell (12, 10)
    assert r.reason is NoPathReason.GOAL_TOO_CLOSE


def test_penalty_prefers_the_wider_corridor() -> None:
    """Two routes: a short one hugging a wall and a longer open one; the penalty decides."""
    lo = np.full((40, 80), -100, dtype=np.int8)
    lo[0, :] = lo[-1, :] = 100
    lo[:, 0] = lo[:, -1] = 100
    lo[5:, 40] = 100  # a wall from near the bottom edge upwards, leaving a 4-cell gap
    grid = OccupancyGrid(lo, 0.0, 0.0, 0.05)
    mild = CostMap.build(grid, PlannerParams(robot_radius=0.05, max_distance_with_cost=0.1))
    steep = CostMap.build(grid, PlannerParams(robot_radius=0.05, max_distance_with_cost=3.0,
                                              distance_cost_exponent=2.0))  # fmt: skip
    a = plan_path(mild, (1.0, 0.5), (3.0, 0.5))
    b = plan_path(steep, (1.0, 0.5), (3.0, 0.5))
    assert a.found and b.found
    assert a.cost < b.cost
    # only the gap at the bottom connects the halves: both use it
    for r in (a, b):
        assert np.all(r.cells[r.cells[:, 0] == 40][:, 1] < 5)


def test_escape_from_inside_the_band() -> None:
    cmap = CostMap.build(open_map(), PlannerParams(robot_radius=0.15, max_distance_with_cost=0.3))
    start, goal = (-0.9, 0.0), (1.0, 0.0)  # start 0.075 m from the west wall
    assert plan_path(cmap, start, goal).reason is NoPathReason.START_TOO_CLOSE
    r = plan_path(cmap, start, goal, escape=True)
    assert r.found and r.escaped
    wp = r.waypoints
    assert tuple(wp[0]) == start and tuple(wp[-1]) == goal
    # the escape ends at the nearest allowed cell: 3 cells east of the start cell
    sc = cmap.grid.world_to_cell(*start)
    end = cmap.grid.world_to_cell(*wp[r.escape_segments])
    assert end == (sc[0] + 3, sc[1])
    # after the escape the path is safe; during it, it stays off obstacles and never gets
    # closer to one than the start is
    assert_safe_along_segments(cmap, wp, first=r.escape_segments)
    esc = to_cell_units(cmap, wp[: r.escape_segments + 1])
    d_start = cmap.distance[sc[1], sc[0]]
    assert polyline_min_distance(cmap.distance, esc) >= d_start
    assert path_is_clear(cmap, wp, r.escape_segments)
    assert not path_is_clear(cmap, wp, 0)  # judged without the escape allowance it is not


def test_escape_needs_a_way_out_and_a_start_off_obstacles() -> None:
    lo = np.full((30, 30), -100, dtype=np.int8)
    lo[0, :] = lo[-1, :] = 100
    lo[:, 0] = lo[:, -1] = 100
    lo[10:13, 10:13] = -100
    lo[9, 9:14] = lo[13, 9:14] = 100  # a 3 x 3 pocket: everything in it is within the radius
    lo[9:14, 9] = lo[9:14, 13] = 100
    cmap = CostMap.build(OccupancyGrid(lo, 0.0, 0.0, 0.05), PlannerParams(robot_radius=0.1))
    r = plan_path(cmap, (0.575, 0.575), (1.0, 1.2), escape=True)
    assert r.reason is NoPathReason.START_TOO_CLOSE and "no cell" in r.message
    r = plan_path(cmap, (0.475, 0.475), (1.0, 1.2), escape=True)
    assert r.reason is NoPathReason.START_IN_OBSTACLE
    cells, length = escape_cells(cmap.distance, cmap.weights, (11, 11))
    assert cells is None and length == math.inf


def test_unknown_space_is_avoided_unless_told_otherwise() -> None:
    grid = open_map()
    lo = grid.log_odds.copy()
    lo[1:39, 30] = 0  # an unknown strip across the map
    g2 = OccupancyGrid(lo, -1.0, -1.0, 0.05)
    default = CostMap.build(g2, PlannerParams(robot_radius=0.1))
    assert plan_path(default, (-0.5, 0.0), (1.0, 0.0)).reason is NoPathReason.UNREACHABLE
    known = CostMap.build(g2, PlannerParams(robot_radius=0.1, unknown_is_obstacle=False))
    r = plan_path(known, (-0.5, 0.0), (1.0, 0.0))
    assert r.found


def test_map_without_obstacles() -> None:
    lo = np.full((30, 30), -127, dtype=np.int8)
    cmap = CostMap.build(OccupancyGrid(lo, 0.0, 0.0, 0.05))
    assert np.all(np.isinf(cmap.distance)) and np.all(cmap.weights == 1.0)
    r = plan_path(cmap, (0.1, 0.1), (1.4, 0.7))
    assert r.found and r.waypoints.shape == (2, 2) and math.isinf(r.clearance)


def test_same_cell_start_and_goal() -> None:
    cmap = CostMap.build(open_map(), PlannerParams(robot_radius=0.1))
    r = plan_path(cmap, (0.01, 0.01), (0.04, 0.03))
    assert r.found and r.waypoints.tolist() == [[0.01, 0.01], [0.04, 0.03]]
    assert r.cost == 0.0


def test_path_is_clear_detects_a_new_obstacle_on_a_segment_not_a_waypoint() -> None:
    cmap = CostMap.build(open_map(), PlannerParams(robot_radius=0.1))
    r = plan_path(cmap, (-0.5, -0.4), (1.5, 0.6))
    assert r.found and r.waypoints.shape[0] == 2
    assert path_is_clear(cmap, r.waypoints)
    lo = cmap.grid.log_odds.copy()
    mid = (r.waypoints[0] + r.waypoints[1]) / 2
    cx, cy = cmap.grid.world_to_cell(*mid)
    lo[cy, cx] = 100
    blocked = CostMap.build(OccupancyGrid(lo, -1.0, -1.0, 0.05), cmap.params)
    assert not path_is_clear(blocked, r.waypoints)


def test_cost_to_all_equals_astar_to_each_goal() -> None:
    """The exploration's one-to-all search is the planner's A* with no heuristic and no goal:
    its cost to any cell equals the A* cost there, and it is inf exactly where A* finds none."""
    from mbotd.planning.search import cost_to_all

    grid = maze_grid(np.random.default_rng(3), 60, 50, 8, wall=1, loops=0.2)
    cm = CostMap.build(grid, PlannerParams(robot_radius=0.1))
    ys, xs = np.nonzero(np.isfinite(cm.weights))
    rng = np.random.default_rng(0)
    s = int(rng.integers(len(xs)))
    start = (int(xs[s]), int(ys[s]))
    cost = cost_to_all(cm.weights, start)
    assert cost[start[1], start[0]] == 0.0
    ws = SearchWorkspace(cm.weights.size)
    for k in rng.integers(len(xs), size=25):
        goal = (int(xs[k]), int(ys[k]))
        cells, c, _ = astar_cells(cm.weights, start, goal, ws)
        if cells is None:
            assert cost[goal[1], goal[0]] == math.inf
        else:
            assert cost[goal[1], goal[0]] == pytest.approx(c, rel=1e-12, abs=1e-9)
    assert np.all(np.isinf(cost[~np.isfinite(cm.weights)]))
