"""Botlab event 3 end to end in the simulator: explore the unknown maze, then return home; and
the same run decided alike with the truth topics absent."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from mbotd.config import load_config
from mbotd.events import Score, run_event


def test_event3_explores_the_maze_and_comes_home(
        tmp_path: Path, drop_truth: Callable[[], list[str]],
        verdict_of: Callable[[Score], dict[str, Any]]) -> None:
    cfg = load_config(None, [f"recording.directory='{tmp_path}'", "log.level='warning'"],
                      env={})
    s = run_event(cfg, 3, out=None)
    assert s.completed, s.reason
    assert s.details["truth"]["completed"], s.details["truth"]
    assert s.bumps == 0
    # Home again: the true final pose against the start pose.
    assert s.final_position_error_m is not None and s.final_position_error_m <= 0.05
    assert s.final_heading_error_deg is not None and s.final_heading_error_deg <= 5.0
    # The map covers the maze: most of its walls found, few walls where there are none.
    assert s.map_recall is not None and s.map_recall >= 0.9
    assert s.map_precision is not None and s.map_precision >= 0.8
    assert s.details["legs"] >= 10  # a maze is not explored from one spot
    # What the map lacks is split by cause, and the split adds up: unseen (exploration),
    # occupied beside a wall (faces on cell borders, a map a centimetre or two off), occupied
    # elsewhere (drift beyond a cell).
    d = s.details
    assert s.explored_fraction is not None and s.explored_fraction >= 0.85
    assert d["seen_fraction"] >= 0.99  # exploration left under 1 % unseen
    missing = d["missing_unseen"] + d["missing_beside_wall"] + d["missing_elsewhere"]
    assert abs(missing - (1 - s.explored_fraction)) < 1e-5
    assert abs(d["missing_unseen"] - (1 - d["seen_fraction"])) < 2e-6
    # SLAM's error against the truth over the whole run (7.0 cm RMS on this seed).
    assert 0.0 < d["slam_error_rms_m"] <= 0.09 and d["slam_error_max_m"] <= 0.2
    assert 30.0 < s.time_s < cfg.event.explore_time_limit_s
    # Without the truth topics the robot explores and decides exactly alike.
    drop_truth()
    r = run_event(cfg, 3, out=None)
    assert verdict_of(r) == verdict_of(s)
    assert r.bumps is None and r.final_position_error_m is None
