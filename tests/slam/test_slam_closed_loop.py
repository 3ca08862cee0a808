"""End to end on synthetic worlds: SLAM, localization only, global localization, mapping only,
determinism and thread safety."""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import pytest

from mbotd.maps import OccupancyGrid
from mbotd.slam.evaluation import map_precision_recall, trajectory_error
from mbotd.slam.params import FilterParams, SlamParams
from mbotd.slam.scan import Pose, Scan, StampedPose
from mbotd.slam.slam import Slam, SlamMode, SlamResult
from mbotd.slam.synthetic import UnicyclePath, box_world, noisy_odometry, simulate_scan

PERIOD = int(1e9 / 5.5)
ROOM = box_world(6.0, 4.0, boxes=[(1.0, 1.0, 1.6, 1.4), (4.0, 2.5, 4.4, 3.5),
                                  (2.5, 0.1, 2.7, 1.2)])


@dataclass
class Run:
    scans: list[Scan]
    truth: list[tuple[StampedPose, StampedPose]]
    odom: list[tuple[StampedPose, StampedPose]]


def drive(world: OccupancyGrid, path: UnicyclePath, seed: int, odom_error: bool) -> Run:
    n = int(path.duration_s * 1e9 / PERIOD)
    rng = np.random.default_rng(seed)
    scans, truth = [], []
    for k in range(n):
        scan = simulate_scan(world, path, k * PERIOD, PERIOD, range_noise=0.01, rng=rng)
        scans.append(scan)
        truth.append((path.pose_at(int(scan.times[0])), path.pose_at(int(scan.times[-1]))))
    flat = [p.pose for pair in truth for p in pair]
    if odom_error:
        # 2 % long, 3 % short on turns, plus random noise: drifts like real wheel odometry.
        flat = noisy_odometry(flat, rng, trans_scale=1.02, rot_scale=0.97, trans_noise=0.02,
                              rot_noise=0.02)
    odom = [(StampedPose(a.t, *flat[2 * k]), StampedPose(b.t, *flat[2 * k + 1]))
            for k, (a, b) in enumerate(truth)]
    return Run(scans, truth, odom)


def replay(slam: Slam, run: Run, n: int | None = None) -> list[SlamResult]:
    out = []
    for scan, (a, b) in list(zip(run.scans, run.odom, strict=True))[:n]:
        out.append(slam.update(scan, a, b))
    return out


def loop_path(start: Pose, loops: int) -> UnicyclePath:
    seg: list[tuple[float, float, float]] = []
    for _ in range(loops):
        seg += [(6.0, 0.3, 0.0), (math.pi / 2 / 0.8, 0.0, 0.8), (2.0, 0.3, 0.0),
                (math.pi / 2 / 0.8, 0.0, 0.8)]
    return UnicyclePath(start, tuple(seg))


@pytest.fixture(scope="module")
def room_run() -> Run:
    return drive(ROOM, loop_path(Pose(1.0, 2.0, 0.0), 2), seed=1, odom_error=True)


def errors(results: list[SlamResult], run: Run) -> tuple[float, float, float]:
    t = np.array([r.t for r in results], dtype=np.int64)
    est = np.array([tuple(r.pose) for r in results])
    gt_t = np.array([b.t for _, b in run.truth], dtype=np.int64)
    gt = np.array([tuple(b.pose) for _, b in run.truth])
    e = trajectory_error(t, est, gt_t, gt)
    return e.rms_translation, e.max_translation, e.rms_heading


def test_full_slam_stays_within_a_few_cm_while_odometry_drifts(room_run: Run) -> None:
    run = room_run
    slam = Slam(SlamParams(), np.random.default_rng(0), SlamMode.SLAM,
                initial_pose=run.truth[0][1].pose)
    res = replay(slam, run)
    rms, worst, rms_th = errors(res, run)
    end_truth = run.truth[-1][1]
    odo_drift = math.hypot(run.odom[-1][1].x - end_truth.x, run.odom[-1][1].y - end_truth.y)
    assert odo_drift > 0.15
    assert rms < 0.04 and worst < 0.06 and rms_th < 0.03
    assert all(r.sensor_updated for r in res[1:])
    score = map_precision_recall(slam.grid, ROOM)
    assert score.precision > 0.9 and score.recall > 0.9
    # The correction maps odometry into the map frame.
    last = res[-1]
    o = run.odom[-1][1]
    c, s = math.cos(last.correction.theta), math.sin(last.correction.theta)
    assert last.pose.x == pytest.approx(last.correction.x + c * o.x - s * o.y, abs=1e-9)


def test_localization_only_from_the_true_pose_stays_locked(room_run: Run) -> None:
    run = room_run
    slam = Slam(SlamParams(), np.random.default_rng(0), SlamMode.LOCALIZATION,
                grid=ROOM.copy(), initial_pose=run.truth[0][1].pose)
    before = ROOM.log_odds.copy()
    res = replay(slam, run)
    rms, worst, rms_th = errors(res, run)
    assert rms < 0.03 and worst < 0.05 and rms_th < 0.02
    assert np.array_equal(slam.grid.log_odds, before)  # no mapping in this mode
    assert not any(r.map_updated for r in res)
    assert res[-1].spread.std_x < 0.03 and res[-1].spread.std_theta < 0.03


def test_global_localization_converges_in_an_asymmetric_room() -> None:
    world = box_world(4.0, 3.0, boxes=[(0.6, 0.5, 1.0, 1.4), (2.4, 2.2, 3.4, 2.5),
                                       (3.5, 0.1, 3.9, 0.5)])
    path = UnicyclePath(Pose(2.0, 1.0, 2.0), ((2.0, 0.0, 0.6), (3.0, 0.25, 0.0),
                                              (2.0, 0.0, -0.8), (3.0, 0.25, 0.0)))
    run = drive(world, path, seed=4, odom_error=True)
    params = SlamParams(filter=FilterParams(num_particles=1000))
    slam = Slam(params, np.random.default_rng(3), SlamMode.LOCALIZATION, grid=world,
                initial_pose=None)
    initial = slam.pf.n
    assert initial > 10_000  # 2000 per square metre of free space
    res = replay(slam, run)
    errs = [math.hypot(r.pose.x - b.x, r.pose.y - b.y) for r, (_, b) in zip(res, run.truth,
                                                                          strict=True)]
    assert slam.pf.n == 1000
    assert max(errs[10:]) < 0.08
    assert res[-1].spread.std_x < 0.05


def test_mapping_only_with_true_poses_reproduces_the_world() -> None:
    run = drive(ROOM, loop_path(Pose(1.0, 2.0, 0.0), 1), seed=2, odom_error=False)
    slam = Slam(SlamParams(), np.random.default_rng(0), SlamMode.MAPPING)
    res = [slam.update(scan, a, b) for scan, (a, b) in zip(run.scans, run.truth, strict=True)]
    assert all(r.pose == b.pose for r, (_, b) in zip(res, run.truth, strict=True))
    score = map_precision_recall(slam.grid, ROOM)
    assert score.precision > 0.97 and score.recall > 0.95
    # Free space inside the room is mapped free.
    assert slam.grid.log_odds[slam.grid.world_to_cell(3.0, 2.0)[::-1]] < 0


def test_mapping_from_odometry_starts_at_the_initial_pose() -> None:
    """Odometry in its own frame (starting at the origin) is placed so that its first pose is
    the initial pose, and later poses follow by their differences: the map lines up with the
    world as well as the poses given as they are."""
    run = drive(ROOM, loop_path(Pose(1.0, 2.0, 0.0), 1), seed=2, odom_error=False)
    first = run.truth[0][1].pose
    # The same motion seen by an odometry that starts at the origin, turned by -0.7 rad.
    shift = Pose(-0.3, 1.1, -0.7)
    from mbotd.slam.scan import compose, relative

    def odom(p: StampedPose) -> StampedPose:
        q = compose(shift, relative(first, p.pose))
        return StampedPose(p.t, q.x, q.y, q.theta)

    slam = Slam(SlamParams(), np.random.default_rng(0), SlamMode.MAPPING, initial_pose=first)
    res = [slam.update(scan, odom(a), odom(b))
           for scan, (a, b) in zip(run.scans, run.truth, strict=True)]
    for r, (_, b) in zip(res, run.truth, strict=True):
        assert math.hypot(r.pose.x - b.x, r.pose.y - b.y) < 1e-9
        assert abs(math.remainder(r.pose.theta - b.theta, 2 * math.pi)) < 1e-9
    score = map_precision_recall(slam.grid, ROOM)
    assert score.precision > 0.97 and score.recall > 0.95
    # Without the anchor the same odometry maps in its own frame: nothing lines up.
    raw = Slam(SlamParams(), np.random.default_rng(0), SlamMode.MAPPING)
    for scan, (a, b) in zip(run.scans, run.truth, strict=True):
        raw.update(scan, odom(a), odom(b))
    assert map_precision_recall(raw.grid, ROOM).precision < 0.5


def test_same_seed_same_bits_different_seed_different_particles(room_run: Run) -> None:
    def go(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[SlamResult]]:
        slam = Slam(SlamParams(filter=FilterParams(num_particles=300)),
                    np.random.default_rng(seed), SlamMode.SLAM, initial_pose=Pose(1.05, 2, 0))
        res = replay(slam, room_run, 25)
        return slam.pf.particles.copy(), slam.pf.weights.copy(), slam.grid.log_odds.copy(), res

    a, b, c = go(7), go(7), go(8)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert np.array_equal(a[2], b[2])
    assert [r.pose for r in a[3]] == [r.pose for r in b[3]]
    assert not np.array_equal(a[0], c[0])


def test_two_instances_in_threads_match_sequential_runs(room_run: Run) -> None:
    def go(seed: int) -> np.ndarray:
        slam = Slam(SlamParams(filter=FilterParams(num_particles=300)),
                    np.random.default_rng(seed), SlamMode.SLAM, initial_pose=Pose(1.05, 2, 0))
        replay(slam, room_run, 20)
        return slam.pf.particles.copy()

    sequential = [go(1), go(2)]
    with ThreadPoolExecutor(max_workers=2) as ex:
        threaded = list(ex.map(go, [1, 2]))
    assert all(np.array_equal(s, t) for s, t in zip(sequential, threaded, strict=True))


def test_a_still_robot_does_not_sharpen_the_cloud() -> None:
    path = UnicyclePath(Pose(2.0, 2.0, 0.5), ((3.0, 0.0, 0.0),))
    run = drive(ROOM, path, seed=5, odom_error=False)
    slam = Slam(SlamParams(), np.random.default_rng(0), SlamMode.LOCALIZATION,
                grid=ROOM.copy(), initial_pose=Pose(2.0, 2.0, 0.5))
    res = replay(slam, run)
    assert res[0].sensor_updated
    assert not any(r.sensor_updated for r in res[1:])
    assert res[-1].spread == res[0].spread


def test_max_scan_turn_skips_the_weighing_of_fast_turning_scans_in_slam_only() -> None:
    """``sensor.max_scan_turn``: a scan swept through more than that turn is not weighed in
    SLAM mode (the cloud follows odometry) but still mapped, straight scans are weighed, and
    localization in a given map weighs every scan."""
    import dataclasses

    # Straight 1 s, spin in place at 1.5 rad/s (0.27 rad per scan) for 1 s, straight again.
    path = UnicyclePath(Pose(1.0, 2.0, 0.0), ((1.0, 0.3, 0.0), (1.0, 0.0, 1.5),
                                               (1.0, 0.3, 0.0)))
    run = drive(ROOM, path, seed=3, odom_error=False)
    turns = [abs(math.remainder(b.theta - a.theta, 2 * math.pi)) for a, b in run.odom]
    fast = [t > 0.15 for t in turns]
    assert any(fast) and not all(fast[1:])
    base = SlamParams()
    params = dataclasses.replace(base, sensor=dataclasses.replace(base.sensor,
                                                                  max_scan_turn=0.15))
    slam = Slam(params, np.random.default_rng(0), SlamMode.SLAM,
                initial_pose=run.truth[0][1].pose)
    res = replay(slam, run)  # the first scan meets an empty map: nothing to weigh against
    for r, f in list(zip(res, fast, strict=True))[1:]:
        assert r.sensor_updated == (not f)
        assert r.map_updated  # turning scans are still mapped
    rms, _, _ = errors(res, run)
    assert rms < 0.03
    loc = Slam(params, np.random.default_rng(0), SlamMode.LOCALIZATION, grid=ROOM.copy(),
               initial_pose=run.truth[0][1].pose)
    assert all(r.sensor_updated for r in replay(loc, run)[1:])
    # Off (the default): every scan that moved is weighed.
    assert base.sensor.max_scan_turn == 0
    plain = replay(Slam(base, np.random.default_rng(0), SlamMode.SLAM,
                        initial_pose=run.truth[0][1].pose), run)
    assert all(r.sensor_updated for r in plain[1:])
