"""Every message on the bus, and the one codec that turns each into msgpack and back.

A frame is a frozen, slotted dataclass whose first two fields are ``t`` (robot time, integer
nanoseconds) and ``seq`` (the source's sequence number). Field types are restricted to what the
codec round-trips exactly: ``int``, ``float``, ``str``, ``bool``, ``numpy.ndarray`` (raw
little-endian bytes + dtype + shape) and ``dict[str, int | float | str | bool]``.

Frames compare equal when their encodings are byte-identical: that is the equality replay needs
(bit-exact floats, NaN equal to itself, arrays compared by dtype, shape and bytes).
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Callable
from typing import Any, ClassVar, TypeVar

import msgpack
import numpy as np
import numpy.typing as npt

from mbotd.geometry import Pose2

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]

_EXT_NDARRAY = 1


class CodecError(ValueError):
    """A payload that is not a valid encoded frame (unknown type tag, wrong shape or types)."""


class Frame:
    """Base of every message type (see the module docstring)."""

    __slots__ = ()
    t: int
    seq: int
    TAG: ClassVar[str]

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return encode(self) == encode(other)

    def __hash__(self) -> int:
        return hash(encode(self))

    def replace(self: FrameT, **changes: Any) -> FrameT:
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]


FrameT = TypeVar("FrameT", bound=Frame)

FRAME_TYPES: dict[str, type[Frame]] = {}
_FIELDS: dict[type[Frame], tuple[tuple[str, str], ...]] = {}


@typing.dataclass_transform(frozen_default=True, eq_default=False)
def frame(cls: type[FrameT]) -> type[FrameT]:
    """Make ``cls`` a frozen slotted dataclass frame and register its codec tag."""
    dc = dataclasses.dataclass(frozen=True, slots=True, eq=False)(cls)
    hints = typing.get_type_hints(dc)
    kinds: list[tuple[str, str]] = []
    for f in dataclasses.fields(dc):  # type: ignore[arg-type]
        kinds.append((f.name, _kind(hints[f.name], dc.__name__, f.name)))
    if kinds[:2] != [("t", "int"), ("seq", "int")]:
        raise TypeError(f"{dc.__name__}: the first fields must be t: int and seq: int")
    dc.TAG = dc.__name__
    FRAME_TYPES[dc.TAG] = dc
    _FIELDS[dc] = tuple(kinds)
    return dc


def _kind(tp: Any, cls: str, name: str) -> str:
    if tp is bool:
        return "bool"
    if tp is int:
        return "int"
    if tp is float:
        return "float"
    if tp is str:
        return "str"
    origin = typing.get_origin(tp)
    if tp is np.ndarray or origin is np.ndarray:
        return "ndarray"
    if origin is dict:
        return "dict"
    raise TypeError(f"{cls}.{name}: unsupported frame field type {tp!r}")


# ------------------------------------------------------------------------------------ codec


def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        arr = obj if obj.flags.c_contiguous else obj.copy(order="C")
        dt = arr.dtype.newbyteorder("<") if arr.dtype.byteorder == ">" else arr.dtype
        arr = arr.astype(dt, copy=False)
        # The array's own buffer (no tobytes() copy: 160 KB per map, on the loop); msgpack
        # packs it as the same bin bytes.
        raw = arr.data.cast("B") if arr.ndim and arr.size else arr.tobytes()
        payload = msgpack.packb([dt.str, list(arr.shape), raw], use_bin_type=True)
        return msgpack.ExtType(_EXT_NDARRAY, payload)
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot encode {type(obj).__name__}")


def _ext_hook(code: int, data: bytes) -> Any:
    if code != _EXT_NDARRAY:
        raise CodecError(f"unknown msgpack extension type {code}")
    try:
        dtype_str, shape, raw = msgpack.unpackb(data, raw=False)
        dt = np.dtype(dtype_str)
        if dt.hasobject or not isinstance(shape, list) or not isinstance(raw, bytes):
            raise CodecError("bad ndarray payload")
        arr = np.frombuffer(raw, dtype=dt).reshape([int(s) for s in shape])
    except CodecError:
        raise
    except Exception as e:  # any malformed array payload
        raise CodecError(f"bad ndarray payload: {e}") from None
    return arr.copy()


def encode(f: Frame) -> bytes:
    """Encode a frame as msgpack ``[tag, [field values in declaration order]]``."""
    kinds = _FIELDS.get(type(f))
    if kinds is None:
        raise CodecError(f"{type(f).__name__} is not a registered frame type")
    values = [getattr(f, name) for name, _ in kinds]
    packed: bytes = msgpack.packb([f.TAG, values], default=_default, use_bin_type=True)
    return packed


def encode_payload(f: Frame) -> list[Any]:
    """The field list alone (for embedding in a larger msgpack object)."""
    return [getattr(f, name) for name, _ in _FIELDS[type(f)]]


def decode(data: bytes) -> Frame:
    """Decode bytes from :func:`encode`; any malformed input raises :class:`CodecError`."""
    try:
        obj = msgpack.unpackb(data, raw=False, ext_hook=_ext_hook, strict_map_key=True)
    except CodecError:
        raise
    except Exception as e:
        raise CodecError(f"not a msgpack frame: {e}") from None
    if not (isinstance(obj, list) and len(obj) == 2 and isinstance(obj[0], str)):
        raise CodecError("a frame is [tag, [fields]]")
    return decode_fields(obj[0], obj[1])


def decode_fields(tag: str, values: Any) -> Frame:
    cls = FRAME_TYPES.get(tag)
    if cls is None:
        raise CodecError(f"unknown frame type tag {tag!r}")
    kinds = _FIELDS[cls]
    if not isinstance(values, list) or len(values) != len(kinds):
        raise CodecError(f"{tag}: expected {len(kinds)} fields")
    for (name, kind), v in zip(kinds, values, strict=True):
        if not _CHECK[kind](v):
            raise CodecError(f"{tag}.{name}: expected {kind}, got {type(v).__name__}")
    return cls(*values)


def _is_scalar(v: Any) -> bool:
    return isinstance(v, (int, float, str, bool))


_CHECK: dict[str, Callable[[Any], bool]] = {
    "int": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "float": lambda v: isinstance(v, float),
    "str": lambda v: isinstance(v, str),
    "bool": lambda v: isinstance(v, bool),
    "ndarray": lambda v: isinstance(v, np.ndarray),
    "dict": lambda v: (
        isinstance(v, dict) and all(isinstance(k, str) and _is_scalar(x) for k, x in v.items())
    ),
}


# --------------------------------------------------------------------------------- messages


@frame
class Telemetry(Frame):
    """Pico to Pi at 50 Hz: encoders, wheel speeds, IMU, battery, faults (robot-time stamped)."""

    t: int
    seq: int
    pico_us: int
    left_ticks: int
    right_ticks: int
    left_delta: int
    right_delta: int
    left_speed: float  # measured wheel speed, rad/s
    right_speed: float
    gyro_x: float  # rad/s
    gyro_y: float
    gyro_z: float
    accel_x: float  # m/s^2
    accel_y: float
    accel_z: float
    battery_v: float
    faults: int
    cmd_seq: int  # last command sequence the Pico applied


@frame
class CmdVel(Frame):
    """Body velocity command: v (m/s, forward), omega (rad/s, counter-clockwise)."""

    t: int
    seq: int
    v: float
    omega: float


@frame
class WheelCmd(Frame):
    """Direct wheel command: speeds in rad/s, or raw duty in [-1, 1] when ``raw_duty``."""

    t: int
    seq: int
    left: float
    right: float
    raw_duty: bool


@frame
class Odometry(Frame):
    """Integrated wheel (+gyro) odometry pose and body velocity."""

    t: int
    seq: int
    x: float
    y: float
    theta: float
    v: float
    omega: float


@frame
class Pose(Frame):
    """A pose estimate or ground truth; ``scan_seq`` names the scan consumed (-1 if none)."""

    t: int
    seq: int
    x: float
    y: float
    theta: float
    scan_seq: int

    def pose2(self) -> Pose2:
        """The pose alone, as :mod:`mbotd.geometry`'s type."""
        return Pose2(self.x, self.y, self.theta)

    @classmethod
    def of(cls, t: int, seq: int, pose: Pose2 | tuple[float, float, float],
           scan_seq: int = -1) -> Pose:
        """The wire frame of a :class:`~mbotd.geometry.Pose2` (fields stored as given)."""
        return cls(t, seq, pose[0], pose[1], pose[2], scan_seq)


@frame
class Scan(Frame):
    """One lidar revolution in the robot frame (counter-clockwise radians, offset applied).

    ``ranges`` metres (0 = no return), ``times`` robot time per sample (ns), ``quality`` 0-63.
    """

    t: int
    seq: int
    ranges: F32
    angles: F32
    times: I64
    quality: npt.NDArray[np.uint8]


@frame
class GridMap(Frame):
    """An occupancy grid snapshot (int8 log odds, row 0 at the origin)."""

    t: int
    seq: int
    log_odds: npt.NDArray[np.int8]
    origin_x: float
    origin_y: float
    resolution: float
    scan_seq: int


@frame
class Particles(Frame):
    """A (possibly subsampled) particle set for display."""

    t: int
    seq: int
    x: F32
    y: F32
    theta: F32
    weight: F32


@frame
class Goal(Frame):
    """A navigation goal in the world frame; ``theta`` may be NaN for "any heading"."""

    t: int
    seq: int
    x: float
    y: float
    theta: float


@frame
class Path(Frame):
    """Waypoints (world frame) answering goal ``goal_seq``; empty when planning failed.

    ``final_theta`` is the heading to turn to at the end (NaN: keep the arrival heading).
    """

    t: int
    seq: int
    x: F64
    y: F64
    final_theta: float
    goal_seq: int


@frame
class Status(Frame):
    """A component's state: ``source`` names it, ``level`` is ok/warn/error, ``data`` figures."""

    t: int
    seq: int
    source: str
    level: str
    message: str
    data: dict[str, int | float | str | bool]


@frame
class LogEvent(Frame):
    """A structured log event, recorded beside the data."""

    t: int
    seq: int
    level: str
    event: str
    fields: dict[str, int | float | str | bool]


@frame
class Bump(Frame):
    """Simulator ground truth: the robot touched a wall (``count`` so far)."""

    t: int
    seq: int
    count: int
    x: float
    y: float


@frame
class LinkFault(Frame):
    """A driver lost its device (or got it back: ``active`` False)."""

    t: int
    seq: int
    source: str
    reason: str
    active: bool


def frame_types() -> dict[str, type[Frame]]:
    return dict(FRAME_TYPES)
