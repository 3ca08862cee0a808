"""Botlab events 1, 2 and 3 in the simulator over several seeds: their figures.

    python bench/bench_events.py [--seeds 0 1 2 3 4] [--events 1 2 3] [--set KEY=VALUE ...]

Prints one row per run (time, wall time and speed-up, bumps, final error, map precision and
recall) and a JSON line with every row. Runs under the virtual clock, as `mbotd event` does.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile

from mbotd.config import load_config
from mbotd.events import run_event


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--events", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="config override for every run (as mbotd --set)")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for n in args.events:
            for seed in args.seeds:
                cfg = load_config(None, [f"recording.directory='{d}'", f"run.seed={seed}",
                                         "log.level='error'", *args.overrides], env={})
                s = run_event(cfg, n, out=None)
                row = {k: getattr(s, k) for k in (
                    "event", "seed", "completed", "time_s", "wall_s", "bumps", "laps",
                    "checkpoints_reached", "checkpoints_total", "final_position_error_m",
                    "final_heading_error_deg", "map_precision", "map_recall")}
                row["speedup"] = round(s.time_s / s.wall_s, 1) if s.wall_s else None
                row["details"] = {k: v for k, v in s.details.items()
                                  if isinstance(v, (int, float, str, list))}
                rows.append(row)
                print(f"event {n} seed {seed}: completed={s.completed} time={s.time_s:.2f}s "
                      f"wall={s.wall_s:.2f}s ({row['speedup']}x) bumps={s.bumps} "
                      f"pos_err={s.final_position_error_m} head_err={s.final_heading_error_deg} "
                      f"P={s.map_precision} R={s.map_recall} {row['details'] or ''}",
                      file=sys.stderr)
    print(json.dumps({"bench": "events", "overrides": args.overrides, "runs": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
