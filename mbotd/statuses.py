"""Typed status payloads: one dataclass per publisher of a ``status/*`` topic (``slam``,
``motion``, ``planner``, ``pico``, ``lidar``, ``gui``, ``loop``, ``bus``).

On the bus and in recordings a status is still a :class:`mbotd.messages.Status` whose ``data``
is a flat dict (recordings made before these classes replay bit for bit): a publisher builds
its payload and sends :meth:`Payload.frame`, whose ``data`` holds the fields in declaration
order, an optional field (``None``) left out; a reader calls :meth:`Payload.of` and gets typed
fields, or a :class:`StatusError` naming the key when one is missing or of the wrong type. A
renamed key therefore fails loudly at the first status read, not silently on a default.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

from mbotd import messages as m

__all__ = ["BusStatus", "GuiStatus", "LidarStatus", "LoopStatus", "MotionStatus", "PAYLOADS",
           "Payload", "PicoStatus", "PlannerStatus", "SlamStatus", "StatusError"]

P = TypeVar("P", bound="Payload")
Value = int | float | str | bool


class StatusError(ValueError):
    """A status frame that does not carry its publisher's payload."""


_KINDS: dict[type[Payload], tuple[tuple[str, type, bool], ...]] = {}


def _kinds(cls: type[Payload]) -> tuple[tuple[str, type, bool], ...]:
    """(name, value type, optional) per field, from the annotations."""
    got = _KINDS.get(cls)
    if got is None:
        hints = typing.get_type_hints(cls)
        rows = []
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            tp = hints[f.name]
            args = [a for a in typing.get_args(tp) if a is not type(None)]
            optional = len(args) < len(typing.get_args(tp))
            rows.append((f.name, args[0] if optional else tp, optional))
        got = _KINDS[cls] = tuple(rows)
    return got


def _fits(v: object, tp: type) -> bool:
    if tp is float:
        return isinstance(v, float)
    if tp is int:
        return isinstance(v, int) and not isinstance(v, bool)
    return isinstance(v, tp)


class Payload:
    """Base of the status payloads: ``SOURCE`` is the publisher's ``Status.source``."""

    SOURCE: ClassVar[str]

    def data(self) -> dict[str, Value]:
        """The ``Status.data`` dict: every field in order, a ``None`` one left out."""
        out: dict[str, Value] = {}
        for name, _tp, _opt in _kinds(type(self)):
            v = getattr(self, name)
            if v is not None:
                out[name] = v
        return out

    def frame(self, t: int, seq: int, level: str, message: str) -> m.Status:
        return m.Status(t, seq, self.SOURCE, level, message, self.data())

    @classmethod
    def of(cls: type[P], status: m.Status) -> P:
        """The payload of ``status``; :class:`StatusError` if it is not this publisher's."""
        if status.source != cls.SOURCE:
            raise StatusError(f"a {status.source!r} status is not a {cls.SOURCE!r} one")
        d = status.data
        kw: dict[str, Any] = {}
        for name, tp, optional in _kinds(cls):
            if name not in d:
                if optional:
                    continue
                raise StatusError(f"{cls.SOURCE} status without {name!r}")
            v = d[name]
            if not _fits(v, tp):
                raise StatusError(f"{cls.SOURCE} status {name!r} = {v!r}: not a {tp.__name__}")
            kw[name] = v
        return cls(**kw)


@dataclass(frozen=True, slots=True)
class SlamStatus(Payload):
    """``status/slam``, one per SLAM update (``Status.seq`` is the update count)."""

    SOURCE: ClassVar[str] = "slam"

    poses: str
    """Where the odometry came from (the pose source's name)."""
    updates: int
    skipped_scans: int
    scan_seq: int
    std_x: float
    std_y: float
    std_theta: float
    ess: float
    match: float
    """Mean endpoint log-likelihood of the estimate (0.0 when there is none)."""
    cluster_mass: float
    weighed: bool
    """Whether this update weighed the particles against the scan (a still robot's may not)."""
    relocalizations: int
    """``slam/relocalize`` requests applied so far."""
    update_ms: float
    backend: str | None = None
    """Graph SLAM's counters (absent for the particle filter):"""
    nodes: int | None = None
    loop_closures: int | None = None
    optimizations: int | None = None
    loop_searches: int | None = None


@dataclass(frozen=True, slots=True)
class MotionStatus(Payload):
    """``status/motion``: the path follower's state, on every change and periodically."""

    SOURCE: ClassVar[str] = "motion"

    state: str
    """idle, following, arrived, blocked, stalled, stuck, halted, ..."""
    goal_seq: int
    segment: int
    remaining_m: float
    arrived: bool
    v: float
    omega: float
    safety_stops: int
    stalls: int
    pose_source: str
    halt_reason: str
    halts: int
    x: float | None = None
    """The pose motion drives from (absent until it has one):"""
    y: float | None = None
    theta: float | None = None


@dataclass(frozen=True, slots=True)
class PlannerStatus(Payload):
    """``status/planner``: one per planned (level ok) or refused (level error) goal."""

    SOURCE: ClassVar[str] = "planner"

    replans: int
    failures: int
    goal_seq: int | None = None
    length_m: float | None = None
    clearance_m: float | None = None
    waypoints: int | None = None
    reason: str | None = None
    """Why the goal was refused (error only; may be empty)."""
    goal_moved_m: float | None = None
    """How far a goal near a wall was moved (``planning.goal_tolerance_m``); None if not."""
    goal_x: float | None = None
    goal_y: float | None = None
    """Where the moved goal went."""
    goal_note: str | None = None
    """What the move says (from :func:`mbotd.planning.goals.adjust_goal`)."""


@dataclass(frozen=True, slots=True)
class PicoStatus(Payload):
    """``status/pico``: the Pico link's health, every ``pico.status_period_s``.

    ``faults`` is the count of fault reports (level warn says a fault other than the command
    timeout is active now): the driver's counter overwrote the fault bits under the same key
    before this class, and the recorded format keeps that.
    """

    SOURCE: ClassVar[str] = "pico"

    connected: bool
    firmware: str
    """major.minor.patch, 0.0.0 before the hello."""
    protocol: int
    packets: int
    crc_errors: int
    bad_headers: int
    skipped_bytes: int
    clock_drift_ppm: float
    faults: int
    battery_v: float
    telemetry: int
    connects: int
    stale_stops: int
    nacks: int
    rtt_ms: float
    """The last ping's round trip (-1.0 before the first)."""
    reboots: int
    held_cmd_vel: int


@dataclass(frozen=True, slots=True)
class LidarStatus(Payload):
    """``status/lidar``: the RPLidar driver's counters, on every state change."""

    SOURCE: ClassVar[str] = "lidar"

    scans: int
    restarts: int
    stalls: int
    bad_descriptors: int
    reopens: int
    resyncs: int
    skipped_bytes: int
    partial_revolutions: int
    model: int | None = None
    """The device's identity (absent until it answered GET_INFO):"""
    firmware: str | None = None
    hardware: int | None = None
    serial: str | None = None


@dataclass(frozen=True, slots=True)
class GuiStatus(Payload):
    """``status/gui``: the GUI server's clients and counters, once a second."""

    SOURCE: ClassVar[str] = "gui"

    clients: int
    dropped: int
    """Messages dropped from slow clients' outboxes, the departed ones' included."""
    accept_goals: bool
    goals: int
    refused: int
    denied: int
    slow_disconnected: int
    clients_turned_away: int
    messages_sent: int
    loop_ms_max: float
    """The longest broadcast-loop pass since the last status (its own work, not awaits)."""


@dataclass(frozen=True, slots=True)
class LoopStatus(Payload):
    """``status/loop``: the event loop's lag over the last ``run.lag_interval_s``."""

    SOURCE: ClassVar[str] = "loop"

    lag_p50_ms: float
    lag_p99_ms: float
    lag_max_ms: float


@dataclass(frozen=True, slots=True)
class BusStatus(Payload):
    """``status/bus``: frames published per topic and dropped per subscription pattern.

    Recorded flat, as ``published:<topic>`` and ``dropped:<pattern>`` keys (all the
    published ones first), so this class reads and writes its two maps itself.
    """

    SOURCE: ClassVar[str] = "bus"

    published: dict[str, int]
    dropped: dict[str, int]

    def data(self) -> dict[str, Value]:
        out: dict[str, Value] = {f"published:{k}": v for k, v in self.published.items()}
        out.update({f"dropped:{k}": v for k, v in self.dropped.items()})
        return out

    @classmethod
    def of(cls: type[P], status: m.Status) -> P:
        if status.source != cls.SOURCE:
            raise StatusError(f"a {status.source!r} status is not a {cls.SOURCE!r} one")
        kw: dict[str, Any] = {"published": {}, "dropped": {}}
        for k, v in status.data.items():
            kind, sep, name = k.partition(":")
            if not sep or kind not in kw:
                raise StatusError(f"bus status key {k!r}: neither published: nor dropped:")
            if not _fits(v, int):
                raise StatusError(f"bus status {k!r} = {v!r}: not an int")
            kw[kind][name] = v
        return cls(**kw)


PAYLOADS: dict[str, type[Payload]] = {
    f"status/{c.SOURCE}": c
    for c in (SlamStatus, MotionStatus, PlannerStatus, PicoStatus, LidarStatus, GuiStatus,
              LoopStatus, BusStatus)
}
"""The payload class of every status topic."""


def resolve_payloads() -> None:
    """Resolve every payload class's field kinds now: done lazily, it runs
    ``typing.get_type_hints`` on the event loop at each status's first publish (0.3-1 ms each,
    seconds into a live run)."""
    for cls in PAYLOADS.values():
        _kinds(cls)
