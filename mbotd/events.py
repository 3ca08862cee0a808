"""The Botlab events, each one MAIN task on top of the full stack, and their score.

Event 1 drives the 1 m square four times while mapping; event 2 drives through the event-2
maze's checkpoints with SLAM running, planning each leg with A*. The score comes from the
simulator's ground truth (``sim/true_pose``, ``sim/bumps``: evaluation is the only reader of
``sim/`` topics) and the final SLAM map against the world map.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TextIO

import numpy as np

from mbotd import messages as m
from mbotd.bus import Policy
from mbotd.config import Config
from mbotd.errors import UserError
from mbotd.fusion import Pose2, compose, wrap
from mbotd.runtime import Policy as TaskPolicy
from mbotd.runtime import TaskContext, TaskSpec

EVENTS = {
    1: ("event1", "drive a 1 m square four times while mapping"),
    2: ("event2", "drive the maze through its checkpoints with SLAM, planning with A*"),
    3: ("event3", "explore an unknown maze until the map is complete, then return home"),
    4: ("event4", "kidnapped robot: localize in a known map and leave the maze"),
}


@dataclass
class Score:
    """What an event reports (the JSON keys of ``mbotd event --json``)."""

    event: int
    world: str
    seed: int
    completed: bool = False
    time_s: float = 0.0
    wall_s: float = 0.0
    bumps: int = 0
    laps: int | None = None
    checkpoints_reached: int | None = None
    checkpoints_total: int | None = None
    final_position_error_m: float | None = None
    final_heading_error_deg: float | None = None
    map_precision: float | None = None
    map_recall: float | None = None
    recording: str | None = None
    map_files: list[str] = field(default_factory=list)
    reason: str = ""
    details: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True, slots=True)
class EventParams:
    """The ``[event]`` config section."""

    time_limit_s: float = field(default=180.0, metadata={
        "help": "an event not finished by then is stopped and scored incomplete, s",
        "range": (1.0, 3600.0)})
    square_side_m: float = field(default=1.0, metadata={
        "help": "event 1: side of the square, m", "range": (0.2, 5.0)})
    laps: int = field(default=4, metadata={"help": "event 1: laps of the square",
                                           "range": (1, 100)})
    end_correction_m: float = field(default=0.01, metadata={
        "help": "event 1: drive back onto the start when the robot believes it ended farther "
        "from it than this, m", "range": (0.001, 1.0)})
    checkpoint_tolerance_m: float = field(default=0.1, metadata={
        "help": "event 2: a checkpoint counts as reached when the robot's true position comes "
        "this close, m", "range": (0.01, 1.0)})
    settle_s: float = field(default=1.0, metadata={
        "help": "time given to the drivers and SLAM before the robot moves, s",
        "range": (0.0, 30.0)})
    handoff_m: float = field(default=0.03, metadata={
        "help": "event 2: the next checkpoint's goal is given when this little path is left "
        "to the current one, so the robot does not stop at each (0: stop at each), m",
        "range": (0.0, 1.0)})
    event2_speed: float = field(default=0.6, metadata={
        "help": "event 2: path-following speed (motion.cruise_speed for this event), m/s",
        "range": (0.05, 2.0)})
    plan_retries: int = field(default=20, metadata={
        "help": "event 2: planning attempts per checkpoint before giving up",
        "range": (1, 1000)})
    explore_time_limit_s: float = field(default=600.0, metadata={
        "help": "event 3: exploring and returning home must end by then (a maze takes longer "
        "than events 1 and 2), s", "range": (1.0, 7200.0)})
    explore_speed: float = field(default=0.5, metadata={
        "help": "event 3: path-following speed (motion.cruise_speed for this event), m/s",
        "range": (0.05, 2.0)})
    frontier_min_m: float = field(default=0.25, metadata={
        "help": "event 3: frontiers shorter than this are ignored (unseen specks between "
        "beams; narrower than the robot's clearance anyway), m", "range": (0.0, 5.0)})
    frontier_reach_m: float = field(default=0.4, metadata={
        "help": "event 3: a goal serves a frontier within this distance of it through free "
        "space, m", "range": (0.05, 5.0)})
    explore_replan_s: float = field(default=1.0, metadata={
        "help": "event 3: how often the frontiers are looked at again while driving to one; "
        "the goal changes when its frontier has been seen, s", "range": (0.1, 60.0)})
    kidnap_seed: int = field(default=-1, metadata={
        "help": "event 4: -1 puts the robot at the world's start pose; N >= 0 at a pose drawn "
        "from seed N in the world's kidnap region (uniform position at least "
        "event.kidnap_clearance_m from the walls, uniform heading)", "range": (-1, 2**31 - 1)})
    kidnap_clearance_m: float = field(default=0.15, metadata={
        "help": "event 4: least distance from a drawn kidnap pose to the nearest wall, m",
        "range": (0.05, 1.0)})
    converge_mass: float = field(default=0.95, metadata={
        "help": "event 4: converged needs the dominant cluster to hold at least this share of "
        "the weight", "range": (0.5, 1.0)})
    converge_std_m: float = field(default=0.05, metadata={
        "help": "event 4: converged needs the whole cloud's std of x and of y at most this, m",
        "range": (0.005, 1.0)})
    converge_std_deg: float = field(default=5.0, metadata={
        "help": "event 4: converged needs the cloud's heading std at most this, deg",
        "range": (0.5, 90.0)})
    converge_match: float = field(default=2.0, metadata={
        "help": "event 4: converged needs the scan's mean per-beam log-likelihood (status/slam "
        "match; 2.67 is a perfect fit with the default sensor model) at least this",
        "range": (-100.0, 100.0)})
    converge_scans: int = field(default=8, metadata={
        "help": "event 4: weighed scans in a row that must all pass before the estimate is "
        "trusted", "range": (1, 100)})
    lost_match: float = field(default=1.0, metadata={
        "help": "event 4: a confident cloud whose match averaged over event.lost_scans scans "
        "falls below this is in the wrong place (global relocalization)",
        "range": (-100.0, 100.0)})
    lost_scans: int = field(default=10, metadata={
        "help": "event 4: how many weighed scans that average is taken over", "range": (1, 100)})
    wander_step_m: float = field(default=0.4, metadata={
        "help": "event 4: longest drive of one move while not localized, m",
        "range": (0.05, 5.0)})
    wander_clearance_m: float = field(default=0.1, metadata={
        "help": "event 4: margin beyond the footprint kept to every lidar return on a move "
        "while not localized, m", "range": (0.0, 1.0)})
    event4_speed: float = field(default=0.4, metadata={
        "help": "event 4: path-following speed (motion.cruise_speed for this event), m/s",
        "range": (0.05, 2.0)})
    event4_robot_radius: float = field(default=0.16, metadata={
        "help": "event 4: planning.robot_radius for this event: the given map's walls are "
        "exact, so the planner keeps the footprint 6 cm off them, m", "range": (0.0, 2.0)})
    stall_s: float = field(default=4.0, metadata={
        "help": "event 4: a move, or the path to the exit, that makes no progress for this "
        "long is given up (on the way out: the estimate is distrusted), s",
        "range": (0.5, 60.0)})


class _Watch:
    """Ground truth, bumps and the motion/planner status, as the event sees them."""

    def __init__(self, ctx: TaskContext) -> None:
        bus = ctx.bus
        self.truth_sub = bus.subscribe("sim/true_pose", Policy.KEEP_LATEST, name="event")
        self.bumps_sub = bus.subscribe("sim/bumps", Policy.FIFO, 64, name="event")
        self.motion = bus.subscribe("status/motion", Policy.FIFO, 256, name="event")
        self.planner = bus.subscribe("status/planner", Policy.FIFO, 64, name="event")
        self.maps = bus.subscribe("slam/map", Policy.KEEP_LATEST, name="event")
        self.slam = bus.subscribe("slam/pose", Policy.KEEP_LATEST, name="event")
        self.truth: m.Pose | None = None
        self.bumps = 0
        self.last_map: m.GridMap | None = None
        self.slam_pose: m.Pose | None = None

    def poll(self) -> None:
        t = self.truth_sub.get_nowait()
        if isinstance(t, m.Pose):
            self.truth = t
        for _, b in self.bumps_sub.drain():
            if isinstance(b, m.Bump):
                self.bumps = max(self.bumps, b.count)
        mp = self.maps.get_nowait()
        if isinstance(mp, m.GridMap):
            self.last_map = mp
        sp = self.slam.get_nowait()
        if isinstance(sp, m.Pose):
            self.slam_pose = sp

    def true_pose(self) -> Pose2 | None:
        return None if self.truth is None else Pose2(self.truth.x, self.truth.y, self.truth.theta)


async def _wait_arrival(ctx: TaskContext, watch: _Watch, goal_seq: int, deadline_ns: int,
                        on_status: Callable[[m.Status], None] | None = None,
                        on_tick: Callable[[], None] | None = None,
                        handoff_m: float = 0.0) -> str:
    """Wait until motion reports arrival for ``goal_seq``: 'arrived', 'failed' (no path, or
    motion gave the path up after repeated stalls) or 'timeout'.

    With ``handoff_m`` > 0, 'arrived' already when the path left to drive is that short (the
    caller hands the next goal over without stopping).
    """
    async for _ in ctx.clock.ticker(0.02):
        watch.poll()
        if on_tick is not None:
            on_tick()
        for _, s in watch.planner.drain():
            if (isinstance(s, m.Status) and s.level == "error"
                    and s.data.get("goal_seq") == goal_seq):
                return "failed"
        for _, s in watch.motion.drain():
            if not isinstance(s, m.Status):
                continue
            if on_status is not None:
                on_status(s)
            if s.data.get("goal_seq") != goal_seq:
                continue
            if s.data.get("state") == "arrived":
                return "arrived"
            if s.data.get("state") == "stuck":
                return "failed"
            remaining = s.data.get("remaining_m")
            if (handoff_m > 0 and s.data.get("state") == "following"
                    and isinstance(remaining, float) and remaining <= handoff_m):
                return "arrived"
        if ctx.clock.now_ns() >= deadline_ns:
            return "timeout"
    return "timeout"


async def _settle(ctx: TaskContext, watch: _Watch, seconds: float) -> None:
    """Let the drivers connect and SLAM take its first scans before moving."""
    end = ctx.clock.now_ns() + int(seconds * 1e9)
    async for _ in ctx.clock.ticker(0.05):
        watch.poll()
        if ctx.clock.now_ns() >= end and watch.slam_pose is not None:
            return
        if ctx.clock.now_ns() >= end + int(10e9):
            raise RuntimeError("no SLAM pose 10 s after start: are the lidar and Pico up?")


def _progress(out: TextIO | None, text: str) -> None:
    if out is not None:
        out.write(text + "\n")
        out.flush()


def event1_task(score: Score, params: EventParams, start: Pose2,
                out: TextIO | None) -> Callable[[TaskContext], Any]:
    """Four laps of the square to the robot's left, then back to the start heading."""

    async def run(ctx: TaskContext) -> Score:
        watch = _Watch(ctx)
        await _settle(ctx, watch, params.settle_s)
        side = params.square_side_m
        corners = [(side, 0.0), (side, side), (0.0, side), (0.0, 0.0)]
        pts = [(start.x, start.y)]
        for _ in range(params.laps):
            for cx, cy in corners:
                p = compose(start, Pose2(cx, cy, 0.0))
                pts.append((p.x, p.y))
        arr = np.array(pts, dtype=np.float64)
        t0 = ctx.clock.now_ns()
        ctx.publish("plan/path", m.Path(t0, 0, arr[:, 0].copy(), arr[:, 1].copy(),
                                        start.theta, 0))
        _progress(out, f"event 1: driving {params.laps} laps of a {side:g} m square")
        laps_done = 0

        def on_status(s: m.Status) -> None:
            nonlocal laps_done
            seg = s.data.get("segment")
            if isinstance(seg, int) and s.data.get("goal_seq") == 0:
                done = min(params.laps, seg // 4)
                if done > laps_done:
                    laps_done = done
                    _progress(out, f"  lap {laps_done} done at "
                                   f"{(ctx.clock.now_ns() - t0) / 1e9:.1f} s")

        deadline = t0 + int(params.time_limit_s * 1e9)
        result = await _wait_arrival(ctx, watch, 0, deadline, on_status)
        # The turn in place to the start heading can slide the robot (wheel slip): if it now
        # believes it is off the start, drive back onto it and turn again (a smaller turn).
        goal_seq = 1
        for _ in range(2):
            here = watch.slam_pose
            if result != "arrived" or here is None:
                break
            if math.hypot(here.x - start.x, here.y - start.y) <= params.end_correction_m:
                break
            back = np.array([[here.x, here.y], [start.x, start.y]], dtype=np.float64)
            ctx.publish("plan/path", m.Path(ctx.clock.now_ns(), goal_seq, back[:, 0].copy(),
                                            back[:, 1].copy(), start.theta, goal_seq))
            result = await _wait_arrival(ctx, watch, goal_seq, deadline)
            goal_seq += 1
        score.time_s = round((ctx.clock.now_ns() - t0) / 1e9, 3)
        score.completed = result == "arrived"
        score.laps = params.laps if score.completed else laps_done
        if score.completed:
            _progress(out, f"  lap {params.laps} done at {score.time_s:.1f} s")
        score.reason = "" if score.completed else f"stopped: {result}"
        _final(score, watch, start.x, start.y, start.theta)
        return score

    return run


def event2_task(score: Score, params: EventParams, checkpoints: list[tuple[float, float]],
                out: TextIO | None) -> Callable[[TaskContext], Any]:
    """Each checkpoint in turn: a goal to the planner, then wait for motion's arrival."""

    async def run(ctx: TaskContext) -> Score:
        watch = _Watch(ctx)
        await _settle(ctx, watch, params.settle_s)
        t0 = ctx.clock.now_ns()
        deadline = t0 + int(params.time_limit_s * 1e9)
        reached = 0
        closest = [math.inf] * len(checkpoints)
        score.checkpoints_total = len(checkpoints)

        def track() -> None:
            tp = watch.true_pose()
            if tp is None:
                return
            for i, (cx, cy) in enumerate(checkpoints):
                closest[i] = min(closest[i], math.hypot(tp.x - cx, tp.y - cy))

        final_theta = math.nan
        prev = watch.true_pose() or Pose2(0.0, 0.0, 0.0)
        seq = 0
        failed = ""
        for i, (cx, cy) in enumerate(checkpoints):
            last = i == len(checkpoints) - 1
            px, py = (prev.x, prev.y) if i == 0 else checkpoints[i - 1]
            final_theta = math.atan2(cy - py, cx - px) if last else math.nan
            outcome = "failed"
            for _attempt in range(params.plan_retries):
                ctx.publish("plan/goal", m.Goal(ctx.clock.now_ns(), seq, cx, cy, final_theta))
                outcome = await _wait_arrival(
                    ctx, watch, seq, deadline, on_tick=track,
                    handoff_m=0.0 if last else params.handoff_m)
                seq += 1
                if outcome != "failed":
                    break
                await ctx.clock.sleep(0.5)
            track()
            if outcome != "arrived":
                failed = f"checkpoint {i + 1}: {outcome}"
                break
            if closest[i] <= params.checkpoint_tolerance_m:
                reached += 1
            _progress(out, f"  checkpoint {i + 1}/{len(checkpoints)} at "
                           f"{(ctx.clock.now_ns() - t0) / 1e9:.1f} s "
                           f"(closest {closest[i] * 100:.1f} cm)")
        score.time_s = round((ctx.clock.now_ns() - t0) / 1e9, 3)
        score.checkpoints_reached = reached
        score.completed = not failed and reached == len(checkpoints)
        score.reason = failed or ("" if score.completed else "a checkpoint was missed")
        score.details["closest_approach_m"] = [round(c, 4) for c in closest]
        cx, cy = checkpoints[-1]
        _final(score, watch, cx, cy, final_theta)
        return score

    return run


class _Frontiers:
    """The exploration core over the latest SLAM map, as the event task calls it.

    Frontiers the robot gave up on (it stood by one twice, from two places, and it was still
    there: it cannot be seen from where the robot can go) are remembered by their cells and
    ignored from then on; goals the planner failed to reach are excluded (0.15 m around them).
    """

    def __init__(self, params: EventParams, planning: Any) -> None:
        self.params = params
        self.planning = planning
        self.exclude: list[tuple[float, float]] = []
        self.abandoned: set[int] = set()
        self.suspect: set[int] = set()
        """Cells of frontiers that stayed once after an arrival (given up the second time)."""
        self.given_up = 0

    def _frontiers(self, g: Any) -> list[Any]:
        from mbotd.planning.frontiers import find_frontiers

        p = self.params
        fr = find_frontiers(g.log_odds, g.origin_x, g.origin_y, g.resolution,
                            min_cells=max(1, int(math.ceil(p.frontier_min_m / g.resolution))))
        if not self.abandoned:
            return fr
        keep = []
        for f in fr:
            cells = f.ys.astype(np.int64) * g.width + f.xs
            gone = sum(1 for c in cells.tolist() if c in self.abandoned)
            if gone * 2 < f.size:
                keep.append(f)
        return keep

    def look(self, mp: m.GridMap, x: float, y: float) -> tuple[Any, int, Any]:
        """(goal or None, frontiers found, (grid, frontiers, reach map)) on map ``mp`` from the
        robot at (x, y)."""
        from mbotd.evaluation import grid_of
        from mbotd.planning.costmap import CostMap
        from mbotd.planning.frontiers import exploration_goal, frontier_reach

        g = grid_of(mp)
        p = self.params
        fr = self._frontiers(g)
        cmap = CostMap.build(g, self.planning)
        goal = exploration_goal(cmap, (x, y), fr, p.frontier_reach_m, exclude=self.exclude,
                                exclude_radius_m=0.15)
        reach = frontier_reach(g.log_odds, fr, p.frontier_reach_m, g.resolution)
        return goal, len(fr), (g, fr, reach)

    @staticmethod
    def served(view: Any, x: float, y: float) -> int:
        """Index of the frontier a goal at (x, y) serves on that view of the map, -1 if none."""
        g, _, owner = view
        cx, cy = g.world_to_cell(x, y)
        return int(owner[cy, cx]) if g.in_grid(cx, cy) else -1

    @staticmethod
    def cells(view: Any, k: int) -> set[int]:
        """Flat cell indices of frontier ``k`` of a view."""
        g, fr, _ = view
        f = fr[k]
        return set((f.ys.astype(np.int64) * g.width + f.xs).tolist())

    def arrived(self, view: Any, x: float, y: float, target: set[int]) -> None:
        """After arriving at a goal at (x, y) chosen for the frontier ``target`` (its cells
        then): if the frontier the goal serves now is still that one (at least half of the
        smaller of the two in common; arriving often reveals a corridor whose new frontier the
        goal then serves, and that one is left alone), it was not seen from here. The first
        time, the goal is excluded so the next one looks from elsewhere; the second time, the
        frontier is given up for the rest of the run."""
        k = self.served(view, x, y)
        if k < 0:
            return
        now = self.cells(view, k)
        if len(now & target) * 2 < min(len(now), len(target)):
            return
        if len(now & self.suspect) * 2 >= min(len(now), len(self.suspect) or 1):
            self.abandoned.update(now)
            self.suspect -= now
            self.given_up += 1
        else:
            self.suspect |= now
            self.exclude.append((x, y))


def event3_task(score: Score, params: EventParams, home: Pose2, planning: Any,
                out: TextIO | None) -> Callable[[TaskContext], Any]:
    """Frontier exploration of an unknown maze until no frontier is left, then home."""

    async def run(ctx: TaskContext) -> Score:
        watch = _Watch(ctx)
        await _settle(ctx, watch, params.settle_s)
        t0 = ctx.clock.now_ns()
        deadline = t0 + int(params.explore_time_limit_s * 1e9)
        core = _Frontiers(params, planning)
        seq = 0
        legs = 0
        failed = ""
        explored = False

        async def look() -> tuple[Any, int, Any]:
            watch.poll()
            mp, sp = watch.last_map, watch.slam_pose
            assert mp is not None and sp is not None
            return await ctx.clock.run_blocking(ctx.executor, core.look, mp, sp.x, sp.y)

        _progress(out, "event 3: exploring")
        confirming = False
        excluded = 0
        while ctx.clock.now_ns() < deadline:
            goal, n_frontiers, chosen_on = await look()
            if goal is None and not confirming:
                # Before calling the map complete: a fresh map, and the goals that failed
                # (often only against a map a scan newer than the one they were chosen on)
                # allowed again. Frontiers given up stay given up.
                confirming = True
                core.exclude.clear()
                await ctx.clock.sleep(params.explore_replan_s)
                continue
            if goal is None:
                explored = True
                _progress(out, f"  explored at {(ctx.clock.now_ns() - t0) / 1e9:.1f} s "
                               f"({legs} legs, {n_frontiers} frontiers left unreachable)")
                break
            confirming = False
            target = core.cells(chosen_on, goal.frontier)
            ctx.publish("plan/goal", m.Goal(ctx.clock.now_ns(), seq, goal.x, goal.y, math.nan))
            legs += 1
            outcome = "timeout"
            next_look = ctx.clock.now_ns() + int(params.explore_replan_s * 1e9)
            while True:
                outcome = await _wait_arrival(ctx, watch, seq, min(next_look, deadline))
                if outcome != "timeout" or ctx.clock.now_ns() >= deadline:
                    break
                # Still driving: has the frontier this goal serves been seen meanwhile?
                _, _, view = await look()
                if core.served(view, goal.x, goal.y) < 0:
                    outcome = "seen"
                    break
                next_look = ctx.clock.now_ns() + int(params.explore_replan_s * 1e9)
            if outcome == "failed":
                core.exclude.append((goal.x, goal.y))
                excluded += 1
                await ctx.clock.sleep(0.5)
            elif outcome == "arrived":
                # Arriving must reveal the frontier; if it is still there, look from elsewhere
                # next time, and give it up if a second arrival does not reveal it either.
                await ctx.clock.sleep(0.5)
                _, _, view = await look()
                core.arrived(view, goal.x, goal.y, target)
            seq += 1
        result = "timeout"
        if explored:
            ctx.publish("plan/goal", m.Goal(ctx.clock.now_ns(), seq, home.x, home.y,
                                            home.theta))
            for _attempt in range(params.plan_retries):
                result = await _wait_arrival(ctx, watch, seq, deadline)
                if result != "failed":
                    break
                await ctx.clock.sleep(0.5)
                seq += 1
                ctx.publish("plan/goal", m.Goal(ctx.clock.now_ns(), seq, home.x, home.y,
                                                home.theta))
            if result == "arrived":
                _progress(out, f"  home at {(ctx.clock.now_ns() - t0) / 1e9:.1f} s")
            else:
                failed = f"returning home: {result}"
        else:
            failed = "exploration not finished in time"
        score.time_s = round((ctx.clock.now_ns() - t0) / 1e9, 3)
        score.completed = explored and result == "arrived"
        score.reason = failed
        score.details["legs"] = legs
        score.details["excluded_goals"] = excluded
        score.details["frontiers_given_up"] = core.given_up
        _final(score, watch, home.x, home.y, home.theta)
        return score

    return run


class _Kidnapped:
    """Event 4's view of the stack: the pose motion drives from (odometry corrected by SLAM, as
    :class:`~mbotd.tasks.motion.PoseTracker` keeps it), the latest scan, SLAM's reports, and
    ground truth kept for the score alone."""

    def __init__(self, ctx: TaskContext, criteria: Any) -> None:
        from mbotd.fusion import PoseHistory
        from mbotd.kidnap import Monitor
        from mbotd.tasks.motion import PoseTracker

        bus = ctx.bus
        self.ctx = ctx
        self.odom_sub = bus.subscribe("odom", Policy.FIFO, 256, name="event4/odom")
        self.pose_sub = bus.subscribe("slam/pose", Policy.FIFO, 64, name="event4/slam")
        self.scan_sub = bus.subscribe("lidar/scan", Policy.KEEP_LATEST, name="event4/scan")
        self.status_sub = bus.subscribe("status/slam", Policy.FIFO, 64, name="event4/status")
        self.truth_sub = bus.subscribe("sim/true_pose", Policy.FIFO, 256, name="event4/truth")
        self.tracker = PoseTracker("auto")
        self.truth = PoseHistory(1024)  # scoring only: never steers
        self.estimates: dict[int, m.Pose] = {}
        self.scan: m.Scan | None = None
        self.odom: m.Odometry | None = None
        self.monitor = Monitor(criteria)
        self.last_status: m.Status | None = None

    def poll(self) -> list[m.Status]:
        """Take every new frame; returns the new ``status/slam`` reports, oldest first."""
        for _, f in self.odom_sub.drain():
            if isinstance(f, m.Odometry):
                self.tracker.add_odom(f)
                self.odom = f
        for _, f in self.pose_sub.drain():
            if isinstance(f, m.Pose):
                self.tracker.add_slam(f)
                self.estimates[f.t] = f
        while len(self.estimates) > 32:
            del self.estimates[min(self.estimates)]
        sc = self.scan_sub.get_nowait()
        if isinstance(sc, m.Scan):
            self.scan = sc
        for _, f in self.truth_sub.drain():
            if isinstance(f, m.Pose):
                self.truth.add(f.t, Pose2(f.x, f.y, f.theta))
        out = [s for _, s in self.status_sub.drain() if isinstance(s, m.Status)]
        if out:
            self.last_status = out[-1]
        return out

    def still(self) -> bool:
        """Odometry says the robot is at rest."""
        f = self.odom
        return f is not None and abs(f.v) < 0.005 and abs(f.omega) < 0.02

    def odom_pose(self) -> Pose2 | None:
        latest = self.tracker.odom.latest
        return None if latest is None else latest[1]

    def error_at(self, t: int) -> tuple[float, float] | None:
        """(position m, heading deg) error of SLAM's estimate at ``t`` against ground truth."""
        est, tp = self.estimates.get(t), self.truth.at(t)
        if est is None or tp is None:
            return None
        return (math.hypot(est.x - tp.x, est.y - tp.y),
                abs(math.degrees(wrap(est.theta - tp.theta))))


def event4_task(score: Score, params: EventParams, exit_region: tuple[float, float, float, float],
                out: TextIO | None, wrong_estimate: Pose2 | None = None,
                ) -> Callable[[TaskContext], Any]:
    """Localize globally in the known map, moving by the lidar alone until the cloud has
    converged, then plan to the exit; relocalize globally when the estimate proves wrong (the
    scans stop fitting, no path, or no progress).

    ``wrong_estimate`` (tests): once settled, SLAM is asked to put its cloud there, as if it
    had converged on a look-alike place, so that the recovery is exercised.
    """
    from mbotd.kidnap import Criteria, choose_move

    crit = Criteria(min_cluster_mass=params.converge_mass, max_std_xy=params.converge_std_m,
                    max_std_theta=math.radians(params.converge_std_deg),
                    min_match=params.converge_match, scans=params.converge_scans,
                    lost_match=params.lost_match, lost_scans=params.lost_scans)
    gx = 0.5 * (exit_region[0] + exit_region[2])
    gy = 0.5 * (exit_region[1] + exit_region[3])
    stall_ns = int(params.stall_s * 1e9)

    async def run(ctx: TaskContext) -> Score:
        watch = _Watch(ctx)
        k = _Kidnapped(ctx, crit)
        footprint = float(ctx.config.robot.footprint_radius)
        await _settle(ctx, watch, params.settle_s)
        t0 = ctx.clock.now_ns()
        deadline = t0 + int(params.time_limit_s * 1e9)
        seq = 0
        requests = 0  # slam/relocalize frames sent (SLAM counts them in status/slam)
        relocalizations = 0  # of them, the global ones this task decided on
        convergences: list[dict[str, Any]] = []
        moves = 0
        back: float | None = None  # odometry heading pointing back along the last move

        def elapsed() -> float:
            return round((ctx.clock.now_ns() - t0) / 1e9, 3)

        def request(x: float, y: float, theta: float) -> None:
            nonlocal requests
            ctx.publish("slam/relocalize", m.Pose(ctx.clock.now_ns(), requests, x, y, theta, -1))
            requests += 1
            k.monitor.reset()

        def path_to(target: tuple[float, float]) -> None:
            """A one-point path to an odometry-frame point, put in the frame motion drives in
            (SLAM's offset applied to odometry, as motion does): however the estimate jumps
            while the cloud converges, the robot heads for the same physical point."""
            offset = k.tracker.offset.offset or Pose2(0.0, 0.0, 0.0)
            tx, ty, _ = compose(offset, Pose2(target[0], target[1], 0.0))
            ctx.publish("plan/path", m.Path(ctx.clock.now_ns(), seq, np.array([tx]),
                                            np.array([ty]), math.nan, seq))

        def stop() -> None:
            ctx.publish("plan/path", m.Path(ctx.clock.now_ns(), seq, np.empty(0), np.empty(0),
                                            math.nan, seq))

        def relocalize(why: str) -> None:
            nonlocal relocalizations
            stop()
            request(math.nan, math.nan, math.nan)
            relocalizations += 1
            _progress(out, f"  {elapsed():.1f} s: {why}; localizing globally again")

        def judge() -> str:
            """Feed the new SLAM reports to the monitor: 'converged', 'lost' or ''."""
            verdict = ""
            for s in k.poll():
                if int(s.data.get("relocalizations", requests)) < requests:
                    continue  # a scan weighed before the last request took effect
                k.monitor.add(s.data)
                if k.monitor.converged:
                    verdict = "converged"
                elif k.monitor.lost:
                    verdict = "lost"
            return verdict

        def motion_states(goal_seq: int) -> list[m.Status]:
            return [st for _, st in watch.motion.drain()
                    if isinstance(st, m.Status) and st.data.get("goal_seq") == goal_seq]

        async def at_rest() -> str:
            """Until the robot is still and a whole scan has been taken since (a scan taken
            while it moved is skewed, and an older one shows where it was), or the cloud
            converges meanwhile: 'converged' or ''."""
            rest: int | None = None
            async for _ in ctx.clock.ticker(0.02):
                verdict = judge()
                if verdict == "converged":
                    return verdict
                if verdict == "lost":
                    relocalize("the cloud settled on a place the scans do not fit")
                if not k.still():
                    rest = None
                elif rest is None:
                    rest = ctx.clock.now_ns()
                sc = k.scan
                if rest is not None and sc is not None and len(sc.times) > 0 \
                        and int(sc.times[0]) >= rest:
                    return ""
                if ctx.clock.now_ns() >= deadline:
                    return ""
            return ""

        async def explore() -> str:
            """Moves chosen from the scan until the cloud converges: 'converged' or 'timeout'."""
            nonlocal seq, moves, back
            while ctx.clock.now_ns() < deadline:
                if await at_rest() == "converged":
                    return "converged"
                od = k.odom_pose()
                if k.scan is None or od is None:
                    continue
                mv = choose_move(k.scan.ranges, k.scan.angles, footprint_radius=footprint,
                                 clearance=params.wander_clearance_m,
                                 step=params.wander_step_m, min_step=0.05,
                                 back=None if back is None else wrap(back - od.theta))
                heading = wrap(od.theta + mv.heading)
                # Nowhere to go: turn to the most open direction and look again.
                dist = mv.distance if mv.distance > 0 else 0.3
                target = (od.x + dist * math.cos(heading), od.y + dist * math.sin(heading))
                seq += 1
                moves += 1
                path_to(target)
                sent = k.tracker.offset.offset
                end = ctx.clock.now_ns() + stall_ns + int(dist / params.event4_speed * 1e9)
                blocked: int | None = None
                async for now in ctx.clock.ticker(0.02):
                    verdict = judge()
                    if verdict == "converged":
                        stop()
                        return verdict
                    if verdict == "lost":
                        relocalize("the cloud settled on a place the scans do not fit")
                        break
                    if k.tracker.offset.offset != sent:
                        sent = k.tracker.offset.offset
                        path_to(target)
                    done = False
                    for st in motion_states(seq):
                        state = st.data.get("state")
                        done = done or state == "arrived"
                        blocked = (blocked or now) if state == "blocked" else None
                    here = k.odom_pose()
                    if mv.distance == 0 and here is not None:
                        done = done or abs(wrap(heading - here.theta)) < math.radians(20)
                    if blocked is not None and now - blocked > 500_000_000:
                        done = True
                    if done or now >= end or now >= deadline:
                        break
                stop()
                if mv.distance > 0:
                    back = wrap(heading + math.pi)
            return "timeout"

        async def leave() -> str:
            """Plan to the exit and follow: 'arrived', 'failed', 'lost', 'stalled', 'timeout'."""
            nonlocal seq
            outcome = "failed"
            for _attempt in range(2):
                seq += 1
                ctx.publish("plan/goal", m.Goal(ctx.clock.now_ns(), seq, gx, gy, math.nan))
                best = math.inf
                progress_t = ctx.clock.now_ns()
                outcome = ""
                async for now in ctx.clock.ticker(0.02):
                    if judge() == "lost":
                        outcome = "lost"
                    for _, st in watch.planner.drain():
                        if (isinstance(st, m.Status) and st.level == "error"
                                and st.data.get("goal_seq") == seq):
                            outcome = outcome or "failed"
                    for st in motion_states(seq):
                        if st.data.get("state") == "arrived":
                            outcome = outcome or "arrived"
                        left = st.data.get("remaining_m")
                        if isinstance(left, float) and left < best - 0.05:
                            best, progress_t = left, now
                    if now - progress_t > stall_ns:
                        outcome = outcome or "stalled"
                    if now >= deadline:
                        outcome = outcome or "timeout"
                    if outcome:
                        break
                if outcome != "failed":
                    return outcome
                await ctx.clock.sleep(0.5)
            return outcome

        if wrong_estimate is not None:
            request(wrong_estimate.x, wrong_estimate.y, wrong_estimate.theta)
        _progress(out, "event 4: localizing in the known map")
        result = "timeout"
        while ctx.clock.now_ns() < deadline:
            result = await explore()
            if result != "converged":
                break
            st = k.last_status
            err = k.error_at(st.t) if st is not None else None
            conv: dict[str, Any] = {"t_s": elapsed(), "moves": moves}
            if err is not None:
                conv["error_m"] = round(err[0], 4)
                conv["heading_error_deg"] = round(err[1], 3)
            convergences.append(conv)
            _progress(out, f"  converged at {conv['t_s']:.1f} s after {moves} moves"
                           + (f" ({err[0] * 100:.1f} cm, {err[1]:.1f} deg off)" if err else ""))
            result = await leave()
            if result == "arrived":
                _progress(out, f"  at the exit at {elapsed():.1f} s")
            if result in ("arrived", "timeout"):
                break
            relocalize({"failed": "no path to the exit from the estimate",
                        "lost": "the scans stopped fitting the map",
                        "stalled": "no progress towards the exit"}[result])
        stop()
        watch.poll()
        score.time_s = elapsed()
        tp = watch.true_pose()
        inside = tp is not None and exit_region[0] <= tp.x <= exit_region[2] \
            and exit_region[1] <= tp.y <= exit_region[3]
        score.completed = result == "arrived" and inside
        score.reason = "" if score.completed else (
            f"stopped: {result}" if result != "arrived" else "arrived outside the exit region")
        score.bumps = watch.bumps
        if tp is not None:
            score.final_position_error_m = round(math.hypot(tp.x - gx, tp.y - gy), 4)
        last = convergences[-1] if convergences else {}
        score.details.update({
            "localized_s": last.get("t_s"),
            "localization_error_m": last.get("error_m"),
            "localization_heading_error_deg": last.get("heading_error_deg"),
            "relocalizations": relocalizations,
            "convergences": convergences,
            "moves": moves,
        })
        return score

    return run


def _final(score: Score, watch: _Watch, x: float, y: float, theta: float) -> None:
    watch.poll()
    score.bumps = watch.bumps
    tp = watch.true_pose()
    if tp is not None:
        score.final_position_error_m = round(math.hypot(tp.x - x, tp.y - y), 4)
        if not math.isnan(theta):
            score.final_heading_error_deg = round(abs(math.degrees(wrap(tp.theta - theta))), 3)
    if watch.last_map is not None:
        score.details["final_map"] = watch.last_map


EventTask = Callable[[Score, Config, Any, "TextIO | None"], Callable[[TaskContext], Any]]
"""Builds an event's MAIN task from its score, the event's config, the world and the progress
stream."""

EVENT_TASKS: dict[int, EventTask] = {
    1: lambda score, cfg, w, out: event1_task(score, cfg.event, Pose2(*w.start), out),
    2: lambda score, cfg, w, out: event2_task(score, cfg.event, list(w.checkpoints), out),
    3: lambda score, cfg, w, out: event3_task(score, cfg.event, Pose2(*w.start),
                                              cfg.planning.params(), out),
    4: lambda score, cfg, w, out: event4_task(score, cfg.event, w.exit_region, out),
}
AVAILABLE = tuple(sorted(EVENT_TASKS))


def event_config(config: Config, number: int, world: str | None) -> tuple[Config, Any]:
    """The config an event runs with: its world, SLAM started at the world's start pose."""
    from mbotd.sim.world import load_world

    if number not in EVENTS:
        raise UserError(f"--number {number}: Botlab events are 1, 2, 3 and 4")
    if number not in AVAILABLE:
        raise UserError(f"event {number} ({EVENTS[number][1]}) is not yet available in this "
                        f"version of mbotd; events {', '.join(map(str, AVAILABLE))} are")
    name = world or EVENTS[number][0]
    w = load_world(name, config.robot.footprint_radius)
    if number == 2 and not w.checkpoints:
        raise UserError(f"world {name!r} has no checkpoints: event 2 needs a world with a "
                        "'checkpoints' list")
    from mbotd.graph import world_ref

    run = dataclasses.replace(config.run, world=world_ref(w))
    slam = dataclasses.replace(config.slam, initial_pose=tuple(float(v) for v in w.start))
    cfg = config.replace("run", run).replace("slam", slam)
    if number == 2:
        motion = dataclasses.replace(cfg.motion, cruise_speed=cfg.event.event2_speed)
        cfg = cfg.replace("motion", motion)
    if number == 3:
        motion = dataclasses.replace(cfg.motion, cruise_speed=cfg.event.explore_speed)
        cfg = cfg.replace("motion", motion)
    if number == 4:
        return _event4_config(config, cfg, w, name)
    return cfg, w


def _event4_config(config: Config, cfg: Config, w: Any, name: str) -> tuple[Config, Any]:
    """Event 4: SLAM localizes globally in the world's own map and is never told the start
    pose (``slam.initial_pose`` stays the user's); the simulator puts the robot at the world's
    start, or at a pose drawn from ``event.kidnap_seed`` in the kidnap region."""
    from mbotd.kidnap import kidnap_pose

    if w.exit_region is None:
        raise UserError(f"world {name!r} has no exit region: event 4 needs a world with an "
                        "'exit' box [xmin, ymin, xmax, ymax]")
    params: EventParams = cfg.event
    slam = dataclasses.replace(config.slam, mode="localization", map=_map_file(w),
                               global_localization=True)
    motion = dataclasses.replace(cfg.motion, cruise_speed=params.event4_speed)
    planning = dataclasses.replace(cfg.planning, robot_radius=params.event4_robot_radius)
    cfg = cfg.replace("slam", slam).replace("motion", motion).replace("planning", planning)
    if params.kidnap_seed >= 0:
        start = kidnap_pose(w, params.kidnap_seed, params.kidnap_clearance_m)
        w = dataclasses.replace(w, start=start)
    return cfg, w


def _map_file(w: Any) -> str:
    """The map of a world for ``slam.map``: ``world:NAME`` for a shipped world (portable: a
    recording made here replays on another install), else its TOML's ``map`` (beside it), or
    the bare map it was loaded from."""
    import tomllib
    from pathlib import Path

    from mbotd.graph import world_ref
    from mbotd.tasks.slam import WORLD_MAP

    if w.path is None:
        raise UserError(f"world {w.name!r} has no map file to localize in (slam.map)")
    if world_ref(w) == w.name:
        return WORLD_MAP + w.name
    p = Path(w.path)
    if p.suffix.lower() != ".toml":
        return str(p.resolve())
    meta = tomllib.loads(p.read_text())
    mp = Path(str(meta["map"]))
    return str((mp if mp.is_absolute() else p.parent / mp).resolve())


def run_event(config: Config, number: int, world: str | None = None,
              out: TextIO | None = sys.stderr) -> Score:
    """Run event ``number`` to the end and score it."""
    from mbotd.clock import stopwatch
    from mbotd.evaluation import grid_of, map_scores, save_map_files
    from mbotd.graph import run_graph

    cfg, w = event_config(config, number, world)
    score = Score(event=number, world=w.name, seed=int(cfg.run.seed))
    main = EVENT_TASKS[number](score, cfg, w, out)
    _progress(out, f"event {number}: {EVENTS[number][1]} (world {w.name}, seed {score.seed})")
    wall0 = stopwatch()
    res = run_graph(cfg, command=f"event{number}", world=w,
                    extra=[TaskSpec(f"event{number}", main, TaskPolicy.MAIN)])
    score.wall_s = round(stopwatch() - wall0, 3)
    if res.status != 0:
        score.completed = False
        score.reason = res.reason
    score.recording = str(res.recording) if res.recording is not None else None
    final = score.details.pop("final_map", None)
    if isinstance(final, m.GridMap):
        grid = grid_of(final)
        score.map_precision, score.map_recall = map_scores(grid, w.grid)
        if res.recording is not None:
            stem = res.recording.with_suffix("")
            score.map_files = save_map_files(grid, str(stem))
    return score
