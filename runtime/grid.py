"""Headings, moves and the action masks (docs/model.md, "Grid, vehicles and actions").

Coordinates are integer cell centres ``(x, y)``, origin top-left, ``x`` east, ``y`` south.
Heading ``h`` is one of ``M = 8`` directions ``0=E, 1=NE, 2=N, 3=NW, 4=W, 5=SW, 6=S, 7=SE``;
north is ``y - 1``. Every function is batched over arbitrary leading dimensions.

Mask rule (our choice where the paper is silent): a heading is allowed when it is within the
turn limit, stays inside the area and, with the safety filter on, does not enter a known
obstacle cell. If no heading passes, the turn limit widens one step (45 degrees) at a time
until one does; if even the full circle has no free move (a vehicle boxed in by obstacles),
the obstacle filter is dropped so that the vehicle is never stuck -- it then collides, which
the simulator reports honestly.
"""

from __future__ import annotations

import functools

import numpy as np

M = 8
DX = np.array([1, 1, 0, -1, -1, -1, 0, 1], dtype=np.int64)
DY = np.array([0, -1, -1, -1, 0, 1, 1, 1], dtype=np.int64)
HEADING_NAMES = ("E", "NE", "N", "NW", "W", "SW", "S", "SE")

_idx = np.arange(M)
# circ(a, b) = min(|a-b|, M-|a-b|): the paper's eq. 9 turn distance between two headings.
CIRC = np.minimum(np.abs(_idx[:, None] - _idx[None, :]), M - np.abs(_idx[:, None] - _idx[None, :]))


_DXY = np.stack([DX, DY], axis=-1)  # (8, 2): move's step along each heading
_DXY.flags.writeable = False
_ARANGE_M = np.arange(M)
_ARANGE_M.flags.writeable = False
_NEVER = np.iinfo(np.int64).max  # the cost of a forbidden heading

# _BITS[p, a]: bit a of the 8-bit pattern p (``as_pattern`` inverted).
_BITS = ((np.arange(256)[:, None] >> np.arange(M)) & 1).astype(bool)
_BITS.flags.writeable = False

# _WITHIN[k, h, a]: heading a is within k + 1 steps of 45 degrees of heading h.
_WITHIN = np.stack([k + 1 >= CIRC for k in range(M // 2)])


def circ(a: np.ndarray | int, b: np.ndarray | int) -> np.ndarray:
    """Turn distance between headings, in steps of 45 degrees (paper eq. 9, mended)."""
    d = np.abs(np.asarray(a) - np.asarray(b)) % M
    return np.minimum(d, M - d)


def move(pos: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Cell reached from ``pos`` (..., 2) by one step along ``heading`` (...)."""
    return pos + _DXY[np.asarray(heading)]


def inside_mask(pos: np.ndarray, width: int, height: int) -> np.ndarray:
    """(..., 8) bool: the move along each heading stays inside a ``width x height`` area."""
    nx = pos[..., 0:1] + DX
    ny = pos[..., 1:2] + DY
    return (nx >= 0) & (nx < width) & (ny >= 0) & (ny < height)


def obstacle_free_mask(pos: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
    """(..., 8) bool: the move along each heading does not enter an obstacle cell.

    ``obstacles`` is a bool map (H, W) shared by every vehicle, or (B, H, W) with one map per
    leading index of ``pos`` (B, ..., 2). Moves that leave the area count as free here; the
    inside mask rules them out.
    """
    h, w = obstacles.shape[-2:]
    nx = np.clip(pos[..., 0:1] + DX, 0, w - 1)
    ny = np.clip(pos[..., 1:2] + DY, 0, h - 1)
    if obstacles.ndim == 2:
        return ~obstacles[ny, nx]
    bidx = np.arange(obstacles.shape[0]).reshape((-1,) + (1,) * (pos.ndim - 1))
    return ~obstacles[bidx, ny, nx]


def allowed_mask(
    pos: np.ndarray,
    heading: np.ndarray,
    width: int,
    height: int,
    turn_limit: int = 1,
    obstacles: np.ndarray | None = None,
) -> np.ndarray:
    """(..., 8) bool mask of allowed headings, never all False (see module docstring).

    ``turn_limit`` is ``theta_max`` in steps of 45 degrees (1 = 45 deg: ``h-1, h, h+1``).
    ``obstacles``, when given, is the known-obstacle map of the safety filter.
    """
    inside = inside_mask(pos, width, height)
    free = inside if obstacles is None else inside & obstacle_free_mask(pos, obstacles)
    return mask_from_patterns(heading, as_pattern(free), as_pattern(inside), turn_limit)


def as_pattern(moves: np.ndarray) -> np.ndarray:
    """(...) uint8 from (..., 8) bool: bit ``a`` set where heading ``a`` is set."""
    return np.packbits(moves, axis=-1, bitorder="little")[..., 0]


@functools.lru_cache(maxsize=16)
def _inside_patterns(width: int, height: int) -> np.ndarray:
    """``move_patterns`` without obstacles, computed once per area (read-only)."""
    ys, xs = np.mgrid[:height, :width]
    out = as_pattern(inside_mask(np.stack([xs, ys], axis=-1), width, height))
    out.flags.writeable = False
    return out


def move_patterns(width: int, height: int, obstacles: np.ndarray | None = None) -> np.ndarray:
    """(..., H, W) uint8 pattern (``as_pattern``) of the free moves from every cell: inside the
    area and, with ``obstacles`` (..., H, W), not into an obstacle -- what ``allowed_mask``
    looks up for a vehicle on that cell, for maps that stay fixed over an episode."""
    inside = _inside_patterns(width, height)
    if obstacles is None:
        return inside.copy()
    # a move inside the area is blocked where the shifted obstacle map is set; one that leaves
    # it has no inside bit, whatever the border reads (here: no obstacle)
    obstacles = np.asarray(obstacles, dtype=bool)
    padded = np.zeros((*obstacles.shape[:-2], height + 2, width + 2), dtype=bool)
    padded[..., 1:-1, 1:-1] = obstacles
    blocked = np.zeros(obstacles.shape, dtype=np.uint8)
    for a in range(M):
        y0, x0 = 1 + DY[a], 1 + DX[a]
        blocked |= padded[..., y0 : y0 + height, x0 : x0 + width].astype(np.uint8) << np.uint8(a)
    return inside & ~blocked


def mask_from_patterns(
    heading: np.ndarray, free: np.ndarray, inside: np.ndarray, turn_limit: int
) -> np.ndarray:
    """``allowed_mask`` from the patterns (uint8, ``as_pattern``) of the free and of the inside
    moves: the free moves within the narrowest admitting turn limit; boxed in (no free move),
    any inside move."""
    out = _mask_table(turn_limit)[np.asarray(heading), free]
    stuck = free == 0
    if stuck.any():
        out[stuck] = _BITS[inside[stuck]]
    return out


def wide_mask(free: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """(..., 8) every free move whatever the turn limit (the collision rule's emergency turn),
    from the patterns of ``mask_from_patterns``; boxed in, any inside move."""
    return _BITS[np.where(free == 0, inside, free)]


@functools.lru_cache(maxsize=M)
def _mask_table(turn_limit: int) -> np.ndarray:
    """(8, 256, 8) allowed headings for each heading and each 8-bit pattern of free moves:
    the free moves within the smallest turn limit >= ``turn_limit`` that admits one."""
    free = _BITS
    table = np.zeros((M, 256, M), dtype=bool)
    for h in range(M):
        for limit in range(M // 2, turn_limit - 1, -1):  # narrowest admitting limit wins
            cand = free & (CIRC[h] <= limit)
            ok = cand.any(-1)
            table[h, ok] = cand[ok]
    return table


def nearest_allowed(requested: np.ndarray, mask: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Replace each requested heading that the mask forbids with the allowed heading nearest
    to it; ties go to the one nearer the current heading, then the lower index."""
    requested = np.asarray(requested)
    cost = CIRC[requested] * 64 + CIRC[np.asarray(heading)] * 8 + _ARANGE_M
    cost = np.where(mask, cost, _NEVER)
    return np.argmin(cost, axis=-1)


def bearing_heading(dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """Heading nearest to the bearing of the vector (dx, dy) in grid coordinates."""
    ang = np.arctan2(-np.asarray(dy, dtype=float), np.asarray(dx, dtype=float))
    return np.rint(ang / (2 * np.pi / M)).astype(np.int64) % M
