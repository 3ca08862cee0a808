"""Benchmark the SLAM functional core on a synthetic 10 m x 10 m world.

    python bench/bench_slam.py [--quick]

Prints human-readable figures, then one JSON line with all of them. Everything runs single
threaded on the default 20 m x 20 m, 5 cm grid (400 x 400 cells) with a 360-beam scan.

Figures:
- particle-filter update (predict + weigh + estimate + low-variance resampling, resampling
  forced every step: the worst case) for 100 ... 5000 particles with the default sensor model
  (the point field); median ms;
- the sensor model alone, the same model written as plain vectorised NumPy, and the speed
  ratio; the same for the cell field, for comparison;
- Slam.update in localization mode (adds scan preprocessing and the spread; resampling only
  when the ESS asks for it) and in full SLAM mode (adds mapping and the field refresh),
  1000 particles;
- mapping update per scan (Bresenham over 360 beams), with and without scan preprocessing;
- field refresh (point and cell): whole grid, and the windowed refresh SLAM does after
  mapping;
- first update in a fresh process, cold (empty Numba cache) and warm (cache filled).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mbotd.maps import OccupancyGrid  # noqa: E402
from mbotd.slam.distance import LikelihoodField, likelihood_field  # noqa: E402
from mbotd.slam.mapping import Mapper  # noqa: E402
from mbotd.slam.params import FilterParams, SensorModelParams, SlamParams  # noqa: E402
from mbotd.slam.particle_filter import ParticleFilter, particles_around  # noqa: E402
from mbotd.slam.point_field import PointField, point_field  # noqa: E402
from mbotd.slam.reference import score_particles_numpy, score_points_numpy  # noqa: E402
from mbotd.slam.scan import Pose, Scan, StampedPose, scan_geometry, scored_endpoints  # noqa: E402
from mbotd.slam.sensor_model import score_particles  # noqa: E402
from mbotd.slam.slam import Slam, SlamMode  # noqa: E402
from mbotd.slam.synthetic import UnicyclePath, box_world, simulate_scan  # noqa: E402

PERIOD = int(1e9 / 5.5)
BOXES = [(2.0, 2.0, 3.0, 2.2), (2.0, 2.0, 2.2, 5.0), (5.0, 0.1, 5.2, 4.0), (6.5, 6.0, 9.9, 6.2),
         (4.0, 7.0, 5.5, 8.5), (7.5, 2.5, 8.5, 3.5), (1.0, 7.5, 2.5, 7.7)]


def world() -> OccupancyGrid:
    """A 10 m x 10 m walled arena with interior walls, in the default SLAM grid geometry."""
    return box_world(10.0, 10.0, 0.05, 0.1, BOXES, margin_m=5.0)


def drive(grid: OccupancyGrid, n: int) -> tuple[list[Scan], list[tuple[StampedPose, StampedPose]]]:
    path = UnicyclePath(Pose(1.0, 1.0, 0.3), ((20.0, 0.25, 0.05),))
    rng = np.random.default_rng(0)
    scans, poses = [], []
    for k in range(n):
        s = simulate_scan(grid, path, k * PERIOD, PERIOD, 360, range_noise=0.01, rng=rng)
        scans.append(s)
        poses.append((path.pose_at(int(s.times[0])), path.pose_at(int(s.times[-1]))))
    return scans, poses


def median_ms(fn: object, reps: int, warm: int = 3) -> float:
    for _ in range(warm):
        fn()  # type: ignore[operator]
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()  # type: ignore[operator]
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts) * 1e3


def bench_filter(grid: OccupancyGrid, scans: list[Scan],
                 poses: list[tuple[StampedPose, StampedPose]], quick: bool) -> dict[str, object]:
    """The filter update with the default sensor model (point field), then the cell field's
    sensor model alone for comparison; NumPy versions of each model in the same run."""
    params = SlamParams()
    pfield = point_field(grid, params.sensor)
    cfield = likelihood_field(grid, params.sensor)
    geom = scan_geometry(scans[5], *poses[5])
    ex, ey = scored_endpoints(geom, params.sensor.min_range, params.sensor.max_range,
                              params.sensor.beam_stride)
    truth = poses[5][1].pose
    out: dict[str, object] = {"beams": int(ex.shape[0]), "scan_beams": len(scans[5].ranges)}
    pf_ms: dict[str, float] = {}
    np_ms: dict[str, float] = {}
    sens_ms: dict[str, float] = {}
    cell_ms: dict[str, float] = {}
    cell_np_ms: dict[str, float] = {}
    for n in (100, 300, 500, 1000, 2000, 5000):
        pf = ParticleFilter(FilterParams(num_particles=n), params.action, params.sensor,
                            np.random.default_rng(1))
        pf.init_at(truth, 0.05, 0.05)
        state = {"k": 0}

        def step(pf: ParticleFilter = pf, state: dict[str, int] = state) -> None:
            k = state["k"]
            state["k"] = k + 1
            prev = Pose(0.01 * k, 0.0, 0.0)
            cur = Pose(0.01 * (k + 1), 0.0, 0.002)
            pf.predict(prev, cur)
            pf.weigh(ex, ey, pfield)
            pf.estimate()
            pf.resample()

        reps = 15 if quick else (60 if n <= 1000 else 25)
        pf_ms[str(n)] = median_ms(step, reps)
        parts = particles_around(truth, n, 0.05, 0.05, np.random.default_rng(2))
        buf = np.empty(n)
        sens_ms[str(n)] = median_ms(lambda p=parts, b=buf: pfield.score(p, ex, ey, b), reps)
        cell_ms[str(n)] = median_ms(lambda p=parts, b=buf: score_particles(p, ex, ey, cfield, b),
                                    reps)
        np_reps = max(3, reps // 5)
        np_ms[str(n)] = median_ms(lambda p=parts: score_points_numpy(p, ex, ey, pfield),
                                  np_reps, warm=1)
        cell_np_ms[str(n)] = median_ms(lambda p=parts: score_particles_numpy(p, ex, ey, cfield),
                                       np_reps, warm=1)
        k = str(n)
        print(f"  N={n:5d}: filter update {pf_ms[k]:7.3f} ms   sensor model {sens_ms[k]:7.3f} ms"
              f"   NumPy {np_ms[k]:8.3f} ms (x{np_ms[k] / sens_ms[k]:4.1f})   | cell field "
              f"{cell_ms[k]:7.3f} ms   NumPy {cell_np_ms[k]:8.3f} ms "
              f"(x{cell_np_ms[k] / cell_ms[k]:.1f})")
    out["pf_update_ms"] = pf_ms
    out["sensor_model_ms"] = sens_ms
    out["numpy_sensor_model_ms"] = np_ms
    out["numpy_over_numba_sensor"] = {k: np_ms[k] / sens_ms[k] for k in sens_ms}
    out["cell_sensor_model_ms"] = cell_ms
    out["cell_numpy_sensor_model_ms"] = cell_np_ms
    # Beam subsampling.
    ex2, ey2 = scored_endpoints(geom, params.sensor.min_range, params.sensor.max_range, 2)
    parts = particles_around(truth, 1000, 0.05, 0.05, np.random.default_rng(2))
    out["sensor_model_1000_stride2_ms"] = median_ms(lambda: pfield.score(parts, ex2, ey2), 30)
    print(f"  N= 1000, every 2nd beam: sensor model {out['sensor_model_1000_stride2_ms']:.3f} ms")
    return out


def bench_slam_update(grid: OccupancyGrid, scans: list[Scan],
                      poses: list[tuple[StampedPose, StampedPose]]) -> dict[str, float]:
    out: dict[str, float] = {}
    for mode in (SlamMode.LOCALIZATION, SlamMode.SLAM):
        slam = Slam(SlamParams(), np.random.default_rng(3), mode,
                    grid=grid.copy() if mode is SlamMode.LOCALIZATION else None,
                    initial_pose=poses[0][1].pose)
        ts = []
        resampled = refreshed = 0
        for scan, (a, b) in zip(scans, poses, strict=True):
            t0 = time.perf_counter()
            r = slam.update(scan, a, b)
            ts.append(time.perf_counter() - t0)
            resampled += r.resampled
            refreshed += r.field_refreshed
        ms = statistics.median(ts[3:]) * 1e3
        out[f"slam_update_{mode.value}_1000_ms"] = ms
        print(f"  Slam.update, {mode.value} mode, N=1000: {ms:.3f} ms median over "
              f"{len(ts) - 3} scans (resampled {resampled}/{len(ts)}, field refreshed "
              f"{refreshed}/{len(ts)})")
    return out


def bench_mapping(grid_truth: OccupancyGrid, scans: list[Scan],
                  poses: list[tuple[StampedPose, StampedPose]]) -> dict[str, float]:
    p = SlamParams()
    g = p.grid
    grid = OccupancyGrid.empty(g.width_cells, g.height_cells, g.resolution, g.origin_x,
                               g.origin_y)
    mapper = Mapper(grid, p.mapping, p.sensor.obstacle_threshold)
    geoms = [scan_geometry(s, a, b) for s, (a, b) in zip(scans, poses, strict=True)]
    t_map, t_all = [], []
    for s, (a, b), geom in zip(scans, poses, geoms, strict=True):
        t0 = time.perf_counter()
        mapper.update(geom, b.pose)
        t_map.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        scan_geometry(s, a, b)
        t_all.append(time.perf_counter() - t0 + t_map[-1])
    out = {"mapping_ms": statistics.median(t_map[3:]) * 1e3,
           "mapping_with_preprocessing_ms": statistics.median(t_all[3:]) * 1e3}
    thr = p.sensor.obstacle_threshold
    bb = mapper.bbox
    window = (int(bb[0]), int(bb[1]), int(bb[2]), int(bb[3]))
    out["field_window_cells"] = float((window[2] - window[0] + 1) * (window[3] - window[1] + 1))
    print(f"  mapping update: {out['mapping_ms']:.3f} ms per scan "
          f"({out['mapping_with_preprocessing_ms']:.3f} ms with scan preprocessing)")
    cent = mapper.centroids()
    cf = LikelihoodField.empty(grid, p.sensor)

    def point_fresh(win: tuple[int, int, int, int] | None) -> None:
        PointField.empty(grid, p.sensor).refresh(grid, thr, win, cent)

    # The point field rewrites its raster only where a wall piece changed: time it from an
    # empty field (every piece new, as at the first refresh) and, on the same map again, with
    # nothing changed.
    steady = PointField.empty(grid, p.sensor)
    steady.refresh(grid, thr, window, cent)
    rows = (
        ("field", "point field (default), from empty", lambda: point_fresh(None),
         lambda: point_fresh(window)),
        ("field_unchanged", "point field, nothing changed", None,
         lambda: steady.refresh(grid, thr, window, cent)),
        ("cell_field", "cell field", lambda: cf.refresh(grid, thr),
         lambda: cf.refresh(grid, thr, window)),
    )
    for key, name, full, win in rows:
        parts = []
        if full is not None:
            out[f"{key}_refresh_full_ms"] = median_ms(full, 15)
            parts.append(f"whole {grid.width}x{grid.height} grid "
                         f"{out[f'{key}_refresh_full_ms']:.3f} ms")
        out[f"{key}_refresh_window_ms"] = median_ms(win, 15)
        parts.append(f"mapped window ({window[2] - window[0] + 1}x{window[3] - window[1] + 1} "
                     f"cells + margin) {out[f'{key}_refresh_window_ms']:.3f} ms")
        print(f"  {name} refresh: " + ", ".join(parts))
    return out


CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
sys.path.insert(0, sys.argv[1])
from mbotd.slam.numba_cache import configure_cache
configure_cache(sys.argv[2])
import numpy as np
from mbotd.slam.params import SlamParams
from mbotd.slam.scan import Pose
from mbotd.slam.slam import Slam, SlamMode
from mbotd.slam.synthetic import UnicyclePath, box_world, simulate_scan
t_import = time.perf_counter() - t0
w = box_world(6.0, 4.0, boxes=[(1.0, 1.0, 1.6, 1.4)])
path = UnicyclePath(Pose(1.0, 2.0, 0.0), ((2.0, 0.3, 0.1),))
P = 181818181
scans = [simulate_scan(w, path, k * P, P) for k in range(2)]
poses = [(path.pose_at(int(s.times[0])), path.pose_at(int(s.times[-1]))) for s in scans]
t1 = time.perf_counter()
slam = Slam(SlamParams(), np.random.default_rng(0), SlamMode.SLAM, initial_pose=poses[0][1].pose)
slam.update(scans[0], *poses[0])
t_first = time.perf_counter() - t1
t2 = time.perf_counter()
r = slam.update(scans[1], *poses[1])
t_second = time.perf_counter() - t2
assert r.sensor_updated and r.map_updated
print(json.dumps({"import_s": t_import, "first_update_s": t_first, "second_update_s": t_second,
                  "in_process_s": time.perf_counter() - t0}))
"""


def bench_startup() -> dict[str, float]:
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as cache:
        env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
        for label in ("cold", "warm"):
            t0 = time.perf_counter()
            res = subprocess.run([sys.executable, "-c", CHILD, str(REPO), cache], env=env,
                                 capture_output=True, text=True, check=True)
            wall = time.perf_counter() - t0
            child = json.loads(res.stdout.strip().splitlines()[-1])
            out[f"{label}_process_s"] = wall
            out[f"{label}_import_s"] = child["import_s"]
            out[f"{label}_first_update_s"] = child["first_update_s"]
            out[f"{label}_first_two_updates_s"] = child["first_update_s"] + child["second_update_s"]
            out[f"{label}_start_to_second_update_s"] = child["in_process_s"]
            print(f"  {label}: process {wall:.2f} s; import {child['import_s']:.2f} s, first "
                  f"update {child['first_update_s']:.3f} s, second (first weighed) "
                  f"{child['second_update_s']:.3f} s; import to end of both "
                  f"{child['in_process_s']:.2f} s")
    return out


def _rounded(v: object) -> object:
    if isinstance(v, float):
        return float(f"{v:.4g}")
    if isinstance(v, dict):
        return {k: _rounded(x) for k, x in v.items()}
    return v


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = ap.parse_args()
    grid = world()
    scans, poses = drive(grid, 12 if args.quick else 40)
    print("SLAM functional core (single thread, 360-beam scans, 400x400 grid at 5 cm)")
    print("particle filter (predict + weigh + estimate + resample):")
    figures: dict[str, object] = {}
    figures.update(bench_filter(grid, scans, poses, args.quick))
    figures.update(bench_slam_update(grid, scans, poses))
    print("mapping:")
    figures.update(bench_mapping(grid, scans, poses))
    print("fresh process (import + Slam + two updates, SLAM mode):")
    figures.update(bench_startup())
    pf = figures["pf_update_ms"]
    assert isinstance(pf, dict)
    print(f"targets: 1000-particle update {pf['1000']:.3f} ms (<= 2), mapping "
          f"{figures['mapping_ms']:.3f} ms (<= 1), warm first update "
          f"{figures['warm_start_to_second_update_s']:.2f} s from start (<= 2)")
    sp = SensorModelParams()
    figures["sensor_params"] = {"field": sp.field, "field_subdivision": sp.field_subdivision,
                                "sigma_hit": sp.sigma_hit, "beam_stride": sp.beam_stride}
    figures["python"] = sys.version.split()[0]
    print(json.dumps(_rounded(figures), sort_keys=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
