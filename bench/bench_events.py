"""Botlab events in the simulator over many seeds: success rate, failures and their figures.

    python bench/bench_events.py [--seeds 0-4] [--seeds-event3 SPEC] [--events 1 2 3 4]
                                 [--kidnap -1 0 1 2 3 | --kidnap seed] [--jobs N]
                                 [--mazes N [--maze-seeds SPEC] [--maze-size COLS ROWS]]
                                 [--set KEY=VALUE ...]
    python bench/bench_events.py --many --jobs 2     # seeds 1000-1099 (event 3: 1000-1019)

Seed specs are lists of numbers and ranges (``0 1 2``, ``1000-1099``). Prints one line per run
as it ends (with a running count), a summary per event (completed, bumps, the event's verdict
against the truth scorer's, every failure with its reason, the spread of the figures) and a
JSON line with every row. Event 4 runs once per seed and kidnap pose (``event.kidnap_seed``:
-1 is the world's start; ``--kidnap seed`` puts each run at the kidnap pose of its own seed).
Runs under the virtual clock, as `mbotd event` does; ``--jobs`` runs that many at once in
worker processes (each run is deterministic, so the figures do not depend on it).

``--mazes N`` adds event 3 in N random mazes drawn at run time by
:func:`mbotd.sim.worldgen.random_maze_world` (8 x 8 cells with loops by default; maze seeds
0..N-1, or ``--maze-seeds``; each run's ``run.seed`` is its maze's seed), summarised apart as
"event 3 mazes" with precision, recall and explored_fraction per maze.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import shutil
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

from mbotd.events import AVAILABLE

ROW_KEYS = ("event", "seed", "completed", "reason", "time_s", "wall_s", "bumps", "laps",
            "checkpoints_reached", "checkpoints_total", "final_position_error_m",
            "final_heading_error_deg", "map_precision", "map_recall", "explored_fraction")


def seed_list(specs: list[str]) -> list[int]:
    """``["0", "3-5"]`` -> ``[0, 3, 4, 5]``."""
    out: list[int] = []
    for spec in specs:
        for part in spec.split(","):
            if not part:
                continue
            a, sep, b = part.partition("-")
            lo, hi = int(a), int(b) if sep else int(a)
            if hi < lo:
                raise argparse.ArgumentTypeError(f"seed range {part!r} is empty")
            out += list(range(lo, hi + 1))
    return out


Job = tuple[int, int, int | None, list[str], str, str | None]
"""(event, seed, kidnap seed, overrides, scratch directory, world file or None)."""


def run_one(job: Job) -> dict[str, Any]:
    """One event run in this process: its row."""
    from mbotd.config import load_config
    from mbotd.events import run_event

    n, seed, kidnap, overrides, parent, world = job
    # A directory per run: the recorder's quota sweep lists its directory, and a run in another
    # worker deleting its own recording meanwhile made that sweep fail (FileNotFoundError).
    directory = tempfile.mkdtemp(prefix=f"e{n}-{seed}-", dir=parent)
    extra = [] if kidnap is None else [f"event.kidnap_seed={kidnap}"]
    cfg = load_config(None, [f"recording.directory='{directory}'", f"run.seed={seed}",
                             "log.level='error'", *extra, *overrides], env={})
    s = run_event(cfg, n, world, out=None)
    for f in [s.recording, *s.map_files]:  # as `mbotd event` would run it, without the files
        if f:
            Path(f).unlink(missing_ok=True)
    shutil.rmtree(directory, ignore_errors=True)
    row = {k: getattr(s, k) for k in ROW_KEYS}
    row["world"] = s.world
    row["maze"] = world is not None
    row["speedup"] = round(s.time_s / s.wall_s, 1) if s.wall_s else None
    truth = s.details.get("truth") or {}
    row["truth_completed"] = truth.get("completed")
    row["truth_reason"] = truth.get("reason")
    row["details"] = {k: v for k, v in s.details.items()
                      if k != "truth" and isinstance(v, (int, float, str, list))}
    if n == 4:
        d = s.details
        row.update(kidnap_seed=kidnap, localized_s=d.get("localized_s"),
                   localization_error_m=d.get("localization_error_m"),
                   localization_heading_error_deg=d.get("localization_heading_error_deg"),
                   relocalizations=d.get("relocalizations"))
    return row


def line(row: dict[str, Any]) -> str:
    n = row["event"]
    where = f" maze {row['world']}" if row.get("maze") else ""
    text = (f"event {n}{where} seed {row['seed']}: completed={row['completed']} "
            f"time={row['time_s']:.2f}s wall={row['wall_s']:.2f}s ({row['speedup']}x) "
            f"bumps={row['bumps']} pos_err={row['final_position_error_m']}")
    if n == 4:
        text += (f" kidnap={row['kidnap_seed']} localized={row['localized_s']}s "
                 f"loc_err={row['localization_error_m']} "
                 f"loc_head_err={row['localization_heading_error_deg']} "
                 f"relocalizations={row['relocalizations']}")
    else:
        text += (f" head_err={row['final_heading_error_deg']} "
                 f"P={row['map_precision']} R={row['map_recall']}")
        if n == 3:
            d = row["details"]
            text += (f" explored={row['explored_fraction']} (missing: unseen "
                     f"{d.get('missing_unseen')}, beside walls {d.get('missing_beside_wall')}, "
                     f"elsewhere {d.get('missing_elsewhere')}) slam_err rms "
                     f"{d.get('slam_error_rms_m')} max {d.get('slam_error_max_m')}")
    if row["truth_completed"] != row["completed"]:
        text += f" TRUTH DISAGREES: {row['truth_reason']}"
    if not row["completed"]:
        text += f" ({row['reason']})"
    return text


def summary(n: int, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Completion rate, failures and the spread of the figures over one event's runs."""

    def spread(key: str) -> dict[str, float] | None:
        vals = [float(r[key]) for r in rows if r.get(key) is not None]
        if not vals:
            return None
        return {"median": round(statistics.median(vals), 4), "max": round(max(vals), 4),
                "min": round(min(vals), 4)}

    out: dict[str, Any] = {
        "event": n, "runs": len(rows), "mazes": any(r.get("maze") for r in rows),
        "completed": sum(bool(r["completed"]) for r in rows),
        "bumps": sum(int(r["bumps"] or 0) for r in rows),
        "runs_with_bumps": [r["seed"] for r in rows if r["bumps"]],
        "truth_disagrees": [r["seed"] for r in rows if r["truth_completed"] != r["completed"]],
        "failures": [{"seed": r["seed"], "kidnap_seed": r.get("kidnap_seed"),
                      "reason": r["reason"], "truth_reason": r["truth_reason"]}
                     for r in rows if not r["completed"]],
    }
    keys = ["time_s", "final_position_error_m"]
    if n == 4:
        keys += ["localized_s", "localization_error_m", "localization_heading_error_deg",
                 "relocalizations"]
    else:
        keys += ["final_heading_error_deg", "map_precision", "map_recall"]
    if n == 3:
        keys.append("explored_fraction")
        for k in ("missing_unseen", "missing_beside_wall", "missing_elsewhere",
                  "slam_error_rms_m", "slam_error_max_m"):
            for r in rows:
                r[k] = r["details"].get(k)
            keys.append(k)
    for k in keys:
        out[k] = spread(k)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", nargs="+", default=["0-4"], metavar="SPEC",
                    help="run seeds: numbers and ranges (default 0-4)")
    ap.add_argument("--seeds-event3", nargs="+", default=None, metavar="SPEC",
                    help="event 3's seeds (default: --seeds; event 3 takes longest)")
    ap.add_argument("--many", action="store_true",
                    help="the success set: seeds 1000-1099, event 3 1000-1019, event 4 at "
                    "each seed's own kidnap pose")
    ap.add_argument("--events", type=int, nargs="+", default=None,
                    help="events to run on --seeds (default: all; none with --mazes alone)")
    ap.add_argument("--kidnap", nargs="+", default=["-1", "0", "1", "2", "3"],
                    help="event 4: kidnap seeds (-1: the world's start pose), or 'seed': "
                    "each run's own seed")
    ap.add_argument("--jobs", type=int, default=1, help="runs at once (worker processes)")
    ap.add_argument("--mazes", type=int, default=0, metavar="N",
                    help="also run event 3 in N random worldgen mazes (generated now; "
                    "see --maze-seeds, --maze-size)")
    ap.add_argument("--maze-seeds", nargs="+", default=None, metavar="SPEC",
                    help="the mazes' seeds (default 0..N-1; sets N when --mazes is absent)")
    ap.add_argument("--maze-size", type=int, nargs=2, default=[8, 8], metavar=("COLS", "ROWS"),
                    help="maze size in cells (default 8 8)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="config override for every run (as mbotd --set)")
    args = ap.parse_args()
    if args.events is None:
        args.events = [] if (args.mazes or args.maze_seeds) else list(AVAILABLE)
    if args.many:
        args.seeds, args.seeds_event3, args.kidnap = ["1000-1099"], ["1000-1019"], ["seed"]
    try:
        seeds = seed_list(args.seeds)
        seeds3 = seed_list(args.seeds_event3) if args.seeds_event3 else seeds
        maze_seeds = seed_list(args.maze_seeds) if args.maze_seeds else list(range(args.mazes))
    except (ValueError, argparse.ArgumentTypeError) as e:
        ap.error(f"--seeds: {e}")
    if args.mazes < 0:
        ap.error(f"--mazes {args.mazes}: expected a number of mazes >= 0")
    if args.maze_seeds and args.mazes and len(maze_seeds) != args.mazes:
        ap.error(f"--mazes {args.mazes} does not match the {len(maze_seeds)} --maze-seeds")
    if min(args.maze_size) < 2:
        ap.error(f"--maze-size {args.maze_size}: a maze needs at least 2 x 2 cells")
    own_kidnap = args.kidnap == ["seed"]
    kidnaps = [] if own_kidnap else [int(k) for k in args.kidnap]
    with tempfile.TemporaryDirectory() as d:
        jobs: list[Job] = []
        for n in args.events:
            for seed in seeds3 if n == 3 else seeds:
                ks: list[int | None] = [None] if n != 4 else [seed] if own_kidnap else \
                    list(kidnaps)
                jobs += [(n, seed, k, args.overrides, d, None) for k in ks]
        if maze_seeds:
            from mbotd.sim.worldgen import random_maze_world, write_world

            cols, nrows = args.maze_size
            for seed in maze_seeds:
                w = random_maze_world(seed, cols, nrows)
                print(f"maze {w.name}: {w.description}", file=sys.stderr, flush=True)
                jobs.append((3, seed, None, args.overrides, d, str(write_world(w, Path(d)))))
        rows: list[dict[str, Any]] = []
        if args.jobs > 1:
            with concurrent.futures.ProcessPoolExecutor(args.jobs) as pool:
                futures = [pool.submit(run_one, j) for j in jobs]
                for k, fut in enumerate(concurrent.futures.as_completed(futures), 1):
                    rows.append(fut.result())
                    print(f"[{k}/{len(jobs)}] {line(rows[-1])}", file=sys.stderr, flush=True)
        else:
            for k, j in enumerate(jobs, 1):
                rows.append(run_one(j))
                print(f"[{k}/{len(jobs)}] {line(rows[-1])}", file=sys.stderr, flush=True)
    rows.sort(key=lambda r: (r["maze"], r["event"], r["seed"], r.get("kidnap_seed") or -2))
    summaries = []
    groups = [(n, False) for n in args.events] + ([(3, True)] if maze_seeds else [])
    for n, mazes in groups:
        sm = summary(n, [r for r in rows if r["event"] == n and r["maze"] == mazes])
        if not sm["runs"]:
            continue
        summaries.append(sm)
        print(f"event {n}{' mazes' if mazes else ''}: {sm['completed']}/{sm['runs']} "
              f"completed, {sm['bumps']} bumps "
              f"{sm['runs_with_bumps'] or ''}, verdict differs from the truth's on "
              f"{len(sm['truth_disagrees'])} {sm['truth_disagrees'] or ''}; "
              + ", ".join(f"{k} {v['median']} median / {v['max']} max"
                          for k, v in sm.items() if isinstance(v, dict)), file=sys.stderr)
        for f in sm["failures"]:
            kid = f" kidnap {f['kidnap_seed']}" if f["kidnap_seed"] is not None else ""
            print(f"  failed: seed {f['seed']}{kid}: {f['reason']}", file=sys.stderr)
    print(json.dumps({"bench": "events", "command": " ".join(sys.argv[1:]),
                      "overrides": args.overrides, "runs": rows, "summary": summaries}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
