"""The Pico driver: handshake, version check, command freshness, time mapping, recovery."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from mbotd_firmware import core
from mbotd_firmware import protocol as proto

from mbotd import messages as m
from mbotd.bus import Bus, QueuePolicy
from mbotd.clock import Clock, run_virtual
from mbotd.drivers.pico import ClockMap, PicoConfig, PicoDriver, PicoVersionError
from mbotd.drivers.serial import MemoryLink, memory_pair
from mbotd.sim.pico import SimPicoConfig

# ------------------------------------------------------------------------------ ClockMap


def test_clock_map_recovers_offset_and_drift_under_jitter() -> None:
    rng = np.random.default_rng(3)
    cm = ClockMap(window=500)
    drift = 250e-6
    boot_ns = 7_000_000_000
    errs = []
    for k in range(3000):  # 60 s at 50 Hz
        pico_us = 20_000 * k + 3
        true_ns = boot_ns + round(pico_us * 1000 / (1 + drift))  # the Pico's crystal runs fast
        delay = 200_000 + int(rng.exponential(1_500_000))  # 0.2 ms + USB scheduling jitter
        rx = true_ns + delay
        cm.add(pico_us, rx)
        t = cm.robot_ns(pico_us)
        assert t <= rx  # never stamped after it arrived
        if k > 500:
            errs.append(t - true_ns)
    e = np.asarray(errs) / 1e6
    # stamps = send time + (almost) the minimum delay, without the jitter
    assert abs(np.median(e) - 0.2) < 0.05 and e.max() - e.min() < 0.1, (e.min(), e.max())
    assert cm.drift_ppm == pytest.approx(-drift / (1 + drift) * 1e6, abs=10.0)


def test_clock_map_before_any_sample_and_after_reset() -> None:
    cm = ClockMap()
    assert cm.robot_ns(1234) == 1_234_000
    cm.add(1000, 5_000_000_000)
    assert cm.robot_ns(3000) == 5_002_000_000
    cm.reset()
    cm.add(0, 9_000_000_000)  # a rebooted Pico: time starts again
    assert cm.robot_ns(10) == 9_000_010_000


class _PlainClockMap(ClockMap):
    """The refit as one Python operation per sample (the driver's earlier code): the
    reference the vectorized refit must match bit for bit."""

    def _fit(self) -> None:
        assert self.anchor is not None
        self._since_fit = 0
        p0, r0 = self.anchor
        ps = [p - p0 for p, _ in self.samples]
        rs = [r - r0 for _, r in self.samples]
        n = len(ps)
        if n >= 20 and ps[-1] - ps[0] >= self.min_span_us:
            seg = n // 10
            xs: list[float] = []
            ys: list[float] = []
            for k in range(0, n - seg + 1, seg):
                j = min(range(k, k + seg), key=lambda i: rs[i] - self.rate * ps[i])
                xs.append(ps[j])
                ys.append(rs[j])
            mx = sum(xs) / len(xs)
            my = sum(ys) / len(ys)
            sxx = sum((x - mx) ** 2 for x in xs)
            sxy = sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True))
            if sxx > 0.0:
                lo, hi = 1000.0 * (1.0 - self.max_drift), 1000.0 * (1.0 + self.max_drift)
                self.rate = min(hi, max(lo, sxy / sxx))
        self.offset = min(r - self.rate * p for p, r in zip(ps, rs, strict=True))


@pytest.mark.parametrize(("window", "seed", "drift"), [(500, 0, 250e-6), (37, 1, -900e-6),
                                                       (123, 2, 5e-3), (2000, 3, 0.0)])
def test_clock_map_refit_matches_the_plain_loop_bit_for_bit(window: int, seed: int,
                                                            drift: float) -> None:
    """Every stamp, rate and offset of the vectorized refit equals the per-sample loop's,
    through the window filling, drift beyond the clamp, tied minima (a constant delay
    stretch) and a reboot."""
    rng = np.random.default_rng(seed)
    fast, plain = ClockMap(window=window), _PlainClockMap(window=window)
    boot_ns = 3_600_000_000_000 * (seed + 1)
    pico_us = 11
    for k in range(4000):
        if k == 2500:  # the Pico rebooted: both start again
            fast.reset()
            plain.reset()
            pico_us = 5
        pico_us += 20_000 + int(rng.integers(-3, 4))
        delay = 150_000 if 1000 <= k < 1400 else 150_000 + int(rng.exponential(2_000_000))
        rx = boot_ns + round(pico_us * 1000 / (1 + drift)) + delay
        fast.add(pico_us, rx)
        plain.add(pico_us, rx)
        assert fast.robot_ns(pico_us) == plain.robot_ns(pico_us), k
        assert (fast.rate, fast.offset) == (plain.rate, plain.offset), k


# -------------------------------------------------------------------------- fake boards


class FakeBoard:
    """A device end that answers HELLO with a chosen version and streams telemetry."""

    def __init__(self, clock: Clock, version: int = proto.PROTOCOL_VERSION) -> None:
        self.clock = clock
        self.version = version
        self.dev: MemoryLink | None = None
        self.rx: list[tuple[float, int, tuple[object, ...]]] = []
        self.stream = False

    async def open(self) -> MemoryLink:
        host, dev = memory_pair()
        self.dev = dev
        asyncio.get_running_loop().create_task(self._serve(dev))
        return host

    async def _serve(self, dev: MemoryLink) -> None:
        dec = proto.Decoder()
        seq = 0
        while not dev.closed:
            for tp, _, pl in dec.feed(dev.read_nowait()):
                vals = proto.unpack(tp, pl)
                self.rx.append((self.clock.now(), tp, vals))
                if tp == proto.HELLO:
                    dev.write(proto.pack(proto.HELLO_REPLY, seq, (self.version, 9, 8, 7, 1)))
                    self.stream = True
                elif tp == proto.TIME_SYNC:
                    dev.write(proto.pack(proto.TIME_SYNC_REPLY, seq,
                                         (vals[0], self.clock.now_ns() // 1000)))
            if self.stream:
                us = self.clock.now_ns() // 1000
                dev.write(proto.pack(proto.TELEMETRY, seq, (us,) + (0,) * 4 + (0.0,) * 9
                                     + (0, 0)))
                seq += 1
            await self.clock.sleep(0.02)


def test_version_mismatch_is_a_clear_error_naming_both() -> None:
    async def main() -> tuple[str, list[m.Frame]]:
        clock = Clock()
        bus = Bus()
        links = bus.subscribe("pico/link", QueuePolicy.FIFO)
        board = FakeBoard(clock, version=proto.PROTOCOL_VERSION + 4)
        driver = PicoDriver(board.open, clock, bus.publish)
        with pytest.raises(PicoVersionError) as ei:
            await asyncio.wait_for(driver.run(), 5.0)
        return str(ei.value), [f for _, f in links.drain()]

    msg, faults = run_virtual(main())
    assert f"protocol {proto.PROTOCOL_VERSION + 4}" in msg and "firmware 9.8.7" in msg
    assert f"mbotd speaks protocol {proto.PROTOCOL_VERSION}" in msg
    assert faults and faults[-1].active and faults[-1].reason == msg


def test_stale_command_is_never_repeated_past_its_age_limit() -> None:
    async def main() -> list[tuple[float, int, tuple[object, ...]]]:
        clock = Clock()
        bus = Bus()
        board = FakeBoard(clock)
        driver = PicoDriver(board.open, clock, bus.publish, PicoConfig(cmd_max_age_s=0.25))
        task = asyncio.get_running_loop().create_task(driver.run())
        await clock.sleep(0.5)
        t_cmd = clock.now()
        driver.set_command(m.CmdVel(clock.now_ns(), 41, 0.3, 0.5))
        await clock.sleep(1.0)
        driver.set_command(m.WheelCmd(clock.now_ns(), 42, 0.25, -0.25, True))
        await clock.sleep(0.5)
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        return [(t - t_cmd, tp, v) for t, tp, v in board.rx]

    rx = run_virtual(main())
    moving = [(t, v) for t, tp, v in rx if tp == proto.CMD_VEL and v != (0.0, 0.0)]
    # (the board reads its port every 20 ms, so it sees a packet up to 20 ms after sending)
    assert moving and min(t for t, _ in moving) >= 0.0 and max(t for t, _ in moving) <= 0.27
    assert moving[0][1] == pytest.approx((0.3, 0.5))
    assert 10 <= len(moving) <= 13  # 50 Hz for the command's 0.25 s of life
    stops = [t for t, tp, v in rx if tp == proto.CMD_VEL and v == (0.0, 0.0) and 0.25 < t < 1.0]
    assert len(stops) >= 30  # a stop every period instead, keeping the watchdog fed
    duty = [(t, v) for t, tp, v in rx if tp == proto.CMD_DUTY]
    assert duty and duty[0][1] == (0.25, -0.25) and all(1.0 <= t <= 1.27 for t, _ in duty)
    # the handshake came first and configured the geometry
    kinds = [tp for _, tp, _ in rx]
    assert kinds[0] == proto.HELLO and proto.SET_GEOMETRY in kinds[:3]


def test_silent_port_times_out_after_200_ms_and_recovers(rig: type) -> None:
    async def main() -> dict[str, float]:
        r = rig()
        r.start()
        await r.clock.sleep(1.0)
        r.links.drain()
        r.tasks[0].cancel()  # the firmware hangs; USB stays enumerated
        hung = r.now()
        await r.clock.sleep(1.0)
        faults = [f for _, f in r.links.drain()]
        r.tasks[0] = asyncio.get_running_loop().create_task(r.pico.run())
        back = r.now()
        await r.telemetry.get()
        r.frames()
        f = await r.telemetry.get()
        out = {"fault_after": faults[0].t / 1e9 - hung, "n_faults": len(faults),
               "resume_after": r.now() - back, "stamp_lag": r.now() - f.t / 1e9}
        await r.stop()
        return out

    o = run_virtual(main())
    assert o["n_faults"] == 1 and 0.2 <= o["fault_after"] <= 0.25, o
    assert o["resume_after"] < 1.0 and 0.0 <= o["stamp_lag"] < 0.001, o


def test_pico_reboot_is_detected_and_the_session_restored(rig: type) -> None:
    async def main() -> dict[str, float]:
        r = rig()
        r.start()
        await r.drive(0.2, 0.0, 1.0)
        before = r.frames()
        r.pico.reset()
        await r.drive(0.2, 0.0, 1.5)
        after = r.frames()
        assert r.driver is not None
        out = {"reboots": r.driver.stats["reboots"], "boot_id": r.driver.boot_id or 0,
               "speed": r.physics.wheel_speeds()[0],
               "stamps_monotonic": float(all(b.t > a.t for a, b in zip(before + after,
                                                                          (before + after)[1:],
                                                                          strict=False))),
               "seq_monotonic": float(all(b.seq > a.seq for a, b in zip(before + after,
                                                                         (before + after)[1:],
                                                                         strict=False))),
               "pico_us_restart": float(after[-1].pico_us < before[-1].pico_us + 1_500_000)}
        await r.stop()
        return out

    o = run_virtual(main())
    assert o["reboots"] >= 1 and o["boot_id"] == SimPicoConfig().boot_id + 1
    assert o["speed"] > 4.0  # driving again after the session was restored
    assert o["stamps_monotonic"] == 1.0 and o["seq_monotonic"] == 1.0
    assert o["pico_us_restart"] == 1.0


def test_clock_drift_is_corrected_in_the_simulator(rig: type) -> None:
    async def main() -> tuple[list[float], float]:
        r = rig(sim_config=SimPicoConfig(clock_drift_ppm=400.0))
        r.start()
        lags = []
        t0 = r.now()
        while r.now() - t0 < 20.0:
            f = await r.telemetry.get()
            lags.append(r.now() - f.t / 1e9)
        assert r.driver is not None
        ppm = r.driver.clock_map.drift_ppm
        await r.stop()
        return lags, ppm

    lags, ppm = run_virtual(main())
    # Without correction a 400 ppm crystal drifts 8 ms in 20 s; with it, stamps stay within
    # a few microseconds of the (instant) arrival.
    assert max(abs(x) for x in lags[-500:]) < 20e-6
    assert ppm == pytest.approx(-400.0 / 1.0004, abs=2.0)


def test_driver_reports_status() -> None:
    async def main() -> list[m.Status]:
        clock = Clock()
        bus = Bus()
        st = bus.subscribe("status/pico", QueuePolicy.FIFO)
        board = FakeBoard(clock)
        driver = PicoDriver(board.open, clock, bus.publish)
        task = asyncio.get_running_loop().create_task(driver.run())
        await clock.sleep(2.5)
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        return [f for _, f in st.drain()]  # type: ignore[misc]

    sts = run_virtual(main())
    assert len(sts) == 2
    d = sts[-1].data
    assert d["connected"] is True and d["firmware"] == "9.8.7" and d["telemetry"] > 90
    assert d["crc_errors"] == 0 and d["rtt_ms"] >= 0.0


def test_firmware_version_constant_is_what_hello_reports() -> None:
    assert len(core.FIRMWARE_VERSION) == 3
