"""The collision rules: the jointly safe one missions use (``joint``) and the paper's
(§5.2, eq. 8-9, with ``2/M`` mended to ``M/2``; ``avoid``), kept for reproducing its tables.

The paper's rule: when other vehicles are strictly within ``R_d`` of vehicle ``i``, it takes
over from the policy. ``r_ij`` is the heading nearest to the bearing from ``i`` towards ``j``; the escape
heading is ``or_ij = (r_ij + M/2) mod M``. Vehicle ``i`` takes the allowed heading ``a`` that
minimises ``sum_j circ(a, or_ij)``. Ties (our choice): the heading needing the smaller turn
from the current one, then the lower index -- deterministic, and it keeps a straight course
when the escape is ambiguous. It resolves each vehicle alone: two boats head-on along an edge
can both escape into the same cell, which ``joint`` rules out.
"""

from __future__ import annotations

import numpy as np

from runtime.fusion import pairwise_distance
from runtime.grid import CIRC, DX, DY, M, bearing_heading

_DXY = np.stack([DX, DY], axis=-1)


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


def bearing_table(r: int) -> np.ndarray:
    """(2r+1, 2r+1) ``bearing_heading`` of every offset within ``r`` cells, indexed
    ``[dy + r, dx + r]``: integer lookups that every machine and the compiled step share."""
    k = np.arange(-r, r + 1)
    return bearing_heading(k[None, :], k[:, None])


def joint_headings(pos, head, mask, wide, request, r_d2, bearing, r_b, circ, dxy, taken, ruled):
    """The jointly safe collision rule for one swarm (docs/model.md, "Collision rule").

    pos (N, 2) cells, head (N,) headings, mask (N, 8) allowed headings, wide (N, 8) every free
    heading (the emergency turn), request (N,) the policy's headings (already allowed), r_d2
    ``R_d**2``, bearing ``bearing_table(r_b)`` with ``r_b >= R_d``, circ ``grid.CIRC``, dxy the
    (8, 2) moves. A vehicle whose mask is all False holds its cell (a lost boat). Writes the
    taken headings (N,) and where the rule chose them (N,) bool into ``taken`` and ``ruled``.

    A vehicle is under the rule when another is within two cells (Chebyshev: where one step of
    each can meet) or strictly within ``R_d`` and closing on it at the present headings. Under
    the rule it gives way (aims 90 degrees to starboard, ``head - 2``) to a vehicle on its
    starboard bow or beam (COLREGs rule 15), to one ahead on a near-reciprocal course (rule 14:
    both give way), to one it overtakes from abaft her beam (rule 13) and to a held vehicle
    ahead; otherwise it keeps its course (rule 17). The vehicles under the rule within two
    cells of each other, transitively, are resolved together: the joint headings with the least
    sum of keys ``circ(a, aim) * 64 + circ(a, head) * 8 + a`` with no two vehicles in one cell
    and no swap, searched exactly over the masks, then over ``wide`` if the masks admit none.
    Every other vehicle is three or more cells from all, so its request cannot meet anyone.
    Plain loops over small arrays: the compiled simulator step runs this very function.
    """
    n = pos.shape[0]
    never = np.iinfo(np.int64).max
    moving = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        taken[i] = request[i]
        ruled[i] = False
        for a in range(8):
            moving[i] = moving[i] or mask[i, a]
    risk = np.zeros((n, n), dtype=np.bool_)
    for i in range(n):
        for j in range(i + 1, n):
            dx, dy = pos[j, 0] - pos[i, 0], pos[j, 1] - pos[i, 1]
            d2 = dx * dx + dy * dy
            close = max(abs(dx), abs(dy)) <= 2
            if close or d2 < r_d2:
                ex, ey = dx, dy  # the offset after one more step at the present headings
                if moving[j]:
                    ex, ey = ex + dxy[head[j], 0], ey + dxy[head[j], 1]
                if moving[i]:
                    ex, ey = ex - dxy[head[i], 0], ey - dxy[head[i], 1]
                if close or ex * ex + ey * ey < d2:
                    risk[i, j] = risk[j, i] = True
    key = np.full((n, 8), never, dtype=np.int64)
    for i in range(n):
        if not moving[i]:
            continue
        give = False
        for j in range(n):
            if risk[i, j]:
                ruled[i] = True
                rel_i = (bearing[pos[j, 1] - pos[i, 1] + r_b, pos[j, 0] - pos[i, 0] + r_b] - head[i] + 8) % 8
                rel_j = (rel_i + head[i] + 12 - head[j]) % 8
                ahead = rel_i == 7 or rel_i <= 1
                head_on = ahead and (rel_j == 7 or rel_j <= 1) and circ[head[i], head[j]] >= 3
                overtaking = ahead and 3 <= rel_j <= 5
                starboard = rel_i == 6 or rel_i == 7
                give = give or head_on or overtaking or starboard or (ahead and not moving[j])
        aim = (head[i] + 6) % 8 if give else head[i]
        for a in range(8):
            key[i, a] = circ[aim, a] * 64 + circ[head[i], a] * 8 + a
    # groups: vehicles under the rule within two cells of each other, transitively
    group = np.full(n, -1, dtype=np.int64)
    for i in range(n):
        if ruled[i] and moving[i] and group[i] < 0:
            group[i] = i
            grew = True
            while grew:
                grew = False
                for p in range(n):
                    if group[p] == i:
                        for q in range(n):
                            close = max(abs(pos[q, 0] - pos[p, 0]), abs(pos[q, 1] - pos[p, 1])) <= 2
                            if group[q] < 0 and ruled[q] and moving[q] and close:
                                group[q] = i
                                grew = True
    members = np.empty(n, dtype=np.int64)
    opts = np.empty((n, 8), dtype=np.int64)
    okey = np.empty((n, 8), dtype=np.int64)
    nopt = np.empty(n, dtype=np.int64)
    bound = np.empty(n + 1, dtype=np.int64)
    idx = np.empty(n, dtype=np.int64)
    part = np.empty(n + 1, dtype=np.int64)
    cx = np.empty(n, dtype=np.int64)
    cy = np.empty(n, dtype=np.int64)
    best = np.empty(n, dtype=np.int64)
    for g in range(n):
        k = 0
        for i in range(n):
            if group[i] == g:
                members[k] = i
                k += 1
        if k == 0:
            continue
        found = False
        for stage in range(2):
            allowed = mask if stage == 0 else wide
            for lv in range(k):  # each member's options, in ascending key
                m, c = members[lv], 0
                for a in range(8):
                    if allowed[m, a]:
                        ka = key[m, a] + (0 if mask[m, a] else 512)  # fewest emergency turns first
                        s = c
                        while s > 0 and okey[lv, s - 1] > ka:
                            opts[lv, s] = opts[lv, s - 1]
                            okey[lv, s] = okey[lv, s - 1]
                            s -= 1
                        opts[lv, s] = a
                        okey[lv, s] = ka
                        c += 1
                nopt[lv] = c
            bound[k] = 0
            for lv in range(k - 1, -1, -1):
                bound[lv] = bound[lv + 1] + (okey[lv, 0] if nopt[lv] > 0 else 0)
            best_sum, lv = never, 0
            idx[0], part[0] = -1, 0
            while lv >= 0:
                idx[lv] += 1
                if idx[lv] >= nopt[lv] or part[lv] + okey[lv, idx[lv]] + bound[lv + 1] >= best_sum:
                    lv -= 1  # options are in ascending key: none further can do better
                    continue
                m, a = members[lv], opts[lv, idx[lv]]
                x, y = pos[m, 0] + dxy[a, 0], pos[m, 1] + dxy[a, 1]
                clash = False
                for f in range(n):  # a held vehicle's cell
                    clash = clash or (not moving[f] and pos[f, 0] == x and pos[f, 1] == y)
                for q in range(lv):
                    o = members[q]
                    same = cx[q] == x and cy[q] == y
                    swap = pos[o, 0] == x and pos[o, 1] == y and cx[q] == pos[m, 0] and cy[q] == pos[m, 1]
                    clash = clash or same or swap
                if clash:
                    continue
                cx[lv], cy[lv] = x, y
                if lv == k - 1:
                    best_sum = part[lv] + okey[lv, idx[lv]]
                    for q in range(k):
                        best[q] = opts[q, idx[q]]
                else:
                    part[lv + 1] = part[lv] + okey[lv, idx[lv]]
                    lv += 1
                    idx[lv] = -1
            if best_sum < never:
                found = True
                break
        for lv in range(k):
            m = members[lv]
            if found:
                taken[m] = best[lv]
            else:  # boxed in: the preferred allowed heading, and the simulator reports the hit
                c = never
                for a in range(8):
                    if mask[m, a] and key[m, a] < c:
                        c = key[m, a]
                        taken[m] = a


def joint(
    pos: np.ndarray,
    heading: np.ndarray,
    allowed: np.ndarray,
    wide: np.ndarray,
    request: np.ndarray,
    r_d: float,
) -> tuple[np.ndarray, np.ndarray]:
    """``joint_headings`` over leading dimensions: pos (..., N, 2), heading and request
    (..., N), allowed and wide (..., N, 8); the taken headings (..., N) and where the rule
    chose them (..., N) bool."""
    pos = np.asarray(pos, dtype=np.int64)
    lead = pos.shape[:-2]
    n = pos.shape[-2]
    r_b = max(int(np.ceil(r_d)), 2)
    table = bearing_table(r_b)
    taken = np.empty((*lead, n), dtype=np.int64)
    ruled = np.empty((*lead, n), dtype=bool)
    head = np.broadcast_to(np.asarray(heading, dtype=np.int64), (*lead, n))
    req = np.broadcast_to(np.asarray(request, dtype=np.int64), (*lead, n))
    for ix in np.ndindex(*lead):
        joint_headings(
            pos[ix],
            head[ix],
            allowed[ix],
            wide[ix],
            req[ix],
            r_d * r_d,
            table,
            r_b,
            CIRC,
            _DXY,
            taken[ix],
            ruled[ix],
        )
    return taken, ruled


def rule_applies(pos: np.ndarray, r_d: float, rule: str) -> np.ndarray:
    """(...) bool: the collision rule can act in the swarm at ``pos`` (..., N, 2): two vehicles
    strictly within ``r_d`` or, under the joint rule, within two cells (Chebyshev)."""
    d = pos[..., :, None, :] - pos[..., None, :, :]
    near = (d * d).sum(-1) < r_d * r_d
    if rule == "joint":
        near |= np.abs(d).max(-1) <= 2
    n = pos.shape[-2]
    return (near & ~np.eye(n, dtype=bool)).any((-1, -2))


def collision_rule(
    rule: str,
    pos: np.ndarray,
    heading: np.ndarray,
    allowed: np.ndarray,
    wide: np.ndarray,
    request: np.ndarray,
    r_d: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The taken headings (..., N) and where the rule chose them (..., N) bool, under
    ``rule`` (``MissionConfig.collision_rule``): 'paper' (``avoid``) or 'joint' (``joint``)."""
    if rule == "paper":
        esc, active = avoid(pos, heading, allowed, r_d)
        return np.where(active, esc, request), active
    return joint(pos, heading, allowed, wide, request, r_d)
