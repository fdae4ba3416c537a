"""Lawnmower: strips plus boustrophedon sweeps (a baseline: docs/model.md), the practitioner's planner.

The area is split into ``N`` vertical strips of equal width; the vehicles take them in the order
of their start ``x`` (ties: vehicle index), so nobody crosses the area first. Each strip is swept
in north-south lanes about ``lane_spacing`` apart (default ``R_s + R_s // 2``: a cell midway
between lanes is still seen about ``2 sqrt(R_s^2 - (s/2)^2)`` times per pass, enough to decide
it): the strip gets the nearest whole number of lanes, and at least enough that lanes stay within
``2 (R_s - 1)`` of each other (rounding, not a ceiling: with 3 boats on 100 x 100, 3 lanes of
11.1 instead of 4 of 8.3 cut paper-t1's mean search time from 265.5 to 238.8 steps on held-out
episodes 900000..900499, at the same accuracy),
ending each lane just close enough to the north and south edges that the strip's corners
stay within ``R_s`` (the disc covers the rest),
starting from the strip corner nearest the vehicle. A strip of two lanes (most scenarios: 5 boats
on 100 cells) may instead be joined mid-lane: the vehicle sweeps its near lane from where it is
to the nearer end, the other lane, then the rest of the first one, whenever that first pass is
shorter than the run to the corner (on held-out episodes 900000..900499 it cut the mean search
time by 3-11 steps on every two-lane scenario). When a pass is done the vehicle
sweeps back on lanes shifted by half a spacing, and so on, for as long as the mission lasts.
With ``edge_lane = k > 0`` the first pass's lane nearest the area's west (east) edge runs at most
``k`` cells from that edge instead of half a spacing in, so that the edge columns get about as
many looks as the rest (off for the lawnmower baseline and for the revisit rule:
``runtime.policies.revisit``). With ``fewest_lanes`` a strip gets the
fewest lanes at most ``2 R_s - 1.5`` apart instead (12.5 at ``R_s = 7``; every cell still
within ``R_s`` of a lane after rounding): a first pass that sees every cell at least a few
times, for a planner whose pass back goes back for the doubtful ones (the revisit rule). On 100
cells, of 1-12 boats, it changes one, two and four boats' strips (four: two lanes of 12.5
instead of three of 8.3).

A lost vehicle's strip is handed over, so that the others carry on and finish the mission:
once a vehicle has been without its liveliness token for ``LOST_AFTER`` steps
(``Situation.swarm_alive``; the simulator loses none), the nearest live strips on either side
each sweep the first pass of the lost strip's near half (an edge strip's one live side sweeps all
of it), after their own first pass, or at once if already on the pass back, and their revisits
then range over what they took too. Each vehicle works this out from its own view of who is
alive, so no message is needed; a vehicle that comes back plans its own strip again, and the
heirs carry on (the strip is swept twice, nothing is left unswept).

Steering respects the turn limit: each step the vehicle takes the allowed heading whose next cell
is nearest the current waypoint (ties: smaller turn, then lower index), or, when no allowed move
gets nearer (the waypoint is behind), the allowed heading closest in angle to the waypoint, so
that it turns round instead of running on straight until the stall rule skips the waypoint
(which loses up to ``stall`` steps and can bring two boats onto the same edge row). A waypoint counts as reached within one cell (Chebyshev);
one not approached for ``stall`` steps (say, behind an obstacle) is skipped. The collision rule
and the masks are applied by the caller as for every policy.
"""

from __future__ import annotations

import numpy as np

from runtime.grid import CIRC, DX, DY, M
from runtime.policies.base import Situation
from runtime.route import line_clear, water_distance

LOST_AFTER = 5
"""Steps without a vehicle's liveliness token before its strip is handed over: the token already
outlives a short radio gap by the Zenoh lease; this only keeps a flapping token from re-planning.
A vehicle whose token this one has never heard waits ten times as long: at start-up a peer's
token may reach one agent a few steps after the world saw it (steps can be milliseconds apart),
and an agent that never came up still has its strip swept."""


def strip_ranks(xs: np.ndarray) -> np.ndarray:
    """(N,) each vehicle's strip, from the vehicles' start ``x`` (N,): west to east, ties by
    vehicle index, so nobody crosses the area first."""
    ranks = np.empty(len(xs), dtype=np.int64)
    ranks[np.lexsort((np.arange(len(xs)), xs))] = np.arange(len(xs))
    return ranks


def strip_bounds(rank: int, n: int, width: int) -> tuple[int, int]:
    """Columns ``[x0, x1)`` of strip ``rank`` of ``n`` on an area ``width`` cells wide."""
    return rank * width // n, (rank + 1) * width // n


def strip_plan(
    rank: int, n: int, start: np.ndarray, shape: tuple[int, int], spacing: int, r_s: int
) -> np.ndarray:
    """(K, 2) waypoints of strip ``rank`` of ``n``: one pass, then the shifted pass back."""
    return strip_passes(rank, n, start, shape, spacing, r_s)[0]


def vehicle_plan(
    me: int,
    n: int,
    cell: tuple[int, int],
    starts: dict[int, tuple[int, int]],
    shape: tuple[int, int],
    r_s: int,
    water: np.ndarray | None = None,
) -> list[tuple[int, int]]:
    """Vehicle ``me``'s whole lawnmower plan (every waypoint cell, both passes) from cell
    ``cell``, on the strip ``strip_ranks`` gives it among the swarm's start cells ``starts``
    (vehicle -> (x, y)); a vehicle whose start is not known keeps its own strip's middle, so it
    ranks as by index. On a chart area (``water``) the waypoints lie on water (:func:`onto_water`)."""
    width = shape[0]
    xs = np.array([starts[v][0] if v in starts else (2 * v + 1) * width // (2 * n) for v in range(n)])
    plan, _ = strip_passes(int(strip_ranks(xs)[me]), n, np.array(cell), shape, r_s + r_s // 2, r_s)
    if water is not None:
        plan = onto_water(plan, water)
    return [(int(x), int(y)) for x, y in plan]


def strip_passes(
    rank: int,
    n: int,
    start: np.ndarray,
    shape: tuple[int, int],
    spacing: int,
    r_s: int,
    edge_lane: int = 0,
    fewest_lanes: bool = False,
) -> tuple[np.ndarray, int]:
    """:func:`strip_plan`'s waypoints and how many of them make up the first pass; with
    ``edge_lane = k > 0`` the first pass's lane nearest the west (east) edge of the area runs
    at most ``k`` cells from it; with ``fewest_lanes`` the strip gets the fewest lanes that
    leave no cell unseen instead of the nearest whole number at ``spacing`` (see the module
    docstring)."""
    w, h = shape
    x0, x1 = strip_bounds(rank, n, w)
    width = max(x1 - x0, 1)
    if fewest_lanes:
        # lanes at most 2 R_s - 1.5 apart: after rounding to cells a cell midway between two
        # lanes is still within R_s of both (seen a few times by each)
        lanes_n = max(1, int(np.ceil(width / (2 * r_s - 1.5))))
    else:
        # the nearest whole number of lanes (a ceiling would add a lane, a tenth of the mission
        # at three boats, to close a third of a gap), but never so few that a cell midway
        # between lanes falls outside both discs
        lanes_n = max(1, int(np.floor(width / spacing + 0.5)), int(np.ceil(width / (2 * (r_s - 1)))))
    lanes = x0 + (np.arange(lanes_n) + 0.5) * width / lanes_n
    shifted = np.clip(lanes + 0.5 * width / lanes_n, x0, x1 - 1)[::-1]
    if edge_lane:
        if x0 == 0:
            lanes[0] = min(lanes[0], edge_lane)
        if x1 == w:
            lanes[-1] = max(lanes[-1], w - 1 - edge_lane)
    # lane ends close enough to the north and south edges that the strip's corners, half a lane
    # off, stay within R_s even when a waypoint is reached a cell early
    half_gap = width / lanes_n / 2
    margin = int(np.sqrt(max((r_s - 1.5) ** 2 - half_gap**2, 0.0)))
    margin = min(margin, (h - 1) // 2)
    y_top, y_bot = margin, h - 1 - margin
    # start at the corner nearest the vehicle
    if abs(start[0] - lanes[-1]) < abs(start[0] - lanes[0]):
        lanes, shifted = lanes[::-1], shifted[::-1]
    top_first = abs(start[1] - y_top) <= abs(start[1] - y_bot)
    points = []
    first = 2 * lanes_n
    down = top_first
    for lane_set in (lanes, shifted):
        for x in lane_set:
            ends = (y_top, y_bot) if down else (y_bot, y_top)
            points += [(x, ends[0]), (x, ends[1])]
            down = not down
    if lanes_n == 2:
        # a vehicle that starts far from both ends of its near lane joins that lane where it is,
        # sweeps to the nearer end, sweeps the other lane, and comes back for the rest: one
        # extra lane change instead of a run to the corner along cells the lane sweeps again
        a, b = lanes
        near, far = (y_top, y_bot) if top_first else (y_bot, y_top)
        ys = int(np.clip(start[1], min(y_top, y_bot), max(y_top, y_bot)))
        mid = [(a, ys), (a, near), (b, near), (b, far), (a, far), (a, ys)]
        if _path_length(start, mid) < _path_length(start, points[:4]):
            sa, sb = sorted(shifted, key=lambda x: abs(x - a))
            points = [*mid, (sa, near), (sa, far), (sb, far), (sb, near)]
            first = len(mid)
    return np.rint(np.array(points)).astype(np.int64), first


def onto_water(points: np.ndarray, water: np.ndarray) -> np.ndarray:
    """(K, 2) ``points`` moved onto the water ((H, W) bool) of a chart area: a waypoint on land
    or outside the area goes to the nearest water cell of its own lane (column), so a lane ends
    at the shore; in a column without water, to the nearest water cell."""
    if water.all():  # open water (every rectangle mission): nothing to move
        return points
    out = points.copy()
    wy, wx = np.nonzero(water)
    for i, (x, y) in enumerate(points):
        if water[y, x]:
            continue
        col = np.flatnonzero(water[:, x])
        if col.size:
            out[i] = (x, col[np.argmin(np.abs(col - y))])
        else:
            j = np.argmin((wx - x) ** 2 + (wy - y) ** 2)
            out[i] = (wx[j], wy[j])
    return out


def _path_length(start: np.ndarray, points: list) -> float:
    """Steps along ``points`` from ``start`` (Chebyshev: a diagonal move is one step)."""
    p = np.vstack([np.asarray(start, dtype=float)[None], np.asarray(points, dtype=float)])
    return float(np.abs(np.diff(p, axis=0)).max(axis=1).sum())


class LawnmowerPolicy:
    """Strip-and-sweep coverage with waypoint steering under the turn limit."""

    name = "lawnmower"

    def __init__(
        self, lane_spacing: int | None = None, stall: int = 25, edge_lane: int = 0, fewest_lanes: bool = False
    ) -> None:
        if lane_spacing is not None and lane_spacing < 1:
            raise ValueError("lane_spacing must be >= 1")
        if edge_lane < 0:
            raise ValueError(f"edge_lane must be >= 0, got {edge_lane}")
        self.lane_spacing, self.stall, self.edge_lane = lane_spacing, stall, edge_lane
        self.fewest_lanes = fewest_lanes
        self.plan = np.zeros((0, 1, 2), dtype=np.int64)
        self.length = np.zeros(0, dtype=np.int64)
        self.index = np.zeros(0, dtype=np.int64)
        self.best = np.zeros(0)
        self.since = np.zeros(0, dtype=np.int64)
        self.strip = np.zeros((0, 2), dtype=np.int64)
        """(V, 2) each row's strip, columns [x0, x1)."""
        self.pass_end = np.zeros(0, dtype=np.int64)
        """(V,) waypoints in each row's first pass (the rest is the shifted pass back)."""
        self.ranks = np.zeros((0, 1), dtype=np.int64)
        """(V, N) the strip of every vehicle of the swarm, as each row planned them."""
        self.gone = np.zeros((0, 1), dtype=np.int64)
        """(V, N) steps each vehicle has been without its liveliness token, as each row saw it."""
        self.taken = np.zeros((0, 1), dtype=bool)
        """(V, N) the lost vehicles whose strips (or half of one) each row has taken over."""
        self.heard = np.zeros((0, 1), dtype=bool)
        """(V, N) the vehicles whose liveliness token each row has heard since it planned."""

    def _passes(self, s: Situation, rank: int, n: int, start: np.ndarray) -> tuple[np.ndarray, int]:
        """:func:`strip_passes` of strip ``rank`` of ``n`` from ``start``, with this planner's
        lanes."""
        spacing = self.lane_spacing or s.spec.r_s + s.spec.r_s // 2
        points, first = strip_passes(
            rank, n, start, s.shape, spacing, s.spec.r_s, self.edge_lane, self.fewest_lanes
        )
        return onto_water(points, s.water), first

    def _replan(self, s: Situation, rows: np.ndarray) -> None:
        plans = []
        for v in rows:
            self.ranks[v] = strip_ranks(s.swarm_pos[v, :, 0])
            rank = int(self.ranks[v, s.vehicle[v]])
            self.gone[v], self.taken[v], self.heard[v] = 0, False, False
            plans.append(self._passes(s, rank, s.n_vehicles, s.pos[v]))
            self.strip[v] = strip_bounds(rank, s.n_vehicles, s.shape[0])
        self._widen(max(len(p) for p, _ in plans))
        for v, (p, first) in zip(rows, plans, strict=True):
            self.plan[v, : len(p)] = p
            self.length[v] = len(p)
            self.pass_end[v] = first
            self.index[v] = 0
            self.best[v] = np.inf
            self.since[v] = 0

    def _widen(self, width: int) -> None:
        if width > self.plan.shape[1]:
            grown = np.zeros((self.plan.shape[0], width, 2), dtype=np.int64)
            grown[:, : self.plan.shape[1]] = self.plan
            self.plan = grown

    def _hand_over(self, s: Situation) -> None:
        """Take over the strips of the lost vehicles this row is the heir of (module docstring)."""
        self.gone = np.where(s.swarm_alive, 0, self.gone + 1)
        self.heard |= s.swarm_alive
        lost = self.gone >= np.where(self.heard, LOST_AFTER, 10 * LOST_AFTER)
        lost[np.arange(len(s.pos)), s.vehicle] = False
        n = s.n_vehicles
        for v in np.flatnonzero((lost & ~self.taken).any(axis=1)):
            ranks, live = self.ranks[v], np.flatnonzero(~lost[v])
            me = int(ranks[s.vehicle[v]])
            for j in np.flatnonzero(lost[v] & ~self.taken[v]):
                r, others = int(ranks[j]), ranks[live]
                below, above = others[others < r], others[others > r]
                if below.size and above.size:  # the live strips on either side: the near half each
                    part = (2 * r + int(me > r), 2 * n) if me in (below.max(), above.min()) else None
                else:  # an edge strip: its one live side, all of it
                    part = (r, n) if me == (below.max() if below.size else above.min()) else None
                if part is not None:
                    self._take(s, v, *part)
                    self.taken[v, j] = True

    def _take(self, s: Situation, v: int, rank: int, n: int) -> None:
        """Row ``v`` sweeps the first pass of strip ``rank`` of ``n`` after its own (at once if
        it is past it)."""
        end = int(self.pass_end[v])
        # it starts from where its own first pass ends, or from here when that is behind it
        start = s.pos[v] if self.index[v] >= end else self.plan[v, end - 1]
        points, first = self._passes(s, rank, n, start)
        seg = points[:first]
        plan = np.vstack([self.plan[v, :end], seg, self.plan[v, end : self.length[v]]])
        self._widen(len(plan))
        self.plan[v, : len(plan)] = plan
        self.length[v] = len(plan)
        if self.index[v] >= end:
            self.index[v], self.best[v], self.since[v] = end, np.inf, 0
        self.pass_end[v] = end + len(seg)
        x0, x1 = strip_bounds(rank, n, s.shape[0])
        self.strip[v] = min(self.strip[v, 0], x0), max(self.strip[v, 1], x1)

    def act(self, s: Situation) -> np.ndarray:
        nv = len(s.pos)
        if self.plan.shape[0] != nv:
            self.plan = np.zeros((nv, 1, 2), dtype=np.int64)
            self.length = np.ones(nv, dtype=np.int64)
            self.index = np.zeros(nv, dtype=np.int64)
            self.best = np.full(nv, np.inf)
            self.since = np.zeros(nv, dtype=np.int64)
            self.strip = np.zeros((nv, 2), dtype=np.int64)
            self.pass_end = np.ones(nv, dtype=np.int64)
            n = s.n_vehicles
            self.ranks = np.zeros((nv, n), dtype=np.int64)
            self.gone = np.zeros((nv, n), dtype=np.int64)
            self.taken = np.zeros((nv, n), dtype=bool)
            self.heard = np.zeros((nv, n), dtype=bool)
            self._replan(s, np.arange(nv))
        else:
            new = np.flatnonzero(s.step == 0)
            if new.size:
                self._replan(s, new)
        if s.swarm_alive is not None:
            self._hand_over(s)
        rows = np.arange(nv)
        for _ in range(2):  # advance past reached (or stalled) waypoints
            wp = self.plan[rows, self.index]
            dist = np.abs(wp - s.pos).max(-1)
            improved = dist < self.best
            self.since = np.where(improved, 0, self.since + 1)
            self.best = np.where(improved, dist, self.best)
            advance = (dist <= 1) | (self.since > self.stall)
            self.index = np.where(advance, (self.index + 1) % self.length, self.index)
            self.best = np.where(advance, np.inf, self.best)
            self.since = np.where(advance, 0, self.since)
        return steer_towards(s.pos, s.heading, s.mask, self.plan[rows, self.index], s.water)


def steer_towards(
    pos: np.ndarray, heading: np.ndarray, mask: np.ndarray, goal: np.ndarray, water: np.ndarray | None = None
) -> np.ndarray:
    """(V,) the allowed heading whose next cell is nearest ``goal`` (V, 2); ties: smaller turn,
    then lower index. When no allowed move gets nearer (the goal is behind), the allowed heading
    closest in angle to the goal's bearing instead: under the turn limit the nearest next cell
    is then straight on, and the vehicle would run away from the goal until a stall skipped it.
    On a chart area (``water`` (H, W) bool, not all water), for a vehicle whose straight line to
    its goal crosses land, "nearest" is over water, around the land
    (:func:`runtime.route.water_distance`)."""
    step = np.stack([DX, DY], axis=-1)
    nxt = pos[:, None, :] + step[None]
    d = np.sqrt(((nxt - goal[:, None, :]) ** 2).sum(-1))
    here = np.sqrt(((goal - pos) ** 2).sum(-1))
    tie = np.zeros_like(d)
    # rows whose straight line to the goal crosses land steer by water distance instead
    around = np.zeros(len(pos), dtype=bool)
    if water is not None and not water.all():
        around = ~line_clear(water, pos, goal)
        h, w = water.shape
    for r in np.flatnonzero(around):
        f = water_distance(water, (int(goal[r, 0]), int(goal[r, 1])))
        cx, cy = np.clip(nxt[r, :, 0], 0, w - 1), np.clip(nxt[r, :, 1], 0, h - 1)
        d[r] = np.where((nxt[r, :, 0] == cx) & (nxt[r, :, 1] == cy), f[cy, cx], np.inf)
        here[r] = f[min(max(pos[r, 1], 0), h - 1), min(max(pos[r, 0], 0), w - 1)]
        # a step along a shortest path lowers the distance by its own length: count it, or every
        # diagonal looks better than a straight step; of the many equally short water paths, the
        # one nearest the straight line
        to_goal = (goal[r] - pos[r]).astype(np.float64)
        cos = (step @ to_goal) / max(float(np.linalg.norm(to_goal)), 1e-9) / np.hypot(DX, DY)
        tie[r] = np.hypot(DX, DY) + 1e-2 * (1.0 - cos)
    key = np.where(mask, d + 1e-3 * CIRC[heading] + tie, np.inf)
    nearer = np.argmin(key, axis=-1).astype(np.int64) % M
    behind = ~(mask & (d < here[:, None] - 1e-9)).any(-1)
    if not behind.any():
        return nearer
    to_goal = (goal - pos).astype(np.float64)
    bearing = np.argmax(to_goal @ (step / np.linalg.norm(step, axis=1)[:, None]).T, axis=-1)
    # round land: the way the water path leaves, whatever the turn limit allows now
    bearing = np.where(around, np.argmin(d + tie, axis=-1), bearing)
    turn = np.where(mask, CIRC[bearing] + 1e-3 * np.minimum(d, 1e6), np.inf)
    return np.where(behind, np.argmin(turn, axis=-1) % M, nearer).astype(np.int64)
