"""Distances over water: how far a cell is from a goal for a boat that cannot cross land.

On a rectangle of open water the straight-line distance is the way to a goal; on a chart area
an island or a pier lies across it, and steering by the straight line runs a boat into the
shore (the lawnmower then skips the waypoint after its stall count, and the water behind the
land goes unsearched). A goal's *water distance* is the length of the shortest 8-connected
path over water cells (a diagonal step counts sqrt 2), from a Dijkstra-like relaxation of the
whole grid at once in numpy (about 20 ms on the bay's 78 x 105 cells); the last 1024 (area,
goal) fields are kept, since the planners come back to the same waypoints. Where the straight line to a goal runs over water
(:func:`line_clear`) it is the way, and no field is made: on a chart of 40 000 cells a field
costs a third of a second, and most goals (the cells a boat is about to leave, the windows near
it) lie in open water.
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


def line_clear(water: np.ndarray, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """(V,) whether the straight line from each ``start`` (V, 2) cell to its ``goal`` (V, 2) runs
    over water only (sampled every half cell, a cell wide): there the straight line is the way,
    and no distance field is needed."""
    h, w = water.shape
    start, goal = np.asarray(start, dtype=np.float64), np.asarray(goal, dtype=np.float64)
    # each row's own samples (twice its length), so that a row's answer never depends on the
    # other rows it is asked with (a boat alone, or every boat of a simulated batch)
    n = np.ceil(2 * np.abs(goal - start).max(axis=-1)).astype(np.int64) + 1  # (V,)
    j = np.arange(int(n.max(initial=1)))[None, :]
    used = j < n[:, None]
    f = (np.minimum(j, n[:, None] - 1) / np.maximum(n[:, None] - 1, 1))[..., None]
    pts = start[:, None, :] + f * (goal - start)[:, None, :]  # (V, n, 2)
    ok = np.ones(len(start), dtype=bool)
    for off in (0.0, 0.45, -0.45):  # the line and its two sides: a cell wide
        x = np.rint(pts[..., 0] + off * np.sign(goal - start)[:, None, 1])
        y = np.rint(pts[..., 1] - off * np.sign(goal - start)[:, None, 0])
        inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
        xi, yi = np.clip(x, 0, w - 1).astype(np.int64), np.clip(y, 0, h - 1).astype(np.int64)
        ok &= (water[yi, xi] | ~inside | ~used).all(axis=1)
    return ok
