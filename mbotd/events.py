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

    Frontiers the robot gave up on (it stood by one and it was still there: it cannot be seen
    from where the robot can go) are remembered by their cells and ignored from then on; goals
    the planner failed to reach are excluded (0.15 m around them).
    """

    def __init__(self, params: EventParams, planning: Any) -> None:
        self.params = params
        self.planning = planning
        self.exclude: list[tuple[float, float]] = []
        self.abandoned: set[int] = set()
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

    def give_up(self, view: Any, x: float, y: float) -> None:
        """Ignore from now on the frontier a goal at (x, y) serves."""
        g, fr, _ = view
        k = self.served(view, x, y)
        if k >= 0:
            f = fr[k]
            self.abandoned.update((f.ys.astype(np.int64) * g.width + f.xs).tolist())
            self.given_up += 1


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
        while ctx.clock.now_ns() < deadline:
            goal, n_frontiers, _ = await look()
            if goal is None:
                explored = True
                _progress(out, f"  explored at {(ctx.clock.now_ns() - t0) / 1e9:.1f} s "
                               f"({legs} legs, {n_frontiers} frontiers left unreachable)")
                break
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
                await ctx.clock.sleep(0.5)
            elif outcome == "arrived":
                # Arriving must reveal the frontier; if it is still there, it cannot be seen
                # from where the robot can go: give it up.
                await ctx.clock.sleep(0.5)
                _, _, view = await look()
                core.give_up(view, goal.x, goal.y)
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
        score.details["excluded_goals"] = len(core.exclude)
        score.details["frontiers_given_up"] = core.given_up
        _final(score, watch, home.x, home.y, home.theta)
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
    return cfg, w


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
