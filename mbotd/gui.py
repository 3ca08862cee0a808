"""The web GUI: a small HTTP server on the loop, in the spirit of botgui.

It shows the SLAM map, the latest scan's rays, the particles, the SLAM, odometry and (in the
simulator) true poses, the planned path and the components' status, and a click on the map
sends a goal on ``plan/goal``. No dependency beyond asyncio: the page polls ``/state`` (about
5 Hz) and fetches ``/map`` when the map's sequence number changes. It listens on
``127.0.0.1`` by default; set ``gui.host = "0.0.0.0"`` to reach the robot from a laptop.
"""

from __future__ import annotations

import asyncio
import base64
import json
import math
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

import numpy as np

from mbotd import messages as m
from mbotd.bus import Bus, Policy
from mbotd.runtime import TaskContext

MAX_BODY = 4096
RAYS_SHOWN = 180


@dataclass(frozen=True, slots=True)
class GuiParams:
    enabled: bool = field(default=False, metadata={"help": "serve the web GUI (mbotd run/event "
                                                   "--gui turn it on)"})
    host: str = field(default="127.0.0.1", metadata={"help": "address to listen on (0.0.0.0: "
                                                     "every interface)"})
    port: int = field(default=8080, metadata={"help": "TCP port (0: any free port)",
                                              "range": (0, 65535)})


FRONTIER_MIN_M = 0.25
"""Frontiers shorter than this are not drawn (event 3's default ``event.frontier_min_m``)."""
FRONTIER_CELLS_SHOWN = 4000
"""Frontier cells sent to the page at most (largest frontiers first)."""


class GuiState:
    """The latest of everything the page draws, kept from bus subscriptions."""

    TOPICS = ("slam/map", "slam/pose", "odom", "lidar/scan", "slam/particles", "plan/path",
              "sim/true_pose", "sim/bumps")

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self.subs = {t: bus.subscribe(t, Policy.KEEP_LATEST, name="gui") for t in self.TOPICS}
        self.status_sub = bus.subscribe("status/*", Policy.FIFO, 256, name="gui")
        self.latest: dict[str, m.Frame] = {}
        self.status: dict[str, m.Status] = {}
        self.goal_seq = 0
        self._frontiers: tuple[int, list[list[float]]] = (-1, [])

    def poll(self) -> None:
        for topic, sub in self.subs.items():
            f = sub.get_nowait()
            if f is not None:
                self.latest[topic] = f
        for _, s in self.status_sub.drain():
            if isinstance(s, m.Status):
                self.status[s.source] = s

    def map_seq(self) -> int:
        f = self.latest.get("slam/map")
        return f.seq if isinstance(f, m.GridMap) else -1

    def map_json(self) -> dict[str, Any]:
        f = self.latest.get("slam/map")
        if not isinstance(f, m.GridMap):
            return {"seq": -1}
        h, w = f.log_odds.shape
        return {"seq": f.seq, "width": int(w), "height": int(h), "origin": [f.origin_x,
                f.origin_y], "resolution": f.resolution,
                "cells": base64.b64encode(np.ascontiguousarray(f.log_odds).tobytes()).decode()}

    def state_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"map_seq": self.map_seq()}
        for topic, key in (("slam/pose", "slam"), ("odom", "odom"), ("sim/true_pose", "truth")):
            f = self.latest.get(topic)
            if isinstance(f, (m.Pose, m.Odometry)):
                out[key] = [f.x, f.y, f.theta]
        pose = out.get("slam") or out.get("odom")
        scan = self.latest.get("lidar/scan")
        if isinstance(scan, m.Scan) and pose is not None and len(scan.ranges):
            step = max(1, len(scan.ranges) // RAYS_SHOWN)
            r = scan.ranges[::step].astype(np.float64)
            a = scan.angles[::step].astype(np.float64) + pose[2]
            ok = r > 0
            out["rays"] = np.round(np.column_stack((pose[0] + r[ok] * np.cos(a[ok]),
                                                    pose[1] + r[ok] * np.sin(a[ok]))),
                                   3).tolist()
        parts = self.latest.get("slam/particles")
        if isinstance(parts, m.Particles):
            out["particles"] = np.round(np.column_stack((parts.x, parts.y)), 3).tolist()
        path = self.latest.get("plan/path")
        if isinstance(path, m.Path):
            out["path"] = np.round(np.column_stack((path.x, path.y)), 3).tolist()
        out["frontiers"] = self.frontiers()
        bumps = self.latest.get("sim/bumps")
        if isinstance(bumps, m.Bump):
            out["bumps"] = bumps.count
        out["status"] = {name: {"level": s.level, "message": s.message,
                                "data": {k: _jsonable(v) for k, v in s.data.items()}}
                         for name, s in sorted(self.status.items())}
        return out

    def frontiers(self) -> list[list[float]]:
        """Centres of the frontier cells of the latest map (free cells beside unknown ones,
        in frontiers of at least ``FRONTIER_MIN_M``; event 3 explores towards them), at most
        ``FRONTIER_CELLS_SHOWN``; recomputed only when a new map arrives."""
        f = self.latest.get("slam/map")
        if not isinstance(f, m.GridMap):
            return []
        if self._frontiers[0] != f.seq:
            from mbotd.planning.frontiers import find_frontiers

            fr = find_frontiers(f.log_odds, f.origin_x, f.origin_y, f.resolution,
                                min_cells=max(1, math.ceil(FRONTIER_MIN_M / f.resolution)))
            pts: list[list[float]] = []
            for fz in fr:
                xs = f.origin_x + (fz.xs + 0.5) * f.resolution
                ys = f.origin_y + (fz.ys + 0.5) * f.resolution
                pts.extend(np.round(np.column_stack((xs, ys)), 3).tolist())
                if len(pts) >= FRONTIER_CELLS_SHOWN:
                    break
            self._frontiers = (f.seq, pts[:FRONTIER_CELLS_SHOWN])
        return self._frontiers[1]

    def goal(self, t: int, body: dict[str, Any]) -> m.Goal:
        x, y = float(body["x"]), float(body["y"])
        theta = float(body["theta"]) if body.get("theta") is not None else math.nan
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError("x and y must be finite numbers")
        g = m.Goal(t, self.goal_seq, x, y, theta)
        self.goal_seq += 1
        return g


def _jsonable(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _page() -> bytes:
    return resources.files("mbotd").joinpath("web/index.html").read_bytes()


async def serve(ctx: TaskContext, params: GuiParams,
                on_listening: Any = None) -> None:
    """Serve until cancelled; ``on_listening(port)`` is told the bound port."""
    state = GuiState(ctx.bus)
    page = _page()

    async def handle(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), 5.0)
            lines = head.decode("latin-1").split("\r\n")
            method, target, _ = (lines[0].split(" ") + ["", ""])[:3]
            headers = {k.strip().lower(): v.strip() for k, _, v in
                       (ln.partition(":") for ln in lines[1:] if ln)}
            length = int(headers.get("content-length", "0") or 0)
            if length > MAX_BODY:
                await _reply(writer, 413, b"body too large", "text/plain")
                return
            body = await reader.readexactly(length) if length else b""
            state.poll()
            path = target.split("?", 1)[0]
            if method == "GET" and path == "/":
                await _reply(writer, 200, page, "text/html; charset=utf-8")
            elif method == "GET" and path == "/state":
                # The frontiers of a new map come from a Numba kernel (compiled or loaded on
                # first use): off the loop.
                await ctx.clock.run_blocking(ctx.executor, state.frontiers)
                await _reply(writer, 200, json.dumps(state.state_json()).encode(),
                             "application/json")
            elif method == "GET" and path == "/map":
                await _reply(writer, 200, json.dumps(state.map_json()).encode(),
                             "application/json")
            elif method == "POST" and path == "/goal":
                try:
                    g = state.goal(ctx.clock.now_ns(), json.loads(body or b"{}"))
                except (ValueError, KeyError, TypeError) as e:
                    await _reply(writer, 400, f"bad goal: {e}".encode(), "text/plain")
                    return
                ctx.publish("plan/goal", g)
                await _reply(writer, 200, json.dumps({"goal_seq": g.seq}).encode(),
                             "application/json")
            else:
                await _reply(writer, 404, b"not found", "text/plain")
        except (asyncio.IncompleteReadError, asyncio.LimitOverrunError, TimeoutError,
                ConnectionError, ValueError):
            pass
        finally:
            writer.close()

    server = await asyncio.start_server(handle, params.host, params.port)
    port = server.sockets[0].getsockname()[1]
    ctx.log.info("gui listening", url=f"http://{params.host}:{port}/")
    if on_listening is not None:
        on_listening(port)
    async with server:
        await server.serve_forever()


async def _reply(writer: asyncio.StreamWriter, code: int, body: bytes, ctype: str) -> None:
    reason = {200: "OK", 400: "Bad Request", 404: "Not Found", 413: "Payload Too Large"}[code]
    writer.write(f"HTTP/1.1 {code} {reason}\r\nContent-Type: {ctype}\r\n"
                 f"Content-Length: {len(body)}\r\nCache-Control: no-store\r\n"
                 "Connection: close\r\n\r\n".encode() + body)
    await writer.drain()


async def gui_task(ctx: TaskContext) -> None:
    await serve(ctx, ctx.config.gui)
