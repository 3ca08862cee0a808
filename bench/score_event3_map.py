"""Score a saved event-3 map against its world, with the shortfall split by cause.

    python bench/score_event3_map.py MAP [--world event3] [--start X Y]

MAP is any map file ``mbotd`` writes (``.map``, or ``.yaml`` + PGM): the map an event saved
beside its recording, or one ``mbotd replay REC --slam --save-map MAP`` rebuilt from a
recording with other settings (so a map's pose error and its mapping can be told apart: the
same scans re-mapped at other poses or with another ``slam.mapping.hit_depth``). Prints the
truth scorer's figures (``explored_fraction``, ``missing_unseen``, ``missing_beside_wall``,
``missing_elsewhere``, precision, recall over the reachable walls) and a JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("map", help="the map file (.map or .yaml)")
    ap.add_argument("--world", default="event3",
                    help="the world it was made in: a shipped name or a .toml (default event3)")
    ap.add_argument("--start", type=float, nargs=2, default=None, metavar=("X", "Y"),
                    help="where exploration started (default: the world's start)")
    ap.add_argument("--footprint", type=float, default=0.1,
                    help="robot footprint radius, m (robot.footprint_radius; default 0.1)")
    args = ap.parse_args()
    from mbotd.errors import UserError
    from mbotd.events.score import exploration_figures, reachable_free
    from mbotd.maps import MapFormatError, load_map
    from mbotd.scoring import map_scores
    from mbotd.sim.world import load_world

    try:
        world = load_world(args.world, args.footprint)
        grid = load_map(args.map)
    except (UserError, MapFormatError, OSError) as e:
        print(f"score_event3_map: {e}", file=sys.stderr)
        return 2
    sx, sy = args.start if args.start else world.start[:2]
    reach = reachable_free(world.grid, (sx, sy), args.footprint)
    fig = exploration_figures(grid, world.grid, reach)
    precision, _ = map_scores(grid, world.grid)
    out = {"map": args.map, "world": world.name, "map_precision": precision,
           "map_recall": fig["recall_reachable"], **{k: v for k, v in fig.items()
                                                      if k != "recall_reachable"}}
    for k, v in out.items():
        print(f"{k}: {v}", file=sys.stderr)
    print(json.dumps({"bench": "score_event3_map", **out}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
