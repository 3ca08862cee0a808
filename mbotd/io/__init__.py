"""File formats: one reader/writer module per format, behind one suffix table (:data:`FORMATS`).

After python-can's ``can/io``: a module per format (``carmen.py``, ``lcm.py`` + ``lcm_import.py``,
``botlab_map.py``, ``pgm_yaml.py``, ``tum.py``, ``mcap.py``; recordings are
:mod:`mbotd.io.recording`), and this table from file suffix to format. What opens a file by its
suffix goes through :func:`format_for`, so an unknown suffix gets one clear error naming every
format of that kind, and a new format is one module plus one row here.

Readers and writers are named as ``module:function`` and imported only when used: importing
``mbotd.io`` costs nothing, and a format's dependencies (yaml, lcm, mcap) load with it alone.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mbotd.errors import UserError

if TYPE_CHECKING:
    from mbotd.io.carmen import CarmenLog
    from mbotd.io.lcm import LcmLog, PoseSeries
    from mbotd.maps import OccupancyGrid

MAP = "map"
LASER_LOG = "laser log"
TRAJECTORY = "trajectory"
RECORDING = "recording"
EXPORT = "export"


@dataclass(frozen=True, slots=True)
class Format:
    """One file format: what it holds, what it is, and its reader and writer."""

    kind: str
    """What a file of this format holds: MAP, LASER_LOG, TRAJECTORY, RECORDING, EXPORT."""
    what: str
    reader: str | None = None
    """``module:function`` that reads a file of this format (None: write-only)."""
    writer: str | None = None
    """``module:function`` that writes one (None: read-only)."""

    def _load(self, ref: str | None, verb: str, path: Path) -> Callable[..., Any]:
        if ref is None:
            raise UserError(f"{path}: mbotd does not {verb} {self.what} files")
        module, _, name = ref.partition(":")
        fn: Callable[..., Any] = getattr(importlib.import_module(module), name)
        return fn

    def read_fn(self, path: Path) -> Callable[..., Any]:
        return self._load(self.reader, "read", path)

    def write_fn(self, path: Path) -> Callable[..., Any]:
        return self._load(self.writer, "write", path)


FORMATS: dict[str, Format] = {
    ".msgpack": Format(RECORDING, "mbotd recording (framed msgpack, crash-tolerant)",
                       "mbotd.io.recording:RecordingReader", "mbotd.io.recording:RecordingWriter"),
    ".map": Format(MAP, "botlab map (text log-odds)",
                   "mbotd.io.botlab_map:load", "mbotd.io.botlab_map:save"),
    ".yaml": Format(MAP, "ROS map_server map (YAML + PGM)",
                    "mbotd.io.pgm_yaml:load", "mbotd.io.pgm_yaml:save"),
    ".yml": Format(MAP, "ROS map_server map (YAML + PGM)",
                   "mbotd.io.pgm_yaml:load", "mbotd.io.pgm_yaml:save"),
    ".clf": Format(LASER_LOG, "CARMEN log (FLASER, ROBOTLASER1)",
                   "mbotd.io.carmen:read_laser_log"),
    ".log": Format(LASER_LOG, "botlab LCM event log (LIDAR, ODOMETRY; TRUE_POSE scored)",
                   "mbotd.io.lcm_import:read_laser_log"),
    ".tum": Format(TRAJECTORY, "TUM trajectory (t x y z qx qy qz qw)",
                   "mbotd.io.tum:load", "mbotd.io.tum:save"),
    ".txt": Format(TRAJECTORY, "TUM trajectory (t x y z qx qy qz qw)",
                   "mbotd.io.tum:load", "mbotd.io.tum:save"),
    ".mcap": Format(EXPORT, "MCAP (Foxglove messages)", None, "mbotd.io.mcap:export_mcap"),
}
"""Suffix (lower case) -> format."""

_HINTS = {".pgm": "give the map's .yaml file (it holds resolution and origin)"}


def known(kind: str) -> str:
    """The suffixes of ``kind`` with what they are, for messages and ``--help``."""
    seen: dict[str, list[str]] = {}
    for suffix, f in FORMATS.items():
        if f.kind == kind:
            seen.setdefault(f.what, []).append(suffix)
    return "; ".join(f"{'/'.join(s)} {what}" for what, s in seen.items())


def format_for(path: str | os.PathLike[str], kind: str) -> Format:
    """The format of ``path`` by its suffix, which must be one of ``kind``'s (else a
    :class:`UserError` naming the file, its suffix and every suffix of that kind)."""
    p = Path(path)
    suffix = p.suffix.lower()
    f = FORMATS.get(suffix)
    if f is None or f.kind != kind:
        hint = _HINTS.get(suffix)
        if kind == MAP:
            from mbotd.maps import MapFormatError

            raise MapFormatError(f"{p}: {hint}" if hint else
                                 f"{p}: unknown map format (expected {known(MAP)})")
        noun = "log" if kind == LASER_LOG else kind
        raise UserError(f"{p}: unknown {noun} format {suffix or '(no suffix)'!r}: expected "
                        f"{known(kind)}")
    return f


# ------------------------------------------------------------------------------- maps


def load_map(path: str | os.PathLike[str]) -> OccupancyGrid:
    """Load a map by its suffix: ``.map`` (botlab) or ``.yaml``/``.yml`` (map_server)."""
    from mbotd.maps import MapFormatError

    p = Path(path)
    if not p.exists():
        raise MapFormatError(f"{p}: no such map file")
    if not p.is_file():
        raise MapFormatError(f"{p}: not a regular file, expected a map file")
    grid: OccupancyGrid = format_for(p, MAP).read_fn(p)(p)
    return grid


def save_map(grid: OccupancyGrid, path: str | os.PathLike[str]) -> list[Path]:
    """Save a map by its suffix; returns every file written."""
    p = Path(path)
    written: list[Path] = format_for(p, MAP).write_fn(p)(grid, p)
    return written


# ------------------------------------------------------------------------- laser logs


@dataclass(frozen=True, slots=True)
class ReadOptions:
    """What the laser-log readers may be told; each uses the fields that apply to its format."""

    flaser_max_range: float | None = None
    """CARMEN FLASER logs: the laser's maximum range (m)."""
    clock: str = "aligned"
    """LCM logs: how message times are put on one clock (:data:`mbotd.io.lcm.CLOCKS`)."""
    odometry: str = "auto"
    """LCM logs: the odometry SLAM uses (:data:`mbotd.io.lcm_import.ODOMETRY_SOURCES`)."""
    gyro_unit: str = "auto"
    """LCM logs with gyrodometry: the MBOT_IMU gyro's unit per second (``auto``: estimated,
    :func:`mbotd.io.lcm_import.gyro_unit_of`)."""


@dataclass(frozen=True, slots=True)
class SlamInput:
    """What a laser-log reader returns: the scans with their odometry as a CARMEN log (what
    a SLAM run consumes, whatever the format), and for an LCM log the decoded log itself."""

    log: CarmenLog
    lcm: LcmLog | None = None
    odometry: PoseSeries | None = None
    """LCM logs: the odometry series the scans were placed with (the log's or gyrodometry)."""
    odometry_source: str | None = None
    """LCM logs: which that is (``log`` or ``gyro``, ``auto`` resolved)."""
    gyro_unit: str | None = None
    """LCM logs with gyrodometry: the gyro unit used (``auto`` resolved)."""


def read_laser_log(path: str | os.PathLike[str], opts: ReadOptions | None = None) -> SlamInput:
    """Open a laser log (``mbotd slam-log``) with the reader of its suffix."""
    from mbotd.inputs import regular_file

    p = Path(path)
    # A FIFO or /dev/zero would make a reader wait: only a regular file, named in the error.
    regular_file(p, f"a laser log ({known(LASER_LOG)})")
    result: SlamInput = format_for(p, LASER_LOG).read_fn(p)(p, opts or ReadOptions())
    return result
