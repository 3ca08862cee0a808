"""The Pico driver: link protocol over a serial port, robot-time telemetry, command stream.

Per connection: open the port (a pyserial-asyncio-fast device, a pty, or the simulator's
in-memory link), send HELLO and check the reply's protocol version (a mismatch is a
:class:`PicoVersionError` naming both versions), configure the wheel geometry (and, when the
config has them, the motor calibration -- inline or from ``calibration_file``, see
:func:`resolve_calibration` -- and PID gains), then run two loops until the link fails:

- reader: decode packets; each TELEMETRY becomes a :class:`~mbotd.messages.Telemetry` frame
  stamped in robot time through :class:`ClockMap`;
- writer, at ``cmd_rate_hz`` (50 Hz): the latest command if it is younger than
  ``cmd_max_age_s``, else an explicit stop (a stale command is never repeated), plus a
  TIME_SYNC ping every ``time_sync_period_s`` and a ``status/pico`` report. A fresh
  :class:`~mbotd.messages.WheelCmd` is not displaced by body velocity commands (counted as
  ``held_cmd_vel``), so a calibration sweep is not overridden by the motion task's zeros.

No telemetry for ``telemetry_timeout_s`` (200 ms), or the port closing, publishes a
:class:`~mbotd.messages.LinkFault` on ``pico/link`` and reopens the port with exponential backoff
until the board answers again; a successful HELLO publishes the fault's end. A Pico that
rebooted (its clock went backwards, or it reports no session) gets a fresh HELLO.

Time mapping (:class:`ClockMap`): the Pico stamps each packet with microseconds since its boot.
Robot time of a stamp p is ``a + b * p``. Transport delay only ever adds to the send time, so
the packets that arrived fastest show the clocks' relation best: over the last
``clock_window`` packets (once they span 2 s) the rate ``b`` (ns per Pico microsecond: 1000
times one plus the crystal's drift) is the least-squares slope through the lower envelope (the
fastest packet of each tenth of the window), and the offset ``a`` is ``min(arrival - b * p)``
over the window, updated with every packet and refitted every 25. Stamps thus carry the
smallest transport delay but none of the USB scheduling jitter, and never lie after their
packet's arrival.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from mbotd_firmware import protocol as proto

from mbotd import __version__
from mbotd import messages as m
from mbotd.clock import Clock
from mbotd.config import SectionKey
from mbotd.drivers import Driver
from mbotd.drivers.serial import ByteLink, LinkClosed, PortOpener
from mbotd.errors import UserError
from mbotd.robot import RobotParams
from mbotd.statuses import PicoStatus

NS = 1_000_000_000
SOURCE = "pico"


def _version_triplet(text: str) -> tuple[int, int, int]:
    parts = [int("".join(c for c in p if c.isdigit()) or 0) for p in text.split(".")[:3]]
    while len(parts) < 3:
        parts.append(0)
    return parts[0] & 0xFF, parts[1] & 0xFF, parts[2] & 0xFF


HELLO_VALUES = (proto.PROTOCOL_VERSION, *_version_triplet(__version__))


@dataclass(frozen=True, slots=True)
class PicoConfig:
    """``[pico]``: the driver's timing and what it configures on the board at connect."""

    cmd_rate_hz: float = field(default=50.0, metadata={
        "help": "command stream rate (the firmware brakes the motors 150 ms after the last)",
        "range": (10.0, 200.0)})
    cmd_max_age_s: float = field(default=0.25, metadata={
        "help": "a command older than this is never sent again: a stop goes instead, s",
        "range": (0.02, 5.0)})
    telemetry_timeout_s: float = field(default=0.2, metadata={
        "help": "no telemetry for this long is a link fault: the port is reopened, s",
        "range": (0.05, 5.0)})
    hello_timeout_s: float = field(default=0.25, metadata={
        "help": "wait for each HELLO reply, s", "range": (0.01, 5.0)})
    hello_attempts: int = field(default=3, metadata={
        "help": "HELLOs sent per connection before giving up on it", "range": (1, 100)})
    reopen_backoff_s: float = field(default=0.05, metadata={
        "help": "first wait before reopening the port after a fault, s", "range": (0.0, 10.0)})
    reopen_backoff_max_s: float = field(default=0.5, metadata={
        "help": "the reopen wait doubles up to this, s", "range": (0.01, 60.0)})
    time_sync_period_s: float = field(default=1.0, metadata={
        "help": "TIME_SYNC ping period (round-trip time for status), s", "range": (0.05, 60.0)})
    clock_window: int = field(default=500, metadata={
        "help": "packets in the Pico-to-robot time fit (500 = 10 s of telemetry)",
        "range": (10, 100000)})
    status_period_s: float = field(default=1.0, metadata={
        "help": "status/pico report period, s", "range": (0.05, 60.0)})
    send_geometry: bool = field(default=True, metadata={
        "help": "send the robot's wheel radius, wheel base and top wheel speed at connect"})
    calibration: tuple[float, ...] = field(default=(), metadata={
        "help": "motor calibration sent at connect (empty: keep the Pico's): 8 numbers, "
                "left fwd slope, intercept, left rev slope, intercept, then right; rad/s "
                "per unit duty and rad/s"})
    calibration_file: str = field(default="", metadata={
        "help": "motor calibration file written by `mbotd calibrate motors`, sent at connect "
                "(relative paths from the working directory; empty: none; `calibration` "
                "wins when both are set)"})
    pid: tuple[float, ...] = field(default=(), metadata={
        "help": "wheel PID sent at connect (empty: keep the Pico's): kp, ki, kd, d_tau, "
                "i_limit, i_band"})

    def __post_init__(self) -> None:
        if len(self.calibration) not in (0, 8):
            raise ValueError(f"calibration needs 8 numbers, got {len(self.calibration)}")
        if len(self.pid) not in (0, 6):
            raise ValueError(f"pid needs 6 numbers (kp ki kd d_tau i_limit i_band), "
                             f"got {len(self.pid)}")


PICO_SECTION = SectionKey("pico", PicoConfig)
"""The ``[pico]`` config section's typed key: ``config.section(PICO_SECTION)``."""


def resolve_calibration(config: PicoConfig) -> PicoConfig:
    """``config`` with ``calibration_file`` read into ``calibration`` (a one-line
    :class:`UserError` naming the file when it is missing or invalid)."""
    if config.calibration or not config.calibration_file:
        return config
    from mbotd.control.calibration import DIRECTIONS, WHEELS, load_calibration

    cal = load_calibration(config.calibration_file)
    values: list[float] = []
    for wheel in WHEELS:  # SET_CALIBRATION order: left +, left -, right +, right -
        for direction in DIRECTIONS:
            f = cal.fit(wheel, direction)
            values += [f.slope, f.intercept]
    return dataclasses.replace(config, calibration=tuple(values))


class PicoVersionError(UserError):
    """The board runs firmware that speaks another link protocol version."""


class LinkTimeout(LinkClosed):
    """The board stopped answering (no HELLO reply, or no telemetry)."""


# ------------------------------------------------------------------------------ time map


class ClockMap:
    """Maps Pico microseconds to robot nanoseconds (see the module docstring)."""

    def __init__(self, window: int = 500, refit_every: int = 25, min_span_s: float = 2.0,
                 max_drift_ppm: float = 2000.0) -> None:
        self.window = window
        self.refit_every = refit_every
        self.min_span_us = min_span_s * 1e6
        self.max_drift = max_drift_ppm * 1e-6
        self.reset()

    def reset(self) -> None:
        # The window as a ring of (Pico us, arrival ns): the refit reads it as arrays.
        self._ring = np.zeros((self.window, 2), dtype=np.int64)
        self._count = 0
        self.anchor: tuple[int, int] | None = None
        self.rate = 1000.0  # ns per Pico microsecond
        self.offset = 0.0  # ns, relative to the anchor
        self._since_fit = 0

    @property
    def drift_ppm(self) -> float:
        return (self.rate / 1000.0 - 1.0) * 1e6

    def add(self, pico_us: int, rx_ns: int) -> None:
        if self.anchor is None:
            self.anchor = (pico_us, rx_ns)
            self.offset = 0.0
        self._ring[self._count % self.window] = (pico_us, rx_ns)
        self._count += 1
        self._since_fit += 1
        if self._since_fit >= self.refit_every:
            self._fit()
        else:
            p0, r0 = self.anchor
            self.offset = min(self.offset, (rx_ns - r0) - self.rate * (pico_us - p0))

    def _fit(self) -> None:
        """Refit rate and offset over the window, on the loop every ``refit_every`` packets.

        Vectorized: the same arithmetic as one float operation per sample in Python (each
        ``r - rate * p`` rounded alike, ``min`` and the first index of a minimum are exact),
        so the stamps are bit for bit those of the plain loop, which held the event loop
        0.5-0.8 ms per refit over a full window."""
        assert self.anchor is not None
        self._since_fit = 0
        p0, r0 = self.anchor
        a = self.samples_array()
        ps = a[:, 0] - p0
        rs = a[:, 1] - r0
        n = len(ps)
        if n >= 20 and int(ps[-1] - ps[0]) >= self.min_span_us:
            # Fit the slope through the lower envelope: the fastest packet of each tenth of
            # the window. Those carry almost no transport jitter, unlike the window as a whole.
            seg = n // 10
            rows = (n - seg) // seg + 1
            excess = rs[: rows * seg] - self.rate * ps[: rows * seg]
            j = np.argmin(excess.reshape(rows, seg), axis=1) + np.arange(rows) * seg
            xs: list[int] = ps[j].tolist()  # ints: their sums are exact, as in the plain loop
            ys: list[int] = rs[j].tolist()
            mx = sum(xs) / len(xs)
            my = sum(ys) / len(ys)
            sxx = sum((x - mx) ** 2 for x in xs)
            sxy = sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True))
            if sxx > 0.0:
                lo, hi = 1000.0 * (1.0 - self.max_drift), 1000.0 * (1.0 + self.max_drift)
                self.rate = min(hi, max(lo, sxy / sxx))
        self.offset = float((rs - self.rate * ps).min())

    @property
    def samples(self) -> list[tuple[int, int]]:
        """The window's (Pico us, arrival ns) samples, oldest first."""
        return [(int(p), int(r)) for p, r in self.samples_array()]

    def samples_array(self) -> np.ndarray:
        """The window as an (n, 2) int64 array, oldest first."""
        n = min(self._count, self.window)
        if self._count <= self.window:
            return self._ring[:n]
        head = self._count % self.window
        return np.concatenate((self._ring[head:], self._ring[:head]))

    def robot_ns(self, pico_us: int) -> int:
        """Robot time (ns) of a Pico stamp; before any sample, the stamp itself in ns."""
        if self.anchor is None:
            return pico_us * 1000
        p0, r0 = self.anchor
        return r0 + round(self.offset + self.rate * (pico_us - p0))


# -------------------------------------------------------------------------------- driver


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _limit_pair(a: float, b: float, top: float) -> tuple[float, float]:
    """Both scaled by one factor so neither exceeds ``top`` in magnitude."""
    peak = max(abs(a), abs(b))
    if peak <= top:
        return a, b
    k = top / peak
    return a * k, b * k


class PicoDriver(Driver):
    """Runs the link to one Pico (see the module docstring); :meth:`run` never returns."""

    def __init__(self, opener: PortOpener, clock: Clock, publish: Callable[[str, m.Frame], None],
                 config: PicoConfig | None = None, robot: RobotParams | None = None,
                 log: Any = None) -> None:
        self.opener = opener
        self.clock = clock
        self.publish = publish
        self.config = config or PicoConfig()
        self.robot = robot or RobotParams()
        self.log = log
        self.clock_map = ClockMap(self.config.clock_window)
        self.decoder = proto.Decoder()
        self.link: ByteLink | None = None
        self._latest: m.CmdVel | m.WheelCmd | None = None
        self._up: bool | None = None  # link state last published (None: nothing yet)
        self._tx_seq = 0
        self._link_seq = 0
        self._tel_seq = 0
        self._status_seq = 0
        self._last_pkt_seq: int | None = None
        self._last_pico_us: int | None = None
        self._last_tel_ns = 0
        self._sent: dict[int, int] = {}  # link seq -> command frame seq
        self._hello: asyncio.Future[tuple[int, ...]] | None = None
        self._need_hello = False
        self._session_ok = False
        self._hello_sent_ns = -(1 << 62)
        self.firmware: tuple[int, int, int] | None = None
        self.boot_id: int | None = None
        self.stats: dict[str, int | float] = {
            "telemetry": 0, "connects": 0, "faults": 0, "stale_stops": 0, "nacks": 0,
            "rtt_ms": -1.0, "reboots": 0, "held_cmd_vel": 0,
        }
        self._last_faults = 0
        self._last_battery = 0.0
        self._stale = False

    # --------------------------------------------------------------------- commands

    def set_command(self, cmd: m.CmdVel | m.WheelCmd) -> None:
        """The newest command from the bus; sent at the stream rate while it is fresh.

        A direct wheel command (a calibration sweep, a test) holds the link while it is fresh:
        a body velocity command arriving meanwhile (the idle motion task's stream of zeros)
        does not displace it. Stopping never depends on this: :meth:`stop_now` clears both.
        """
        cur = self._latest
        if (isinstance(cmd, m.CmdVel) and isinstance(cur, m.WheelCmd)
                and cmd.t - cur.t <= self.config.cmd_max_age_s * NS):
            self.stats["held_cmd_vel"] += 1
            return
        self._latest = cmd

    def stop_now(self) -> None:
        """Write a zero velocity straight to the port (the runtime's shutdown hook)."""
        self._latest = None
        link = self.link
        if link is not None and not link.closed:
            try:
                link.write(proto.pack(proto.CMD_VEL, self._next_tx(), (0.0, 0.0)))
            except LinkClosed:
                pass

    async def close(self) -> None:
        """A zero velocity written to the port, then the port closed (``async with`` does this
        on exit); never raises."""
        self.stop_now()
        link = self.link
        if link is None or link.closed:
            return
        with contextlib.suppress(Exception):
            await asyncio.shield(link.drain())
        with contextlib.suppress(Exception):
            await asyncio.shield(link.close())

    def _limit_body(self, v: float, omega: float) -> tuple[float, float]:
        """``(v, omega)`` scaled (same curvature) so neither wheel exceeds ``max_wheel_speed``:
        whatever a publisher asks, the line never carries more than the robot's limit (the
        firmware clamps again, with the geometry it was given)."""
        r = self.robot
        half = r.wheel_base / 2.0
        wl, wr = (v - omega * half) / r.wheel_radius, (v + omega * half) / r.wheel_radius
        lim_l, lim_r = _limit_pair(wl, wr, r.max_wheel_speed)
        if (lim_l, lim_r) == (wl, wr):
            return v, omega
        k = lim_l / wl if wl != 0.0 else lim_r / wr
        return v * k, omega * k

    def _next_tx(self) -> int:
        s = self._tx_seq
        self._tx_seq = (s + 1) & 0xFFFF
        return s

    def _command_packet(self, now_ns: int) -> bytes:
        cmd = self._latest
        fresh = cmd is not None and now_ns - cmd.t <= self.config.cmd_max_age_s * NS
        seq = self._next_tx()
        pkt: bytes
        if fresh and isinstance(cmd, m.CmdVel) and _finite(cmd.v, cmd.omega):
            self._sent[seq] = cmd.seq
            pkt = proto.pack(proto.CMD_VEL, seq, self._limit_body(cmd.v, cmd.omega))
        elif fresh and isinstance(cmd, m.WheelCmd) and _finite(cmd.left, cmd.right):
            self._sent[seq] = cmd.seq
            tp = proto.CMD_DUTY if cmd.raw_duty else proto.CMD_WHEEL
            top = 1.0 if cmd.raw_duty else self.robot.max_wheel_speed
            pkt = proto.pack(tp, seq, _limit_pair(cmd.left, cmd.right, top))
        else:
            if cmd is not None and not self._stale:
                self.stats["stale_stops"] += 1
            self._sent[seq] = -1
            pkt = proto.pack(proto.CMD_VEL, seq, (0.0, 0.0))
        self._stale = not fresh
        if len(self._sent) > 128:
            del self._sent[next(iter(self._sent))]
        return pkt

    # ------------------------------------------------------------------------ run

    async def run(self) -> None:
        cfg = self.config
        backoff = cfg.reopen_backoff_s
        while True:
            try:
                link = await self.opener()
            except LinkClosed as e:
                self._set_up(False, f"cannot open the Pico's port: {e}")
                await self.clock.sleep(backoff)
                backoff = min(cfg.reopen_backoff_max_s, max(backoff * 2.0, 0.01))
                continue
            self.link = link
            reason = "link closed"
            try:
                await self._session(link)
            except LinkTimeout as e:
                reason = str(e)
            except LinkClosed as e:
                reason = f"link closed: {e}"
            finally:
                self.link = None
                await link.close()
            if self._up:
                backoff = cfg.reopen_backoff_s
            self._set_up(False, reason)
            await self.clock.sleep(backoff)
            backoff = min(cfg.reopen_backoff_max_s, max(backoff * 2.0, 0.01))

    def _set_up(self, up: bool, reason: str) -> None:
        if self._up is up:
            return
        self._up = up
        if not up:
            self.stats["faults"] += 1
        if self.log is not None:
            (self.log.info if up else self.log.warning)("pico link", up=up, reason=reason)
        self.publish("pico/link", m.LinkFault(self.clock.now_ns(), self._link_seq, SOURCE,
                                              reason, not up))
        self._link_seq += 1

    async def _session(self, link: ByteLink) -> None:
        self.decoder.reset()
        self._hello = None
        self._session_ok = False
        reader = asyncio.get_running_loop().create_task(self._reader(link))
        try:
            await self._handshake(link, reader)
            self._session_ok = True
            await self._stream(link, reader)
        finally:
            self._session_ok = False
            self._hello = None
            reader.cancel()
            try:
                await reader
            except (asyncio.CancelledError, LinkClosed):
                pass

    async def _handshake(self, link: ByteLink, reader: asyncio.Task[None]) -> None:
        cfg = self.config
        for _ in range(cfg.hello_attempts):
            hello: asyncio.Future[tuple[int, ...]] = asyncio.get_running_loop().create_future()
            self._hello = hello
            link.write(proto.pack(proto.HELLO, self._next_tx(), HELLO_VALUES))
            await link.drain()
            waiting: set[asyncio.Future[Any]] = {hello, reader}
            done, _ = await asyncio.wait(waiting, timeout=cfg.hello_timeout_s)
            if reader in done:
                reader.result()  # raises the reader's LinkClosed
                raise LinkClosed("reader stopped")
            if hello in done:
                self._check_hello(hello.result())
                break
        else:
            raise LinkTimeout(f"no HELLO reply from the Pico after {cfg.hello_attempts} tries")
        self._hello = None
        self._configure(link)
        self._last_tel_ns = self.clock.now_ns()
        self.stats["connects"] += 1
        fw = self.firmware or (0, 0, 0)
        self._set_up(True, f"connected: firmware {fw[0]}.{fw[1]}.{fw[2]}, "
                           f"protocol {proto.PROTOCOL_VERSION}")

    def _check_hello(self, values: tuple[int, ...]) -> None:
        version, major, minor, patch, boot_id = values
        if version != proto.PROTOCOL_VERSION:
            msg = (f"the Pico's firmware {major}.{minor}.{patch} speaks link protocol {version}, "
                   f"but mbotd speaks protocol {proto.PROTOCOL_VERSION}: deploy the matching "
                   f"firmware with `mbotd firmware deploy`")
            self._up = None
            self._set_up(False, msg)
            raise PicoVersionError(msg)
        if self.boot_id is not None and boot_id != self.boot_id:
            self.stats["reboots"] += 1
            self.clock_map.reset()
            self._last_pico_us = None
            self._last_pkt_seq = None
        self.boot_id = boot_id
        self.firmware = (major, minor, patch)
        self._need_hello = False

    def _configure(self, link: ByteLink) -> None:
        cfg, r = self.config, self.robot
        if cfg.send_geometry:
            link.write(proto.pack(proto.SET_GEOMETRY, self._next_tx(), (
                r.wheel_radius, r.wheel_radius, r.wheel_base, r.max_wheel_speed)))
        if cfg.calibration:
            link.write(proto.pack(proto.SET_CALIBRATION, self._next_tx(), cfg.calibration))
        if cfg.pid:
            link.write(proto.pack(proto.SET_PID, self._next_tx(),
                                  (proto.WHEEL_LEFT | proto.WHEEL_RIGHT, *cfg.pid)))

    async def _stream(self, link: ByteLink, reader: asyncio.Task[None]) -> None:
        cfg = self.config
        timeout_ns = round(cfg.telemetry_timeout_s * NS)
        next_sync = self.clock.now_ns()
        next_status = self.clock.now_ns() + round(cfg.status_period_s * NS)
        async for _ in self.clock.ticker(1.0 / cfg.cmd_rate_hz):
            if reader.done():
                reader.result()
                raise LinkClosed("reader stopped")
            now = self.clock.now_ns()
            if now - self._last_tel_ns > timeout_ns:
                raise LinkTimeout(f"no telemetry for {cfg.telemetry_timeout_s * 1000:.0f} ms")
            out = []
            if self._need_hello and now - self._hello_sent_ns > cfg.hello_timeout_s * NS:
                # The Pico rebooted under us (no session): start its session again.
                self._hello_sent_ns = now
                out.append(proto.pack(proto.HELLO, self._next_tx(), HELLO_VALUES))
            out.append(self._command_packet(now))
            if now >= next_sync:
                next_sync = now + round(cfg.time_sync_period_s * NS)
                out.append(proto.pack(proto.TIME_SYNC, self._next_tx(), (now,)))
            link.write(b"".join(out))
            await link.drain()
            if now >= next_status:
                next_status = now + round(cfg.status_period_s * NS)
                self._publish_status(now)

    async def _reader(self, link: ByteLink) -> None:
        while True:
            data = await link.read(4096)
            for tp, seq, payload in self.decoder.feed(data):
                self._handle(link, tp, seq, payload)

    def _handle(self, link: ByteLink, tp: int, seq: int, payload: bytes) -> None:
        try:
            values = proto.unpack(tp, payload)
        except ValueError:
            return
        if tp == proto.TELEMETRY:
            if self._session_ok:  # nothing is published before the versions were checked
                self._telemetry(seq, values)
        elif tp == proto.HELLO_REPLY:
            fut = self._hello
            if fut is not None:
                if not fut.done():
                    fut.set_result(values)
            else:  # the answer to a re-HELLO after a reboot: same checks, configure again
                self._check_hello(values)
                self._configure(link)
        elif tp == proto.ACK:
            if values[2] != proto.ACK_OK:
                self.stats["nacks"] += 1
                if self.log is not None:
                    self.log.warning("pico refused a message", type=proto.message_name(values[0]),
                                     status=values[2])
        elif tp == proto.TIME_SYNC_REPLY:
            self.stats["rtt_ms"] = (self.clock.now_ns() - values[0]) / 1e6

    def _telemetry(self, pkt_seq: int, v: tuple[Any, ...]) -> None:
        now = self.clock.now_ns()
        pico_us = int(v[0])
        if self._last_pico_us is not None and pico_us < self._last_pico_us:
            # The Pico's clock went backwards: it rebooted. Its time base starts again.
            self.stats["reboots"] += 1
            self.clock_map.reset()
            self._last_pkt_seq = None
        self._last_pico_us = pico_us
        faults = int(v[14])
        if faults & proto.FAULT_NO_SESSION and self._hello is None:
            self._need_hello = True
        self.clock_map.add(pico_us, now)
        # Frame seq follows the Pico's telemetry count, so lost packets leave a gap (also
        # across a reconnect to the same boot); a rebooted Pico's count restarts it by +2.
        if self._last_pkt_seq is None:
            self._tel_seq += 2 if self._tel_seq else 1
        else:
            self._tel_seq += max(1, (pkt_seq - self._last_pkt_seq) & 0xFFFF)
        self._last_pkt_seq = pkt_seq
        self._last_tel_ns = now
        self._last_faults = faults
        self._last_battery = float(v[13])
        self.stats["telemetry"] += 1
        self.publish("pico/telemetry", m.Telemetry(
            self.clock_map.robot_ns(pico_us), self._tel_seq, pico_us,
            int(v[1]), int(v[2]), int(v[3]), int(v[4]), float(v[5]), float(v[6]),
            float(v[7]), float(v[8]), float(v[9]), float(v[10]), float(v[11]), float(v[12]),
            float(v[13]), faults, self._sent.get(int(v[15]), -1)))

    def _publish_status(self, now: int) -> None:
        d = self.decoder
        fw = self.firmware or (0, 0, 0)
        st = self.stats
        payload = PicoStatus(
            connected=bool(self._up), firmware=f"{fw[0]}.{fw[1]}.{fw[2]}",
            protocol=proto.PROTOCOL_VERSION, packets=d.packets, crc_errors=d.crc_errors,
            bad_headers=d.bad_headers, skipped_bytes=d.skipped,
            clock_drift_ppm=float(self.clock_map.drift_ppm), faults=int(st["faults"]),
            battery_v=self._last_battery, telemetry=int(st["telemetry"]),
            connects=int(st["connects"]), stale_stops=int(st["stale_stops"]),
            nacks=int(st["nacks"]), rtt_ms=float(st["rtt_ms"]), reboots=int(st["reboots"]),
            held_cmd_vel=int(st["held_cmd_vel"]))
        level = "ok" if not (self._last_faults & ~proto.FAULT_CMD_TIMEOUT) else "warn"
        self.publish(f"status/{SOURCE}", payload.frame(now, self._status_seq, level, "pico link"))
        self._status_seq += 1
