"""SLAM on real MBot LCM logs, scored on motion capture: SLAM against the log's own estimates.

    python bench/bench_lcm_logs.py [LOG.log ...] [--seeds 0,1,2] [--particles N] [--no-lag]
                                   [--simulate 1000,1001]

Default logs: the botlab lidar logs with ``TRUE_POSE`` in ``../shared/botlab/lidar-logs/``
relative to the repository root. Each log runs through ``slam-log``'s path (the reader of
:mod:`mbotd.io.lcm`, the scans motion-compensated, the present SLAM with its defaults) once per
seed and per odometry source (``auto``, the default: gyrodometry when the log has ticks and
gyro; the log's ODOMETRY; mbotd's gyrodometry over its ticks and gyro). Printed: for each,
the ATE (first poses aligned, RMS translation and heading, final error) of SLAM, with the
log's ODOMETRY and its ``SLAM_POSE`` as the baselines of the same run, the odometry's time
shift (estimated as ``slam-log`` does, unless ``--no-lag``), the wall time, and the ATE of
SLAM, ODOMETRY and SLAM_POSE with the lever arm to TRUE_POSE's origin fitted to each
(``truth.lever_arm``), and against TRUE_POSE moved to its turning centre found from the truth
and the ticks alone (``truth.at_turning_centre``); then one JSON line with every figure.
Nothing is tuned to a log: the SLAM parameters are the defaults with the settings derived
from the log.

``--simulate SEEDS``: the check that cannot overfit. Per seed, event 1 (the 1 m square) runs
in the simulator with its lidar set to the moving real log's beam count and scan rate (its
median beams per scan and median scan spacing), the recording is written as an LCM log
(:mod:`mbotd.io.lcm_export`, gyro in deg/s as the 2017 MBots logged it) and goes through the
same rows as the real logs, scored on the simulator's truth.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mbotd.slam.numba_cache import configure_cache  # noqa: E402

configure_cache(None)

LOGS = ROOT.parent / "shared" / "botlab" / "lidar-logs"


def run_one(path: Path, seed: int, odometry: str, particles: int | None,
            auto_lag: bool = True) -> dict[str, Any]:
    from mbotd.datasets.botlab import lag_corrected_log, log_odometry_at, truth_report
    from mbotd.datasets.formats import ReadOptions, read_slam_log
    from mbotd.datasets.slam_log import log_slam_params, run_slam_log

    t0 = time.perf_counter()
    src = read_slam_log(path, ReadOptions(odometry=odometry))
    params = log_slam_params(src.log, (), particles)
    r = run_slam_log(src.log, params, np.random.default_rng(seed))
    assert src.lcm is not None and src.odometry is not None
    raw = r
    # as slam-log does by default (--odometry-lag auto): time the odometry, run again
    lag, shifted = lag_corrected_log(src.lcm, src.odometry, r.stamps, r.poses[:, 2],
                                     None if auto_lag else 0)
    if shifted is not None:
        r = run_slam_log(shifted, log_slam_params(shifted, (), particles),
                         np.random.default_rng(seed))
    base = log_odometry_at(src.lcm, raw.stamps)
    tr = truth_report(src.lcm, r.stamps, r.poses, raw.odometry if base is None else base,
                      raw.stamps, raw.odometry if src.odometry_source == "gyro" else None)
    return {"log": path.name, "seed": seed, "odometry": odometry,
            "odometry_used": src.odometry_source, "gyro_unit": src.gyro_unit,
            "scans": r.scans,
            "odometry_lag_s": lag / 1e9, "wall_s": round(time.perf_counter() - t0, 3),
            "truth": tr}


def simulated_logs(real: Path, seeds: list[int], work: Path) -> list[Path]:
    """Event 1 per seed with the lidar of ``real`` (beams and rate), exported as LCM logs."""
    import subprocess
    import tempfile

    from mbotd.datasets.botlab import scan_period_ns
    from mbotd.io.lcm import read_lcm_log
    from mbotd.io.lcm_export import export_lcm

    log = read_lcm_log(real)
    beams = int(np.median([len(s) for s in log.lidar]))
    rate = 1e9 / scan_period_ns(log)
    out: list[Path] = []
    for seed in seeds:
        dest = work / f"sim_event1_seed{seed}_{beams}beams_{rate:.2f}hz.log"
        if not dest.exists():
            with tempfile.TemporaryDirectory(dir=work) as d:
                subprocess.run([sys.executable, "-m", "mbotd.cli", "event", "--number", "1",
                                "--seed", str(seed), "--json",
                                "--set", f"sim_lidar.rotation_hz={rate!r}",
                                "--set", f"sim_lidar.sample_rate_hz={rate * beams!r}",
                                "--set", f"recording.directory={d!r}"],
                               check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
                rec = sorted(Path(d).glob("*.msgpack"))[-1]
                export_lcm(rec, dest)
        out.append(dest)
    return out


def _most_moving(logs: list[Path]) -> Path:
    """The log whose ODOMETRY travels farthest (the moving one, whatever its name)."""
    from mbotd.io.lcm import ODOMETRY, read_lcm_log

    def travel(p: Path) -> float:
        odo = read_lcm_log(p).poses.get(ODOMETRY)
        if odo is None or len(odo) < 2:
            return 0.0
        return float(np.hypot(*np.diff(odo.xyt[:, :2], axis=0).T).sum())

    return max(logs, key=travel)


def _cm(v: float | None) -> str:
    return "-" if v is None else f"{v * 100:.2f}cm"


def _deg(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}"


def _arm(t: dict[str, Any], key: str, block: str = "lever_arm") -> str:
    """The ATE (cm) in ``block``: ``lever_arm`` (the arm to TRUE_POSE's origin fitted per
    estimate) or ``at_turning_centre`` (TRUE_POSE moved to its truth-only turning centre), or
    '-'."""
    s = (t.get(block) or {}).get(key)
    return "-" if not s else f"{s['ate_translation_rms_m'] * 100:.2f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("logs", nargs="*", type=Path)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--particles", type=int, default=None)
    ap.add_argument("--no-lag", action="store_true",
                    help="the odometry as the clock puts it (slam-log --odometry-lag none)")
    ap.add_argument("--simulate", default="", metavar="SEEDS",
                    help="also event 1 in the simulator on these seeds with the moving real "
                    "log's lidar, exported as LCM logs (module docstring)")
    ap.add_argument("--work", type=Path, default=ROOT / "out" / "bench_lcm_logs",
                    help="where the simulated logs are kept (default out/bench_lcm_logs)")
    a = ap.parse_args()
    logs = a.logs or sorted(LOGS.glob("*.log"))
    if not logs:
        print(f"no logs given and none at {LOGS}", file=sys.stderr)
        return 2
    if a.simulate:
        a.work.mkdir(parents=True, exist_ok=True)
        logs = [*logs, *simulated_logs(_most_moving(logs),
                                       [int(s) for s in a.simulate.split(",")], a.work)]
    seeds = [int(s) for s in a.seeds.split(",")]
    rows: list[dict[str, Any]] = []
    for path in logs:
        first = run_one(path, seeds[0], "auto", a.particles, not a.no_lag)
        if first["truth"] is None:
            print(f"{path.name}: no TRUE_POSE, skipped")
            continue
        rows.append(first)
        for odo in ("auto", "log", "gyro"):
            for seed in seeds:
                if (odo, seed) != ("auto", seeds[0]):
                    rows.append(run_one(path, seed, odo, a.particles, not a.no_lag))
    print(f"{'log':<40} {'odometry':<8} {'seed':>4}  {'SLAM ATE':>9} {'head':>6} {'final':>7}"
          f"  {'odo ATE':>8} {'head':>6}  {'SLAM_POSE':>9} {'head':>6}  {'wall s':>6}"
          f"  {'lag s':>5}  {'arm: SLAM':>9} {'odo':>6} {'S_POSE':>6}"
          f"  {'ctr: SLAM':>9} {'odo':>6} {'S_POSE':>6}")
    for r in rows:
        t = r["truth"]
        o, s = t["odometry"], t["slam_pose"] or {}
        print(f"{r['log']:<40} {r['odometry']:<8} {r['seed']:>4}  "
              f"{t['ate_translation_rms_m'] * 100:7.2f}cm {t['ate_heading_rms_deg']:6.2f} "
              f"{t['final_error_m'] * 100:5.1f}cm  {o['ate_translation_rms_m'] * 100:6.2f}cm "
              f"{o['ate_heading_rms_deg']:6.2f}  "
              f"{_cm(s.get('ate_translation_rms_m')):>9} "
              f"{_deg(s.get('ate_heading_rms_deg')):>6}  {r['wall_s']:6.1f}  "
              f"{r['odometry_lag_s']:5.2f}  {_arm(t, 'slam'):>9} {_arm(t, 'odometry'):>6} "
              f"{_arm(t, 'slam_pose'):>6}  {_arm(t, 'slam', 'at_turning_centre'):>9} "
              f"{_arm(t, 'odometry', 'at_turning_centre'):>6} "
              f"{_arm(t, 'slam_pose', 'at_turning_centre'):>6}")
    summary: dict[str, Any] = {}
    for key in sorted({(r["log"], r["odometry"]) for r in rows}):
        sel = [r["truth"]["ate_translation_rms_m"] for r in rows
               if (r["log"], r["odometry"]) == key]
        summary[f"{key[0]}:{key[1]}"] = {"median_ate_m": statistics.median(sel),
                                         "max_ate_m": max(sel), "runs": len(sel)}
    print(json.dumps({"bench": "lcm_logs", "runs": rows, "summary": summary},
                     separators=(",", ":")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
