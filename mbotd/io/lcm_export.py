"""An mbotd recording written as a botlab LCM log: a simulated run read back as a real one.

The inverse of :mod:`mbotd.io.lcm_import`, for the channels ``slam-log`` reads. A simulated
run exported this way goes through exactly the reader, the beam timing, the odometry choice,
the lag estimate and the truth score that real MBot logs go through, with the simulator's
truth as ``TRUE_POSE`` (at the robot's centre: no lever arm), so a change to the log input
side can be checked on data it was not made on.

=====================  ===========================  ===========================================
topic                  LCM channel                  as
=====================  ===========================  ===========================================
``lidar/scan``         ``LIDAR`` (``lidar_t``)      utime = the scan's last sample time, the
                                                    samples in the order taken, thetas
                                                    clockwise (``-angles``), ``times[]`` the
                                                    samples' own, intensities the quality
``odom``               ``ODOMETRY``                 the robot's own odometry
``pico/telemetry``     ``MBOT_ENCODERS`` and        cumulative ticks and their deltas; gyro
                       ``MBOT_IMU``                 (``gyro_unit``, deg/s by default as the
                                                    2017-2022 MBots logged it) and accel
``sim/true_pose``      ``TRUE_POSE``                the simulator's truth
``control/cmd_vel``    ``MBOT_MOTOR_COMMAND``       trans_v, angular_v
=====================  ===========================  ===========================================

Times: utime = :data:`EPOCH_US` + the recording's time (µs); each event is received
:data:`DELIVERY_US` after its utime, so every channel's lower envelope is the same.
"""

from __future__ import annotations

import math
import os
import struct
from pathlib import Path
from typing import Any

import numpy as np

from mbotd import messages as m
from mbotd.errors import UserError
from mbotd.io.lcm import (
    ENCODERS,
    FINGERPRINTS,
    IMU,
    LIDAR,
    MOTOR_COMMAND,
    ODOMETRY,
    TRUE_POSE,
)
from mbotd.io.lcm_import import GYRO_UNITS, write_atomically

EPOCH_US = 1_512_700_000_000_000
"""utime of the recording's time 0 (December 2017, the era of the shared 2017 logs)."""
DELIVERY_US = 1_000
"""Receive time after utime on every channel (1 ms)."""


def _pose(type_name: str, ut: int, x: float, y: float, th: float) -> bytes:
    return FINGERPRINTS[type_name] + struct.pack(">qfff", ut, x, y, th)


def _lidar(ut: int, f: m.Scan) -> bytes:
    k = np.argsort(f.times, kind="stable")
    r = np.asarray(f.ranges, dtype=np.float32)[k]
    th = (-np.asarray(f.angles, dtype=np.float64)[k]).astype(np.float32)
    t = (EPOCH_US * 1000 + np.asarray(f.times, dtype=np.int64)[k]) // 1000
    q = np.asarray(f.quality, dtype=np.float32)[k]
    return (FINGERPRINTS["lidar_t"] + struct.pack(">qi", ut, r.shape[0])
            + r.astype(">f4").tobytes() + th.astype(">f4").tobytes()
            + t.astype(">i8").tobytes() + q.astype(">f4").tobytes())


def lcm_events(frames: list[tuple[int, str, m.Frame]], gyro_unit: str = "deg"
               ) -> list[tuple[int, str, bytes]]:
    """``(receive utime, channel, payload)`` for every frame LCM carries (module docstring),
    receive-time order."""
    if gyro_unit not in GYRO_UNITS:
        raise UserError(f"gyro unit {gyro_unit}: expected one of {', '.join(GYRO_UNITS)}")
    to_unit = 1.0 / GYRO_UNITS[gyro_unit]
    out: list[tuple[int, int, str, bytes]] = []
    for order, (t, topic, f) in enumerate(frames):
        ut = EPOCH_US + int(t) // 1000
        if topic == "lidar/scan" and isinstance(f, m.Scan):
            if f.times.shape[0] == 0:
                continue
            ut = EPOCH_US + int(np.max(f.times)) // 1000
            out.append((ut, order, LIDAR, _lidar(ut, f)))
        elif topic == "odom" and isinstance(f, m.Odometry):
            out.append((ut, order, ODOMETRY, _pose("odometry_t", ut, f.x, f.y, f.theta)))
        elif topic == "sim/true_pose" and isinstance(f, m.Pose):
            out.append((ut, order, TRUE_POSE, _pose("pose_xyt_t", ut, f.x, f.y, f.theta)))
        elif topic == "pico/telemetry" and isinstance(f, m.Telemetry):
            out.append((ut, order, ENCODERS, FINGERPRINTS["mbot_encoder_t"] + struct.pack(
                ">qqqhh", ut, f.left_ticks, f.right_ticks,
                max(-32768, min(32767, f.left_delta)), max(-32768, min(32767, f.right_delta)))))
            gyro = (f.gyro_x * to_unit, f.gyro_y * to_unit, f.gyro_z * to_unit)
            out.append((ut, order, IMU, FINGERPRINTS["mbot_imu_t"] + struct.pack(
                ">q13f", ut, *gyro, f.accel_x, f.accel_y, f.accel_z, *([0.0] * 6), 25.0)))
        elif topic == "control/cmd_vel" and isinstance(f, m.CmdVel):
            out.append((ut, order, MOTOR_COMMAND, FINGERPRINTS["mbot_motor_command_t"]
                        + struct.pack(">qff", ut, f.v, f.omega)))
    out.sort(key=lambda e: (e[0], e[1]))
    return [(ut + DELIVERY_US, ch, data) for ut, _, ch, data in out]


def export_lcm(recording: str | os.PathLike[str], path: str | os.PathLike[str],
               gyro_unit: str = "deg") -> dict[str, Any]:
    """Write ``recording`` as an LCM log at ``path`` (never overwritten; a temporary file
    first, so a failure leaves nothing); returns the events written per channel."""
    import lcm

    from mbotd.io.recording import RecordingReader

    out = Path(path)
    if out.exists():
        raise UserError(f"{out}: file exists (logs are never overwritten)")
    reader = RecordingReader.open(recording)
    frames = [(rec.t, rec.topic, rec.frame) for rec in reader.records()]
    events = lcm_events(frames, gyro_unit)
    if not any(ch == LIDAR for _, ch, _ in events):
        raise UserError(f"{recording}: no lidar/scan frames: nothing for an LCM laser log")
    def write(tmp: Path) -> dict[str, int]:
        counts: dict[str, int] = {}
        log = lcm.EventLog(str(tmp), "w", overwrite=True)
        try:
            for ut, ch, data in events:
                log.write_event(ut, ch, data)
                counts[ch] = counts.get(ch, 0) + 1
        finally:
            log.close()
        return counts

    counts = write_atomically(out, write)
    return {"output": str(out), "events": sum(counts.values()), "channels": counts,
            "gyro_unit": gyro_unit, "scans": counts.get(LIDAR, 0),
            "duration_s": (events[-1][0] - events[0][0]) / 1e6 if events else math.nan}
