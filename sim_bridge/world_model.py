"""Ground truth, sensing and collisions (docs/model.md, "Targets, obstacles and sensing").

Placement, in this order, from one Generator: obstacles (``runtime.mission.draw_obstacles``:
axis-aligned rectangles, the chart a boat knows too), then vehicle starts
(free cells, pairwise at least ``R_d`` apart, random headings), then targets (distinct free
cells that are not starts). Obstacles therefore never cover a target or a start.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from runtime.belief import SensorModel
from runtime.grid import M
from runtime.mission import MissionConfig, draw_obstacles
from runtime.observe import disc_cells, square_window


@dataclass
class World:
    """Ground truth of one episode."""

    targets: np.ndarray
    """(m, 2) target cells (x, y)."""
    obstacles: np.ndarray
    """(H, W) bool obstacle cells."""
    starts: np.ndarray
    """(N, 2) start cells."""
    headings: np.ndarray
    """(N,) start headings."""


def sample_world(cfg: MissionConfig, rng: np.random.Generator) -> World:
    """Draw one episode's ground truth."""
    w = cfg.width
    obstacles = draw_obstacles(cfg, rng)
    free = np.flatnonzero(~obstacles.ravel())
    starts: list[int] = []
    for _attempt in range(10_000):
        if len(starts) == cfg.n_vehicles:
            break
        c = int(free[rng.integers(free.size)])
        cx, cy = c % w, c // w
        if all((cx - s % w) ** 2 + (cy - s // w) ** 2 >= cfg.obs.r_d**2 for s in starts):
            starts.append(c)
    else:
        raise ValueError(f"{cfg.name}: cannot place {cfg.n_vehicles} vehicles {cfg.obs.r_d} cells apart")
    open_cells = ~obstacles.ravel()
    open_cells[starts] = False
    candidates = np.flatnonzero(open_cells)  # np.setdiff1d(free, starts): sorted, without sorting
    if cfg.density is None:
        tcells = rng.choice(candidates, size=cfg.n_targets, replace=False)
    else:  # a datum mission: targets where the prior says
        p = cfg.density.ravel()[candidates]
        tcells = rng.choice(candidates, size=cfg.n_targets, replace=False, p=p / p.sum())
    s = np.array(starts)
    return World(
        targets=np.stack([tcells % w, tcells // w], axis=1).astype(np.int64),
        obstacles=obstacles,
        starts=np.stack([s % w, s // w], axis=1).astype(np.int64),
        headings=rng.integers(0, M, size=cfg.n_vehicles).astype(np.int64),
    )


def scan(
    world: World, x: int, y: int, u: np.ndarray, r_s: int, r_o: int, sensor: SensorModel
) -> tuple[np.ndarray, ...]:
    """One vehicle's sonar scan at (x, y): returns ``z`` over the sensing disc (``disc_cells``
    order; cells outside the area are ``inside`` False) given uniform draws ``u``, and the
    obstacle bits of the (2 r_o - 1)^2 window, row-major (outside cells read False)."""
    h, w = world.obstacles.shape
    dy, dx = disc_cells(r_s)
    xs, ys = x + dx, y + dy
    inside = (xs >= 0) & (xs < w) & (ys >= 0) & (ys < h)
    truth = ((xs[:, None] == world.targets[None, :, 0]) & (ys[:, None] == world.targets[None, :, 1])).any(1)
    z = sense(truth, u, sensor)
    oy, ox, ok = square_window(x, y, r_o, w, h)
    obst = np.zeros(ok.shape, dtype=bool)
    obst[ok] = world.obstacles[oy[ok], ox[ok]]
    return z, inside, obst.ravel(), ys * w + xs


def sense(truth: np.ndarray, u: np.ndarray, sensor: SensorModel) -> np.ndarray:
    """Sonar returns z given ground truth ``truth`` (bool) and uniform draws ``u`` in [0, 1):
    ``z = 1`` with probability d on a target cell and f elsewhere, independently per draw."""
    return u < np.where(truth, np.float32(sensor.d), np.float32(sensor.f))


@functools.lru_cache(maxsize=16)
def _off_diagonal(n: int) -> np.ndarray:
    out = ~np.eye(n, dtype=bool)
    out.flags.writeable = False
    return out


def collisions(prev: np.ndarray, new: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
    """(..., N) bool: vehicle entered an obstacle, shares a cell, or swapped cells with another.

    prev, new (..., N, 2) cells before and after the move; obstacles (..., H, W) or (H, W).
    """
    h, w = obstacles.shape[-2:]
    # minimum/maximum rather than np.clip: the same integers without clip's per-call overhead
    x = np.minimum(np.maximum(new[..., 0], 0), w - 1)
    y = np.minimum(np.maximum(new[..., 1], 0), h - 1)
    if obstacles.ndim == 2:
        hit = obstacles[y, x]
    else:
        bidx = np.arange(obstacles.shape[0]).reshape((-1,) + (1,) * (new.ndim - 2))
        hit = obstacles[bidx, y, x]
    # Cells as single integers (width + 2 keeps off-area cells distinct).
    c_new = new[..., 1] * (w + 2) + new[..., 0]
    c_old = prev[..., 1] * (w + 2) + prev[..., 0]
    off = _off_diagonal(new.shape[-2])
    same = c_new[..., :, None] == c_new[..., None, :]
    into = c_new[..., :, None] == c_old[..., None, :]  # [i, j]: i moved onto j's old cell
    swap = into & into.swapaxes(-1, -2)
    return hit | ((same | swap) & off).any(-1)
