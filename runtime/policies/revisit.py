"""Revisit: look again, and once the strip is swept, go back to the cells that lean to a target.

Why: at the end of its first pass a vehicle's own map already ranks a target it missed among
the few most target-like undecided cells of its strip (on paper-c3, the lowest ``T`` of the
strip in half the cases), while the lawnmower's pass back re-sweeps the whole strip (150-350
steps; at three boats it does not end within ``k_max``). Going to those cells first makes the
rule faster than the lawnmower on all nine paper scenarios and more accurate on all nine
(docs/results.md, "The nine scenarios").

During the pass back (the plan's waypoints after ``LawnmowerPolicy.pass_end``) a vehicle steers
to its *suspect*: among the undecided cells of its own strip that lean to a target
(``-ln(p_bar/(1-p_bar)) < T < -tau``), the one with the lowest ``T + REVISIT_DISTANCE * d``,
``d`` its distance in cells (ties: row-major); when it has none, to a *weak suspect* chosen the
same way among the undecided cells with ``T < REVISIT_WEAK``; and it sweeps on when it has
neither. The distance term makes the tour near-first, so a vehicle does not cross its strip
for a suspect only a little lower than the one beside it. Weak suspects catch the targets the
first pass left looking nearly empty (4-6 misses in a pass); they come only after the suspects
because a strip swept once holds dozens of them, and at three boats chasing them first doubles
paper-t1's failures.

The rule keeps no state: a target's ``T`` falls as the vehicle comes near, so it stays the
suspect until declared; a false alarm's rises and drops out. While a vehicle has a suspect its
planner's stall clock is held, so the pass back's waypoints are not skipped as unreachable
during the detour. After the pass back the plan starts over and the rule rests until the next
pass back.

The first pass plans the fewest lanes that see every cell (``FEWEST_LANES``), not the
lawnmower's nearest whole number at its nominal spacing: the pass back goes back for what the
wider lanes leave doubtful. At four boats on 100 cells that is two lanes of 12.5 per strip
instead of three of 8.3 (paper-t2 28-33 steps faster); three and five boats plan the same lanes.
Edge lanes (``edge_lane = k``, ``EDGE_LANE = 0``: off) would run the outer lanes ``k`` cells
from the west and east edges; with weak suspects they cost 11-16 steps in the sum of the nine
mean search times and buy no accuracy.
"""

from __future__ import annotations

import numpy as np

from runtime.policies.base import Situation
from runtime.policies.lawnmower import LawnmowerPolicy, steer_towards
from runtime.policies.lookagain import LookAgainPolicy

REVISIT_DISTANCE = 0.2
"""``T`` units per cell of distance in the suspect's choice: one 10 cells further must lean 2 more
(about two more hits) to come first. On held-out episodes 903000..903499 (9 x 500, paired
against ``T`` alone) it lowers the sum of the nine mean search times from 1580.4 to 1567.9 and
the failures from 33 to 19; 0.1 and 0.5 do as well."""
REVISIT_TAU = 1.0
"""Suspects have ``T < -REVISIT_TAU``: leaning to a target. On
held-out episodes ``T < -2``, ``< 0``, ``< +1`` and ``< +2`` do as well."""
REVISIT_WEAK = 2.0
"""Weak suspects, visited when a strip has no suspect left, have ``T < REVISIT_WEAK``. On held-out
episodes (9 x 500, paired) 901000.. and 903000.. together: failures 28 -> 17 for a 3.8-step
lower sum of the nine mean search times; +1 and +3 do about as well."""
EDGE_LANE = 0
"""The rule's first-pass edge lanes, in cells from the area's edge (``LawnmowerPolicy.edge_lane``;
0 = off)."""
FEWEST_LANES = True
"""The rule's first pass has the fewest lanes that leave no cell unseen (``LawnmowerPolicy``'s
``fewest_lanes``: at most ``2 R_s - 1.5`` apart). Of the paper's scenarios only four boats differ: paper-t2's mean search time falls from
194.5 to 166.3 steps on episodes 0..499, at 100 % accuracy."""


def suspect_cells(
    s: Situation, planner: LawnmowerPolicy, tau: float = REVISIT_TAU, weak: float = REVISIT_WEAK
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(has (V,) bool, cell (V, 2), its T (V,)): each row's suspect (``T < -tau``) or, where it
    has none, weak suspect (``T < weak``), for rows in their pass back; holds the stall clock
    of the rows that have one."""
    has = np.zeros(len(s.pos), dtype=bool)
    cell = np.zeros((len(s.pos), 2), dtype=np.int64)
    belief = np.zeros(len(s.pos), dtype=np.float32)
    rows = np.flatnonzero(planner.index >= planner.pass_end)
    if rows.size == 0:
        return has, cell, belief
    pad, (_, h), wp = s.spec.pad, s.shape, s.belief_p.shape[-1]
    x0, x1 = planner.strip[rows, 0], planner.strip[rows, 1]
    # a narrower strip repeats its last column: the same cell twice does not change the argmin
    cx = np.minimum(x0[:, None] + np.arange(int((x1 - x0).max()))[None], x1[:, None] - 1)
    span = cx.shape[1]
    cx = np.broadcast_to(cx[:, None, :], (rows.size, h, span)).reshape(rows.size, -1)
    cy = np.repeat(np.arange(h), span)[None]
    t = s.belief_p.reshape(len(s.pos), -1)[rows[:, None], (cy + pad) * wp + cx + pad]
    undecided = (t > -s.sensor.threshold) & s.inside_p.ravel()[(cy + pad) * wp + cx + pad]
    strong = undecided & (t < -tau)
    cand = np.where(strong.any(axis=1, keepdims=True), strong, undecided & (t < weak))
    d = np.sqrt((cx - s.pos[rows, :1]) ** 2 + (cy - s.pos[rows, 1:]) ** 2)
    score = np.where(cand, t + REVISIT_DISTANCE * d, np.inf)
    j = np.argmin(score, axis=1)
    found = np.isfinite(score[np.arange(rows.size), j])
    has[rows] = found
    cell[rows] = np.stack([cx[np.arange(rows.size), j], cy[0, j]], axis=-1)
    belief[rows] = t[np.arange(rows.size), j]
    held = rows[found]
    planner.since[held] = 0
    planner.best[held] = np.inf
    return has, cell, belief


class RevisitPolicy(LookAgainPolicy):
    """The look-again rule, plus the revisit of suspects during the pass back."""

    name = "revisit"

    def __init__(
        self,
        tau: float = 3.0,
        revisit_tau: float = REVISIT_TAU,
        lane_spacing: int | None = None,
        stall: int = 25,
        edge_lane: int = EDGE_LANE,
        revisit_weak: float = REVISIT_WEAK,
        fewest_lanes: bool = FEWEST_LANES,
    ) -> None:
        if revisit_tau < 0:
            raise ValueError(f"revisit_tau must be >= 0, got {revisit_tau}")
        if revisit_weak < -revisit_tau:
            raise ValueError(f"revisit_weak must be >= -revisit_tau, got {revisit_weak}")
        super().__init__(tau, lane_spacing, stall, edge_lane, fewest_lanes)
        self.revisit_tau, self.revisit_weak = revisit_tau, revisit_weak

    def act(self, s: Situation) -> np.ndarray:
        heading = super().act(s)
        has, cell, _ = suspect_cells(s, self, self.revisit_tau, self.revisit_weak)
        return np.where(has, steer_towards(s.pos, s.heading, s.mask, cell, s.water), heading)
