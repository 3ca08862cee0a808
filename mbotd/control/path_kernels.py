"""The path follower's one kernel: how far a pursuit arc strays from the path.

The follower checks up to eight candidate arcs every 50 Hz control period
(:meth:`~mbotd.control.path_following.PathFollower._carrot`); done in small numpy operations
that cost about 0.5 ms of the event loop per tick, the largest callback of a live run
(docs/gui.md). The same arithmetic in one compiled loop costs a few microseconds.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from mbotd.jit import kernel

F64 = npt.NDArray[np.float64]


@kernel
def arc_deviation(x: float, y: float, theta: float, cx: float, cy: float, fractions: F64,
                  pts: F64, dirs: F64, lens: F64, first: int, last: int) -> float:
    """Largest distance from segments ``first..last`` of the path (``pts`` (n, 2), unit
    ``dirs`` and ``lens`` per segment) of the points at ``fractions`` of the pursuit arc from
    pose ``(x, y, theta)`` to the carrot ``(cx, cy)`` (a straight line when the carrot is
    dead ahead)."""
    dx = cx - x
    dy = cy - y
    c = math.cos(theta)
    s = math.sin(theta)
    x_r = c * dx + s * dy
    y_r = -s * dx + c * dy
    l2 = x_r * x_r + y_r * y_r
    straight = l2 < 1e-12 or abs(y_r) < 1e-9
    k = 0.0
    half = 0.0
    if not straight:
        k = 2.0 * y_r / l2
        half = 2.0 * math.atan2(y_r, x_r) / k
    worst = 0.0
    for i in range(fractions.shape[0]):
        f = fractions[i]
        if straight:
            px = f * x_r
            py = f * y_r
        else:
            u = f * half
            px = math.sin(k * u) / k
            py = (1.0 - math.cos(k * u)) / k
        wx = x + c * px - s * py
        wy = y + s * px + c * py
        best = np.inf
        for j in range(first, last + 1):
            rx = wx - pts[j, 0]
            ry = wy - pts[j, 1]
            t = rx * dirs[j, 0] + ry * dirs[j, 1]
            t = min(max(t, 0.0), lens[j])
            ex = rx - t * dirs[j, 0]
            ey = ry - t * dirs[j, 1]
            d = math.hypot(ex, ey)
            if d < best:
                best = d
        if best > worst:
            worst = best
    return worst
