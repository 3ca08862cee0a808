"""Botlab events in the simulator over several seeds: their figures.

    python bench/bench_events.py [--seeds 0 1 2 3 4] [--events 1 2 3 4] [--kidnap -1 0 1 2 3]
                                 [--set KEY=VALUE ...]

Prints one row per run (time, wall time and speed-up, bumps, final error, map precision and
recall; for event 4 also the time to converge, the localization error at convergence and the
relocalizations), a summary per event, and a JSON line with every row. Event 4 runs once per
seed and kidnap pose (``event.kidnap_seed``: -1 is the world's start). Runs under the virtual
clock, as `mbotd event` does.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from typing import Any

from mbotd.config import load_config
from mbotd.events import AVAILABLE, run_event


def summary(n: int, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Completion rate and the spread of the figures over one event's runs."""

    def spread(key: str) -> dict[str, float] | None:
        vals = [float(r[key]) for r in rows if r.get(key) is not None]
        if not vals:
            return None
        return {"median": round(statistics.median(vals), 4), "max": round(max(vals), 4),
                "min": round(min(vals), 4)}

    out: dict[str, Any] = {"event": n, "runs": len(rows),
                           "completed": sum(bool(r["completed"]) for r in rows),
                           "bumps": sum(int(r["bumps"]) for r in rows)}
    keys = ["time_s", "final_position_error_m"]
    if n == 4:
        keys += ["localized_s", "localization_error_m", "localization_heading_error_deg",
                 "relocalizations"]
    else:
        keys += ["final_heading_error_deg", "map_precision", "map_recall"]
    for k in keys:
        out[k] = spread(k)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--events", type=int, nargs="+", default=list(AVAILABLE))
    ap.add_argument("--kidnap", type=int, nargs="+", default=[-1, 0, 1, 2, 3],
                    help="event 4: kidnap seeds (-1: the world's start pose)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="config override for every run (as mbotd --set)")
    args = ap.parse_args()
    rows = []
    summaries = []
    with tempfile.TemporaryDirectory() as d:
        for n in args.events:
            event_rows = []
            for seed in args.seeds:
                for kidnap in (args.kidnap if n == 4 else [None]):
                    extra = [] if kidnap is None else [f"event.kidnap_seed={kidnap}"]
                    cfg = load_config(None, [f"recording.directory='{d}'", f"run.seed={seed}",
                                             "log.level='error'", *extra, *args.overrides],
                                      env={})
                    s = run_event(cfg, n, out=None)
                    row = {k: getattr(s, k) for k in (
                        "event", "seed", "completed", "time_s", "wall_s", "bumps", "laps",
                        "checkpoints_reached", "checkpoints_total", "final_position_error_m",
                        "final_heading_error_deg", "map_precision", "map_recall")}
                    row["speedup"] = round(s.time_s / s.wall_s, 1) if s.wall_s else None
                    row["details"] = {k: v for k, v in s.details.items()
                                      if isinstance(v, (int, float, str, list))}
                    line = (f"event {n} seed {seed}: completed={s.completed} "
                            f"time={s.time_s:.2f}s wall={s.wall_s:.2f}s ({row['speedup']}x) "
                            f"bumps={s.bumps} pos_err={s.final_position_error_m}")
                    if n == 4:
                        dt = s.details
                        row.update(kidnap_seed=kidnap, localized_s=dt.get("localized_s"),
                                   localization_error_m=dt.get("localization_error_m"),
                                   localization_heading_error_deg=dt.get(
                                       "localization_heading_error_deg"),
                                   relocalizations=dt.get("relocalizations"))
                        line += (f" kidnap={kidnap} localized={row['localized_s']}s "
                                 f"loc_err={row['localization_error_m']} "
                                 f"loc_head_err={row['localization_heading_error_deg']} "
                                 f"relocalizations={row['relocalizations']}")
                    else:
                        line += (f" head_err={s.final_heading_error_deg} "
                                 f"P={s.map_precision} R={s.map_recall}")
                        if row["details"]:
                            line += f" {row['details']}"
                    if not s.completed:
                        line += f" ({s.reason})"
                    print(line, file=sys.stderr)
                    rows.append(row)
                    event_rows.append(row)
            sm = summary(n, event_rows)
            summaries.append(sm)
            print(f"event {n}: {sm['completed']}/{sm['runs']} completed, {sm['bumps']} bumps, "
                  + ", ".join(f"{k} {v['median']} median / {v['max']} max"
                              for k, v in sm.items() if isinstance(v, dict)), file=sys.stderr)
    print(json.dumps({"bench": "events", "overrides": args.overrides, "runs": rows,
                      "summary": summaries}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
