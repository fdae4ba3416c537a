"""Distances over water: how far a cell is from a goal for a boat that cannot cross land.

On a rectangle of open water the straight-line distance is the way to a goal; on a chart area
an island or a pier lies across it, and steering by the straight line runs a boat into the
shore (the lawnmower then skips the waypoint after its stall count, and the water behind the
land goes unsearched). A goal's *water distance* is the length of the shortest 8-connected
path over water cells (a diagonal step counts sqrt 2), from a Dijkstra-like relaxation of the
whole grid at once in numpy (about 20 ms on the bay's 78 x 105 cells); the last 1024 (area,
goal) fields are kept, since the planners come back to the same waypoints.
"""

from __future__ import annotations

import functools

import numpy as np

SQRT2 = float(np.sqrt(2.0))
_STEPS = [(dy, dx, SQRT2 if dy and dx else 1.0) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]


def water_distance(water: np.ndarray, goal: tuple[int, int]) -> np.ndarray:
    """(H, W) float32: each cell's shortest 8-connected path length over ``water`` ((H, W)
    bool) to ``goal`` (x, y); inf where land or unreachable. A goal on land is reached from its
    water neighbours (its own distance 0), so a waypoint at the shore still pulls."""
    return _field(water.tobytes(), water.shape, int(goal[0]), int(goal[1]))


@functools.lru_cache(maxsize=1024)
def _field(key: bytes, shape: tuple[int, int], gx: int, gy: int) -> np.ndarray:
    water = np.frombuffer(key, dtype=bool).reshape(shape)
    h, w = shape
    d = np.full((h + 2, w + 2), np.inf)
    ok = np.zeros((h + 2, w + 2), dtype=bool)
    ok[1:-1, 1:-1] = water
    gy, gx = min(max(gy, 0), h - 1), min(max(gx, 0), w - 1)
    ok[gy + 1, gx + 1] = True
    d[gy + 1, gx + 1] = 0.0
    while True:
        best = d.copy()
        for dy, dx, c in _STEPS:
            shifted = np.full_like(d, np.inf)
            shifted[max(dy, 0) : h + 2 + min(dy, 0), max(dx, 0) : w + 2 + min(dx, 0)] = d[
                max(-dy, 0) : h + 2 + min(-dy, 0), max(-dx, 0) : w + 2 + min(-dx, 0)
            ]
            np.minimum(best, shifted + c, out=best)
        best[~ok] = np.inf
        if np.array_equal(best, d):
            break
        d = best
    out = d[1:-1, 1:-1].astype(np.float32)  # a field per goal is kept: half the memory
    out.flags.writeable = False
    return out
