"""The collision-avoidance rule (paper §5.2, eq. 8-9, with ``2/M`` mended to ``M/2``).

When other vehicles are strictly within ``R_d`` of vehicle ``i``, the rule takes over from the
policy. ``r_ij`` is the heading nearest to the bearing from ``i`` towards ``j``; the escape
heading is ``or_ij = (r_ij + M/2) mod M``. Vehicle ``i`` takes the allowed heading ``a`` that
minimises ``sum_j circ(a, or_ij)``. Ties (our choice): the heading needing the smaller turn
from the current one, then the lower index -- deterministic, and it keeps a straight course
when the escape is ambiguous.
"""

from __future__ import annotations

import numpy as np

from runtime.fusion import pairwise_distance
from runtime.grid import CIRC, M, bearing_heading


def avoid(
    pos: np.ndarray,
    heading: np.ndarray,
    allowed: np.ndarray,
    r_d: float,
    alive: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Escape headings (..., N) and where the rule is active (..., N) bool.

    pos (..., N, 2), heading (..., N), allowed (..., N, 8) the action masks. Where the rule is
    inactive the returned heading is meaningless; use ``np.where(active, escape, policy)``.
    """
    near = pairwise_distance(pos) < r_d
    n = pos.shape[-2]
    near &= ~np.eye(n, dtype=bool)
    if alive is not None:
        near &= alive[..., None, :] & alive[..., :, None]
    rel = pos[..., None, :, :] - pos[..., :, None, :]  # [..., i, j] = a_j - a_i
    r_ij = bearing_heading(rel[..., 0], rel[..., 1])
    or_ij = (r_ij + M // 2) % M
    # cost[..., i, a] = sum over near j of circ(a, or_ij)
    cost = (CIRC[or_ij] * near[..., None]).sum(axis=-2)
    key = cost * 64 + CIRC[np.asarray(heading)] * 8 + np.arange(M)
    key = np.where(allowed, key, np.iinfo(np.int64).max)
    return np.argmin(key, axis=-1), near.any(axis=-1)
