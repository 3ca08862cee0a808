"""The web GUI: the page, the state and map it serves, and click-to-move goals."""

from __future__ import annotations

import asyncio
import base64
import json
import math
from pathlib import Path

import numpy as np

from mbotd import messages as m
from mbotd.config import load_config
from mbotd.gui import GuiParams, serve
from mbotd.runtime import Policy, Runtime, TaskContext, TaskSpec

CELLS = np.full((4, 6), -50, dtype=np.int8)
CELLS[0, :] = 100


async def http(port: int, method: str, path: str, body: bytes = b"") -> tuple[int, bytes]:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    writer.write(f"{method} {path} HTTP/1.1\r\nHost: x\r\nContent-Length: {len(body)}\r\n\r\n"
                 .encode() + body)
    await writer.drain()
    data = await reader.read()
    writer.close()
    head, _, payload = data.partition(b"\r\n\r\n")
    return int(head.split(b" ")[1]), payload


def test_gui_serves_state_map_and_takes_goals(tmp_path: Path) -> None:
    got: dict[str, object] = {}

    async def client(ctx: TaskContext) -> None:
        port_f: asyncio.Future[int] = asyncio.get_running_loop().create_future()
        server = asyncio.create_task(serve(ctx, GuiParams(True, "127.0.0.1", 0),
                                           port_f.set_result))
        port = await port_f
        goals = ctx.bus.subscribe("plan/goal")
        ctx.publish("slam/map", m.GridMap(1, 3, CELLS, -1.0, -0.5, 0.05, 0))
        ctx.publish("slam/pose", m.Pose(1, 0, 0.5, 0.25, math.pi / 2, 0))
        ctx.publish("lidar/scan", m.Scan(1, 0, np.array([1.0, 0.0], np.float32),
                                         np.array([0.0, 1.0], np.float32),
                                         np.array([0, 1], np.int64), np.zeros(2, np.uint8)))
        ctx.publish("status/planner", m.Status(1, 0, "planner", "ok", "planned", {"n": 2}))
        code, page = await http(port, "GET", "/")
        got["page"] = (code, b"<canvas" in page)
        code, state = await http(port, "GET", "/state")
        got["state"] = (code, json.loads(state))
        code, mp = await http(port, "GET", "/map")
        got["map"] = (code, json.loads(mp))
        got["goal"] = await http(port, "POST", "/goal", b'{"x": 1.5, "y": -0.25, "theta": 0.5}')
        got["bad"] = await http(port, "POST", "/goal", b'{"x": "here"}')
        got["404"] = (await http(port, "GET", "/nope"))[0]
        got["frame"] = goals.get_nowait()
        server.cancel()

    cfg = load_config(None, [f"recording.directory='{tmp_path}'"], env={})
    rt = Runtime(cfg, [TaskSpec("client", client, Policy.MAIN)], record=False)
    assert asyncio.run(rt.run()).status == 0
    assert got["page"] == (200, True)
    code, state = got["state"]  # type: ignore[misc]
    assert code == 200 and state["slam"] == [0.5, 0.25, math.pi / 2] and state["map_seq"] == 3
    # The one valid beam (1 m at 0 rad in the robot frame) ends 1 m along the robot's +y.
    assert len(state["rays"]) == 1
    assert abs(state["rays"][0][0] - 0.5) < 1e-3 and abs(state["rays"][0][1] - 1.25) < 1e-3
    assert state["status"]["planner"]["message"] == "planned"
    code, mp = got["map"]  # type: ignore[misc]
    assert code == 200 and (mp["width"], mp["height"]) == (6, 4)
    cells = np.frombuffer(base64.b64decode(mp["cells"]), np.int8).reshape(4, 6)
    assert np.array_equal(cells, CELLS)
    assert got["goal"][0] == 200  # type: ignore[index]
    assert got["bad"][0] == 400 and b"bad goal" in got["bad"][1]  # type: ignore[index]
    assert got["404"] == 404
    f = got["frame"]
    assert isinstance(f, m.Goal) and (f.x, f.y, f.theta) == (1.5, -0.25, 0.5)


def test_state_carries_the_frontier_cells_of_the_latest_map() -> None:
    from mbotd.bus import Bus
    from mbotd.gui import GuiState

    lo = np.full((20, 30), -50, dtype=np.int8)
    lo[:, 20:] = 0  # never seen east of x = 20: a 20-cell frontier along x = 19
    lo[5, 3] = 0    # one unseen cell: a frontier of 4 cells, below the 0.25 m minimum
    bus = Bus()
    gui = GuiState(bus)
    bus.publish("slam/map", m.GridMap(1, 7, lo, 1.0, 2.0, 0.05, 0))
    gui.poll()
    pts = np.array(gui.state_json()["frontiers"])
    assert pts.shape == (20, 2)
    np.testing.assert_allclose(pts[:, 0], 1.0 + 19.5 * 0.05)
    np.testing.assert_allclose(np.sort(pts[:, 1]), 2.0 + (np.arange(20) + 0.5) * 0.05)
    # Recomputed only for a new map; a fully known map has none.
    assert gui.frontiers() is gui.frontiers()
    known = lo.copy()
    known[known == 0] = -50
    bus.publish("slam/map", m.GridMap(2, 8, known, 1.0, 2.0, 0.05, 0))
    gui.poll()
    assert gui.state_json()["frontiers"] == []
