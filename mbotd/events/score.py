"""What an event reports (:class:`Score`, the JSON of ``mbotd event --json``) and the scorer
that adds the figures needing the simulator's truth.

An event decides arrival, completion and failure from what the robot knows (its SLAM pose and
map) and says why in ``reason``. :class:`TruthScorer` is the only reader of ``sim/`` topics in
the events: in simulation it runs as its own task beside the event, and at the end it adds
``bumps``, the true final pose error, map precision and recall against the world, event 3's
``explored_fraction`` and its own verdict (``details.truth``: did the true robot do what the
event says it did?). On the robot it is not started and those figures are null.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from typing import Any

from mbotd import messages as m
from mbotd.bus import BUMPS, SLAM_POSE, TRUE_POSE, QueuePolicy, Subscription
from mbotd.fusion import PoseHistory
from mbotd.geometry import Pose2
from mbotd.geometry import wrap_angle as wrap
from mbotd.runtime import TaskContext


@dataclass
class Score:
    """What an event reports (the JSON keys of ``mbotd event --json``)."""

    event: int
    world: str
    seed: int
    completed: bool = False
    time_s: float = 0.0
    wall_s: float = 0.0
    bumps: int | None = None
    laps: int | None = None
    checkpoints_reached: int | None = None
    checkpoints_total: int | None = None
    final_position_error_m: float | None = None
    final_heading_error_deg: float | None = None
    map_precision: float | None = None
    map_recall: float | None = None
    explored_fraction: float | None = None
    recording: str | None = None
    map_files: list[str] = field(default_factory=list)
    reason: str = ""
    details: dict[str, Any] = field(default_factory=dict)
    estimates: list[tuple[int, float, float, float]] = field(
        default_factory=list, metadata={"internal": True})
    """(stamp, x, y, theta) of estimates whose true error the scorer is asked for (event 4's
    convergences, in order); not reported."""
    final_map: m.GridMap | None = field(default=None, metadata={"internal": True})
    """The robot's final SLAM map (scored against the world, saved beside the recording)."""

    def as_dict(self) -> dict[str, Any]:
        return {f.name: copy.deepcopy(getattr(self, f.name)) for f in dataclasses.fields(self)
                if not f.metadata.get("internal")}


@dataclass(frozen=True, slots=True)
class Targets:
    """What the truth is checked against: points the robot must pass within ``tolerance_m``
    (event 1's corners, event 2's checkpoints), the pose it must end at (heading NaN: any), and
    for event 4 the box it must end in (then the end point is only for the error figure)."""

    visits: tuple[tuple[float, float], ...]
    end: tuple[float, float, float]
    tolerance_m: float
    region: tuple[float, float, float, float] | None = None
    visit_tolerance_m: float | None = None
    """How close a visit must come (default ``tolerance_m``)."""
    check_end: bool = True
    """Whether the final position must be within ``tolerance_m`` of ``end`` (event 2 asks
    only that every checkpoint be passed; ``end`` is then for the error figure)."""


class TruthScorer:
    """Keeps the true trajectory and the bump count of a simulated run, and scores an event's
    result against them. Reads only ``sim/true_pose`` and ``sim/bumps`` (and ``slam/pose``, to
    give SLAM's error against the truth over the run)."""

    def __init__(self, targets: Targets, footprint_radius: float = 0.1) -> None:
        self.targets = targets
        self.footprint_radius = footprint_radius
        self.history = PoseHistory(1 << 17)
        self.closest = [math.inf] * len(targets.visits)
        self.bumps = 0
        self.poses = 0
        self.slam: list[tuple[int, float, float]] = []
        """(stamp, x, y) of every SLAM pose, for the pose error over the run."""
        self._subs: tuple[Subscription[m.Pose], Subscription[m.Bump],
                          Subscription[m.Pose]] | None = None

    def add_pose(self, t: int, x: float, y: float, theta: float) -> None:
        self.history.add(t, Pose2(x, y, theta))
        self.poses += 1
        for i, (vx, vy) in enumerate(self.targets.visits):
            self.closest[i] = min(self.closest[i], math.hypot(x - vx, y - vy))

    def _drain(self) -> None:
        if self._subs is None:
            return
        truth, bumps, slam = self._subs
        for _, f in truth.drain():
            self.add_pose(f.t, f.x, f.y, f.theta)
        for _, b in bumps.drain():
            self.bumps = max(self.bumps, b.count)
        for _, f in slam.drain():
            self.slam.append((f.t, f.x, f.y))

    def task(self) -> Callable[[TaskContext], Coroutine[Any, Any, None]]:
        """The scorer's task: takes every truth frame as it comes."""

        async def run(ctx: TaskContext) -> None:
            self._subs = (ctx.bus.subscribe(TRUE_POSE, QueuePolicy.FIFO, 1024, name="scorer"),
                          ctx.bus.subscribe(BUMPS, QueuePolicy.FIFO, 64, name="scorer"),
                          ctx.bus.subscribe(SLAM_POSE, QueuePolicy.FIFO, 1024, name="scorer"))
            async for _ in ctx.clock.ticker(0.1):
                self._drain()

        return run

    def verdict(self, last: Pose2) -> tuple[bool, str]:
        """The truth's verdict on the run: every visit within tolerance, and the end reached."""
        tg = self.targets
        vt = tg.tolerance_m if tg.visit_tolerance_m is None else tg.visit_tolerance_m
        for i, d in enumerate(self.closest):
            if d > vt:
                vx, vy = tg.visits[i]
                return False, (f"the true path came no closer than {d:.3f} m to point {i + 1} "
                               f"({vx:.2f}, {vy:.2f})")
        if tg.region is not None:
            r = tg.region
            if not (r[0] <= last.x <= r[2] and r[1] <= last.y <= r[3]):
                return False, f"the true final position ({last.x:.2f}, {last.y:.2f}) is " \
                    f"outside the box {list(r)}"
            return True, ""
        ex, ey, _ = tg.end
        d = math.hypot(last.x - ex, last.y - ey)
        if tg.check_end and d > tg.tolerance_m:
            return False, f"the true final position is {d:.3f} m from ({ex:.2f}, {ey:.2f})"
        return True, ""

    def finish(self, score: Score, world: Any, number: int) -> None:
        """Add the truth figures to ``score`` (after the run). Without a single true pose
        (the truth topics were absent) the figures stay null."""
        self._drain()
        if self.poses == 0:
            return
        score.bumps = self.bumps
        latest = self.history.latest
        if latest is not None:
            last = latest[1]
            ex, ey, eth = self.targets.end
            score.final_position_error_m = round(math.hypot(last.x - ex, last.y - ey), 4)
            if not math.isnan(eth):
                score.final_heading_error_deg = round(
                    abs(math.degrees(wrap(last.theta - eth))), 3)
            ok, why = self.verdict(last)
            truth: dict[str, Any] = {"completed": ok, "reason": why}
            if self.targets.visits:
                truth["closest_approach_m"] = [round(c, 4) for c in self.closest]
            score.details["truth"] = truth
        errors = []
        for t, x, y, th in score.estimates:
            tp = self.history.at(t)
            errors.append(None if tp is None else (
                round(math.hypot(x - tp.x, y - tp.y), 4),
                round(abs(math.degrees(wrap(th - tp.theta))), 3)))
        convs = score.details.get("convergences")
        if errors and isinstance(convs, list) and len(convs) == len(errors):
            # Event 4: each convergence's estimate against the truth at its scan.
            for conv, err in zip(convs, errors, strict=True):
                if err is not None:
                    conv["error_m"], conv["heading_error_deg"] = err
            if errors[-1] is not None:
                score.details["localization_error_m"] = errors[-1][0]
                score.details["localization_heading_error_deg"] = errors[-1][1]
        if score.final_map is not None and number != 4:
            from mbotd.scoring import grid_of, map_scores

            grid = grid_of(score.final_map)
            score.map_precision, score.map_recall = map_scores(grid, world.grid)
            if number == 3:
                # Recall over every wall a complete exploration would have seen, not only
                # those near observed cells (which cannot tell a half-explored maze).
                sx, sy, _ = self.targets.end
                reach = reachable_free(world.grid, (sx, sy), self.footprint_radius)
                fig = exploration_figures(grid, world.grid, reach)
                score.explored_fraction = fig["explored_fraction"]
                score.details["seen_fraction"] = fig["seen_fraction"]
                score.details["explored_off_walls"] = fig["explored_off_walls"]
                score.details["map_recall_observed"] = score.map_recall
                score.map_recall = fig["recall_reachable"]
                for k in ("missing_unseen", "missing_beside_wall", "missing_elsewhere"):
                    score.details[k] = fig[k]
                score.details.update(self.slam_error())


    def slam_error(self) -> dict[str, float]:
        """SLAM's position error against the truth over the run (at each SLAM pose's stamp):
        ``slam_error_rms_m``, ``slam_error_max_m`` and when the largest was, ``_at_s`` from the
        first SLAM pose. Empty without SLAM poses inside the true trajectory."""
        errs: list[tuple[float, int]] = []
        for t, x, y in self.slam:
            tp = self.history.at(t)
            if tp is not None:
                errs.append((math.hypot(x - tp.x, y - tp.y), t))
        if not errs:
            return {}
        worst, at = max(errs)
        return {"slam_error_rms_m": round(math.sqrt(sum(e * e for e, _ in errs) / len(errs)), 4),
                "slam_error_max_m": round(worst, 4),
                "slam_error_max_at_s": round((at - self.slam[0][0]) / 1e9, 1)}


def targets_for(number: int, world: Any, params: Any) -> Targets:
    """The truth targets of event ``number`` in ``world`` with the ``[event]`` params."""
    tol = float(params.checkpoint_tolerance_m)
    sx, sy, sth = (float(v) for v in world.start)
    if number == 1:
        from mbotd.events.event1 import SquareLaps

        route = SquareLaps(Pose2(sx, sy, sth), params.square_side_m, params.laps,
                           params.end_correction_m).route()
        corners = tuple((float(x), float(y)) for x, y in route[1:5])
        # Path following rounds the corners by design (7 cm at the defaults): a corner is
        # passed within a quarter of the side, the end must be within the tolerance.
        return Targets(corners, (sx, sy, sth), tol, visit_tolerance_m=0.25 * params.square_side_m)
    if number == 2:
        from mbotd.events.event2 import Checkpoints

        cps = Checkpoints(list(world.checkpoints), tol, (sx, sy))
        return Targets(tuple(cps.points), cps.goal(len(cps) - 1), tol, check_end=False)
    if number == 3:
        return Targets((), (sx, sy, sth), tol)
    r = world.exit_region
    return Targets((), (0.5 * (r[0] + r[2]), 0.5 * (r[1] + r[3]), math.nan), tol,
                   (float(r[0]), float(r[1]), float(r[2]), float(r[3])))


def reachable_free(world: Any, start: tuple[float, float], footprint_radius: float) -> Any:
    """The world's free cells (its own grid) that the robot's footprint can reach from
    ``start``: the cells a disc of ``footprint_radius`` can be centred on, connected to the
    start's, grown by the footprint (and one cell, for the cells between the body and the
    wall). Truth-side: for scoring only."""
    import numpy as np

    from mbotd.planning.costmap import component_labels
    from mbotd.planning.distance_grid import obstacle_distance_grid

    res = world.resolution
    dist = obstacle_distance_grid(world.log_odds, res, True)
    centre = dist > footprint_radius
    labels = component_labels(np.where(centre, 1.0, np.inf))
    cx, cy = world.world_to_cell(start[0], start[1])
    if not world.in_grid(cx, cy) or labels[cy, cx] < 0:
        return np.zeros(world.log_odds.shape, dtype=bool)
    body = labels == labels[cy, cx]
    mark = np.where(body, np.int8(100), np.int8(-100)).astype(np.int8)
    near_body = obstacle_distance_grid(mark, res, False) <= footprint_radius + res
    return near_body & (world.log_odds < 0)


def exploration_figures(mapped: Any, world: Any, reachable: Any) -> dict[str, float | None]:
    """How much of the world's reachable free space (``reachable``, on the world's grid) the
    final map ``mapped`` covers.

    ``explored_fraction``: the share of those cells whose map cell is free; cells whose map
    cell holds a wall of the world (the map's coarser cell straddles the wall, so a correct
    map marks it occupied) are left out. ``seen_fraction``: the share the map has observed at
    all (free or occupied): what exploration reached, whatever the mapping made of it (a wall
    mapped a cell thick, within the one-cell tolerance of precision and recall, marks free
    floor occupied). ``explored_off_walls`` (diagnostic): ``explored_fraction`` over the cells
    whose map cell does not touch a world wall's. ``recall_reachable``: the share of the
    world's wall cells (on the map's grid) bordering that space that the map has as walls
    within one cell. ``missing_unseen``, ``missing_beside_wall``, ``missing_elsewhere``: the
    share of the cells counted that the map does not mark free because its cell is unknown,
    occupied and touching a world wall's cell (a wall drawn a cell thick, or a centimetre off),
    or occupied away from the walls (a wall mapped onto the floor: pose error beyond a cell);
    they add up to ``1 - explored_fraction``.
    """
    import numpy as np

    from mbotd.scoring import truth_on_grid

    ys, xs = np.nonzero(reachable)
    if len(xs) == 0:
        return {"explored_fraction": None, "seen_fraction": None, "explored_off_walls": None,
                "recall_reachable": None, "missing_unseen": None, "missing_beside_wall": None,
                "missing_elsewhere": None}
    wx = world.origin_x + (xs + 0.5) * world.resolution
    wy = world.origin_y + (ys + 0.5) * world.resolution
    mx = np.floor((wx - mapped.origin_x) / mapped.resolution).astype(np.int64)
    my = np.floor((wy - mapped.origin_y) / mapped.resolution).astype(np.int64)
    inside = (mx >= 0) & (mx < mapped.width) & (my >= 0) & (my < mapped.height)
    truth = truth_on_grid(world, mapped).log_odds > 0
    cells = np.zeros(len(xs), dtype=bool)
    cells[inside] = ~truth[my[inside], mx[inside]]
    free = np.zeros(len(xs), dtype=bool)
    free[inside] = mapped.log_odds[my[inside], mx[inside]] < 0
    known = np.zeros(len(xs), dtype=bool)
    known[inside] = mapped.log_odds[my[inside], mx[inside]] != 0
    n = int(cells.sum())
    fraction = float((free & cells).sum()) / n if n else None
    seen = float((known & cells).sum()) / n if n else None
    # Diagnostic: the same share away from the walls (map cells not touching a world wall's
    # cell): the cells beside a wall are the ones a pose or frame error of a centimetre turns
    # occupied when the walls lie on cell borders.
    inner = np.zeros(len(xs), dtype=bool)
    inner[inside] = ~_grow(truth)[my[inside], mx[inside]]
    occupied = cells & known & ~free
    shares = {"missing_unseen": (cells & ~known).sum(), "missing_beside_wall":
              (occupied & ~inner).sum(), "missing_elsewhere": (occupied & inner).sum()}
    n_in = int(inner.sum())
    off_walls = float((free & inner).sum()) / n_in if n_in else None
    space = np.zeros(mapped.log_odds.shape, dtype=bool)
    space[my[inside], mx[inside]] = True
    walls = truth & _grow(space)
    found = walls & _grow(mapped.log_odds > 0)
    n_w = int(walls.sum())
    return {"explored_fraction": None if fraction is None else round(fraction, 6),
            "seen_fraction": None if seen is None else round(seen, 6),
            "explored_off_walls": None if off_walls is None else round(off_walls, 6),
            "recall_reachable": round(float(found.sum()) / n_w, 6) if n_w else None,
            **{k: round(float(v) / n, 6) if n else None for k, v in shares.items()}}


def _grow(mask: Any) -> Any:
    """``mask`` grown by one cell (8-neighbourhood)."""
    import numpy as np

    p = np.pad(mask, 1)
    out = np.zeros_like(mask)
    h, w = mask.shape
    for dy in range(3):
        for dx in range(3):
            out |= p[dy:dy + h, dx:dx + w]
    return out
