"""SLAM on real data: a CARMEN laser log scored on ground-truth relations (Kümmerle et al. 2009).

    python bench/bench_slam_dataset.py [LOG.clf] [--relations FILE] [--particles N] [--seed S]
                                       [--set KEY=VALUE ...]

Default log: ``../shared/datasets/mit-csail.clf`` relative to the repository root (the MIT
CSAIL building, SICK laser, 424 s), relations: the same name with ``.relations``. The log runs
through SLAM once with the default parameters and the settings derived from the log
(:mod:`mbotd.datasets.slam_log`), plus any ``--set``. Printed:

* the relation error of SLAM and of the raw odometry (the log's own odometry poses as the
  estimate) in the same run, next to the published figures for that log;
* the same split by relation length: short relations (scans under 1 s apart, the scan-to-scan
  accuracy; turning more than 10 degrees or less than 3) and long ones (the robot back at a
  place seen long before: what loop closure would fix);
* wall time, the per-update cost (median, p90, first and last tenth of the log), and the
  cost of one refresh of the likelihood field over the whole mapped window at the end (SLAM
  refreshes only around each scan's changes: this is what that avoids);

then one JSON line with every figure.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mbotd.slam.numba_cache import configure_cache  # noqa: E402

configure_cache(None)

from mbotd.datasets.carmen import read_carmen  # noqa: E402
from mbotd.datasets.relations import (  # noqa: E402
    DEFAULT_TOLERANCE_NS,
    RelationError,
    match_stamps,
    read_relations,
    relation_error,
)
from mbotd.datasets.slam_log import log_slam_params, run_slam_log  # noqa: E402
from mbotd.slam.point_field import PointField  # noqa: E402

DEFAULT_LOG = ROOT.parent / "shared" / "datasets" / "mit-csail.clf"

# Published results on the same metric (mean ± std; m and degrees), from the dataset README:
# Kümmerle et al., Autonomous Robots 2009 (graph mapping); Hess et al., ICRA 2016 (Cartographer).
PUBLISHED: dict[str, dict[str, tuple[float, float, float, float]]] = {
    "mit-csail": {
        "graph mapping (Kümmerle et al. 2009)": (0.004, 0.009, 0.05, 0.08),
        "Cartographer (Hess et al. 2016)": (0.0319, 0.0363, 0.369, 0.365),
    },
}
SHORT_S = 1.0
TURNING_DEG = 10.0
STRAIGHT_DEG = 3.0


def fmt(trans: float, trans_std: float, rot: float, rot_std: float) -> str:
    return f"{trans:8.4f} ± {trans_std:.4f} m   {rot:7.3f} ± {rot_std:.3f} deg"


def subset(e: RelationError, mask: np.ndarray) -> dict[str, float | int]:
    t, r = e.trans_errors[mask], e.rot_errors_deg[mask]
    if t.size == 0:
        return {"n": 0}
    return {"n": int(t.size), "trans_mean_m": float(t.mean()), "trans_std_m": float(t.std()),
            "rot_mean_deg": float(r.mean()), "rot_std_deg": float(r.std())}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", nargs="?", default=str(DEFAULT_LOG))
    ap.add_argument("--relations", default=None)
    ap.add_argument("--particles", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", action="append", default=[], dest="overrides",
                    metavar="KEY=VALUE")
    args = ap.parse_args()
    log_path = Path(args.log)
    rel_path = Path(args.relations) if args.relations else log_path.with_suffix(".relations")
    if not log_path.is_file():
        print(f"no log at {log_path} (../shared/datasets is absent?)", file=sys.stderr)
        return 2

    t0 = time.perf_counter()
    log = read_carmen(log_path)
    relations = read_relations(rel_path)
    read_s = time.perf_counter() - t0
    params = log_slam_params(log, args.overrides, args.particles)
    g = params.grid
    print(f"log: {log_path.name}, {len(log)} scans over {log.duration_s:.1f} s, "
          f"{sorted({len(r) for r in log.records})} beams, laser max range {log.max_range:g} m;"
          f" {len(relations)} relations (read in {read_s:.2f} s)")
    print(f"settings: range limit {params.mapping.max_range:g} m (mapping and sensor), grid "
          f"{g.width_cells} x {g.height_cells} at {g.resolution:g} m, "
          f"{params.filter.num_particles} particles, seed {args.seed}, overrides "
          f"{args.overrides or 'none'}")

    def progress(done: int, total: int) -> None:
        if done % 250 == 0 or done == total:
            print(f"  {done}/{total} scans, {time.perf_counter() - t_run:.0f} s", flush=True)

    t_run = time.perf_counter()
    run = run_slam_log(log, params, np.random.default_rng(args.seed), progress,
                       time.perf_counter)
    slam = relation_error(relations, run.stamps, run.poses)
    odom = relation_error(relations, run.stamps, run.odometry)

    print(f"\nrelation error ({slam.used} relations used, {slam.skipped} skipped; mean ± std, "
          f"translation and rotation)")
    for name, e in (("mbotd SLAM", slam), ("raw odometry (the log)", odom)):
        print(f"  {name:<40} {fmt(e.trans_mean, e.trans_std, e.rot_mean_deg, e.rot_std_deg)}")
    published = PUBLISHED.get(log_path.stem, {})
    for name, fig in published.items():
        print(f"  {name:<40} {fmt(*fig)}")

    # Split by relation length and turning.
    st = run.stamps
    i1 = match_stamps(st, np.array([r.t1_ns for r in relations]), DEFAULT_TOLERANCE_NS)
    i2 = match_stamps(st, np.array([r.t2_ns for r in relations]), DEFAULT_TOLERANCE_NS)
    ok = (i1 >= 0) & (i2 >= 0)
    span = np.array([(r.t2_ns - r.t1_ns) * 1e-9 for r in relations])[ok]
    turn = np.degrees(np.abs(np.array([r.yaw for r in relations])))[ok]
    masks = {
        f"short (< {SHORT_S:g} s)": span < SHORT_S,
        f"  turning > {TURNING_DEG:g} deg": (span < SHORT_S) & (turn > TURNING_DEG),
        f"  turning < {STRAIGHT_DEG:g} deg": (span < SHORT_S) & (turn < STRAIGHT_DEG),
        f"long (>= {SHORT_S:g} s)": span >= SHORT_S,
    }
    split: dict[str, Any] = {}
    print("\nby relation (SLAM | odometry)")
    for name, mk in masks.items():
        a, b = subset(slam, mk), subset(odom, mk)
        split[name.strip()] = {"slam": a, "odometry": b}
        if a["n"]:
            print(f"  {name:<22} n={a['n']:<5} {a['trans_mean_m']:.4f} m {a['rot_mean_deg']:.3f} "
                  f"deg | {b['trans_mean_m']:.4f} m {b['rot_mean_deg']:.3f} deg")

    cost = run.update_s * 1e3
    tenth = max(1, cost.size // 10)
    assert run.slam.mapper is not None
    bbox = run.slam.mapper.bbox
    window_cells = int((bbox[2] - bbox[0] + 1) * (bbox[3] - bbox[1] + 1))
    # What one refresh over the whole mapped area costs (SLAM itself refreshes only around
    # each scan's changes, so this is the cost it avoids).
    fld = run.slam.field
    grid = run.slam.grid
    thr = run.slam.params.sensor.obstacle_threshold
    win = (int(bbox[0]), int(bbox[1]), int(bbox[2]), int(bbox[3]))
    t_ref = time.perf_counter()
    if isinstance(fld, PointField):
        fld.refresh(grid, thr, win, run.slam.mapper.centroids())
    elif fld is not None:
        fld.refresh(grid, thr, win)
    refresh_ms = (time.perf_counter() - t_ref) * 1e3
    print(f"\ncost: wall {run.wall_s:.1f} s for {run.scans} scans ({run.sensor_updates} "
          f"weighed, {run.off_grid} off the grid); Slam.update median {np.median(cost):.1f} ms, "
          f"p90 {np.percentile(cost, 90):.1f} ms; first tenth {np.median(cost[:tenth]):.1f} "
          f"ms, last tenth {np.median(cost[-tenth:]):.1f} ms")
    print(f"      one field refresh over the whole final mapped window ({window_cells} cells, "
          f"what refreshing around each scan's changes avoids): {refresh_ms:.0f} ms")
    field = run.slam.field
    far = float(getattr(field, "far_logp", math.nan))
    table = getattr(field, "table", None)
    best = float(table[0]) if table is not None else math.nan
    m = run.match[np.isfinite(run.match)]
    print(f"track: per-beam match (mean log-likelihood) median {np.median(m):.2f}, 1st "
          f"percentile {np.percentile(m, 1):.2f}, min {m.min():.2f} (perfect fit {best:.2f}, "
          f"nothing fits {far:.2f}); cloud std median {np.median(run.spread[:, 0]) * 100:.1f} "
          f"cm, {np.degrees(np.median(run.spread[:, 2])):.2f} deg")

    def clean(v: Any) -> Any:
        if isinstance(v, float) and math.isnan(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        return v

    out = {
        "log": str(log_path), "relations_file": str(rel_path), "scans": run.scans,
        "duration_s": log.duration_s, "range_limit_m": params.mapping.max_range,
        "grid": [g.width_cells, g.height_cells, g.resolution],
        "particles": params.filter.num_particles, "seed": args.seed,
        "overrides": args.overrides,
        "slam": slam.summary(), "odometry": odom.summary(),
        "published": {k: dict(zip(("trans_mean_m", "trans_std_m", "rot_mean_deg",
                                   "rot_std_deg"), v, strict=True))
                      for k, v in published.items()},
        "split": split,
        "wall_s": run.wall_s, "weighed": run.sensor_updates, "off_grid": run.off_grid,
        "update_median_ms": float(np.median(cost)),
        "update_p90_ms": float(np.percentile(cost, 90)),
        "update_first_tenth_ms": float(np.median(cost[:tenth])),
        "update_last_tenth_ms": float(np.median(cost[-tenth:])),
        "refresh_final_window_ms": refresh_ms, "final_window_cells": window_cells,
        "match_median": float(np.median(m)), "match_p1": float(np.percentile(m, 1)),
        "match_min": float(m.min()), "match_perfect": best, "match_far": far,
    }
    print(json.dumps(clean(out)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
