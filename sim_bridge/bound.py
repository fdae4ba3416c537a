"""The per-episode sweep bound (docs/model.md, "Baselines"): how fast an idealised lawnmower could find the targets.

The area is split into ``N`` equal vertical strips, one vehicle each, already at its strip's
start (north end of its first lane). Each sweeps north-south lanes ``2 R_s + 1`` wide at one cell
per step with free turns (a lane change is a straight run between lane centres). The bound is
the step at which the last target first comes within ``R_s`` of a vehicle. No policy can beat it
by much: the ratio of a search time to it says how much room is left.
"""

from __future__ import annotations

import functools

import numpy as np


@functools.lru_cache(maxsize=32)
def sweep_paths(width: int, height: int, n: int, r_s: int) -> tuple[np.ndarray, np.ndarray]:
    """Every cell the idealised sweepers visit (P, 2) and the step they are there (P,)."""
    cells, times = [], []
    lane = 2 * r_s + 1
    for i in range(n):
        x0, x1 = i * width // n, (i + 1) * width // n
        centres = list(range(x0 + r_s, x1 + r_s, lane)) or [x0]
        centres = [min(c, x1 - 1) for c in centres]
        path: list[tuple[int, int]] = []
        down = True
        for k, c in enumerate(centres):
            ys = range(height) if down else range(height - 1, -1, -1)
            if k:  # straight run from the previous lane's end to this lane's start
                prev = path[-1]
                step = 1 if c > prev[0] else -1
                path += [(x, prev[1]) for x in range(prev[0] + step, c, step)]
            path += [(c, y) for y in ys]
            down = not down
        cells.append(np.array(path))
        times.append(np.arange(len(path)))
    return np.concatenate(cells), np.concatenate(times)


def sweep_bound(targets: np.ndarray, width: int, height: int, n: int, r_s: int) -> int:
    """The sweep bound (steps) of an episode whose targets are ``targets`` (m, 2)."""
    cells, times = sweep_paths(width, height, n, r_s)
    d2 = ((cells[None, :, :] - targets[:, None, :]) ** 2).sum(-1)
    first = np.where(d2 <= r_s**2, times[None, :], np.iinfo(np.int64).max).min(-1)
    return int(first.max())


def full_sweep(width: int, height: int, n: int, r_s: int) -> int:
    """Steps the idealised sweepers of :func:`sweep_paths` need to see every cell once: the
    time the field's completion times are set beside."""
    _, times = sweep_paths(width, height, n, r_s)
    return int(times.max()) + 1
