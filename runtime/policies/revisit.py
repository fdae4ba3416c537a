"""Revisit: look again, and once the strip is swept, go back to the cells that lean to a target.

Why: at the end of its first pass a vehicle's own map ranks a target it missed among the few
most target-like undecided cells of its strip. On held-out episodes 900000..900199 under the
look-again rule (``scripts/first_pass_ranks.py``) the missed target had the lowest ``T`` of the
strip in 11 of 22 cases on paper-c3 and 5 of 14 on paper-t1, and was among the 14 lowest in 20
and 13, while a strip holds on average 7.4 (c3) / 13.0 (t1) undecided cells with ``T < -1``.
The lawnmower's pass back re-sweeps the whole strip instead (another 150-350 steps; at three
boats it does not end within ``k_max``), so a first-pass miss was found late or not at all.

During the pass back (the plan's waypoints after ``LawnmowerPolicy.pass_end``) a vehicle steers
to its *suspect*: among the undecided cells of its own strip that lean to a target
(``-ln(p_bar/(1-p_bar)) < T < -tau``), the one with the lowest ``T + REVISIT_DISTANCE * d``,
``d`` its distance in cells (ties: row-major); when it has none, to a *weak suspect* chosen the
same way among the undecided cells with ``T < REVISIT_WEAK``; and it sweeps on when it has
neither. Why weak ones: at ``k_max`` a missed target was most often among the few lowest ``T``
of its owner's strip but above ``-tau`` (episodes 0..499 of paper-c3, t1, t5, t6: 11 of 14 among
the ten lowest, 12 of 14 above ``-tau``, mostly ``T`` -0.7 .. +2 after 5-22 looks: passes with
4-6 misses), often on the edge rows and columns that the pass back sees little or not at all.
Why only when no suspect is left: at three boats (paper-t1) the pass back does not end within
``k_max``, and a strip swept once holds dozens of such cells; chasing them before the suspects
doubled t1's failures (docs/results.md, "Weak suspects"). The distance term makes the tour of a
strip's suspects a near-first one: by ``T`` alone (the rule until
2026-12-15) a vehicle crossed a 33 x 100 strip for a suspect a little lower than the one beside
it, and on paper-t1 (three boats, the pass back starts near step 340) missed targets it had
ranked as suspects were left unvisited at ``k_max``. Like the look-again rule it keeps no
state: a target's ``T`` falls as the vehicle comes near, so it stays the suspect until
declared; a false alarm's rises and drops out. While a vehicle has a suspect its planner's
stall clock is held, so the pass back's waypoints are not skipped as unreachable during the
detour. After the pass back the plan starts over and the rule rests until the next pass back.

Edge lanes (``edge_lane = k``, off by default since the fifth 2026-12-15 session): the first pass
runs its lane nearest the west (east) edge of the area ``k`` cells from that edge instead of half
a spacing in, so that the edge columns are seen as often as the rest; the pass back is
unchanged. They were the default (``k = 3``) from the first 2026-12-15 session, when, before the
near-first and the weak suspects, they cut the rule's failures over four sets of 9 x 500
episodes from 110 to 87 for about 1.2 steps more per scenario mean. With both in place they buy
nothing: on the same four sets (0..499, 901000.., 902000.., 903000..; sums of the nine mean
search times, failures of 4500) off against 3 gave 1548.3 / 5 against 1559.3 / 5, 1558.9 / 3
against 1575.2 / 5, 1552.5 / 7 against 1566.4 / 9 and 1553.6 / 6 against 1564.8 / 8: 11-16 steps
lower sums and 21 failures of 18 000 against 27 (docs/results.md, "Edge lanes"). The weak suspects now
send the pass back to the edge cells the first pass saw little, where the edge lanes spent time
on every episode. Off, the rule's sweep is also the one a model's prior plans by default
(``ObsSpec.edge_lane = 0``), so a network that always takes the proposal plays this rule.

Fewest lanes (since the sixth 2026-12-15 session, ``FEWEST_LANES``): the first pass has the fewest
lanes that see every cell, not the lawnmower's nearest whole number at its nominal spacing. The
pass back goes back for what the wider lanes leave doubtful, so a first pass that only has to see
every cell pays: at four boats on 100 cells two lanes of 12.5 per strip instead of three of 8.3
(paper-t2 28-33 steps faster on four sets of 500); three and five boats plan the same lanes.
"""

from __future__ import annotations

import numpy as np

from runtime.policies.base import Situation
from runtime.policies.lawnmower import LawnmowerPolicy, steer_towards
from runtime.policies.lookagain import LookAgainPolicy

REVISIT_DISTANCE = 0.2
"""``T`` units per cell of distance in the suspect's choice: one 10 cells further must lean 2 more
(about two more hits) to come first. On held-out episodes (9 x 500, paired against ``T`` alone)
903000..903499: sum of the nine mean search times 1580.4 -> 1567.9, failures 33 -> 19;
901000..901499: 1573.8 -> 1567.1, 15 -> 9; 0.1 and 0.5 did as well (docs/results.md). Not part
of a model's contract: the shipped model, trained with ``T`` alone, also scores better with it."""
REVISIT_TAU = 1.0
"""Suspects have ``T < -REVISIT_TAU``: leaning to a target. Not part of a model's contract. On
held-out episodes ``T < -2``, ``< 0``, ``< +1`` and ``< +2`` did as well (docs/results.md)."""
REVISIT_WEAK = 2.0
"""Weak suspects, visited when a strip has no suspect left, have ``T < REVISIT_WEAK``. On held-out
episodes (9 x 500, paired) 901000.. and 903000.. together: failures 28 -> 17 for a 3.8-step
lower sum of the nine mean search times; +1 and +3 did about as well (docs/results.md). Not part
of a model's contract."""
EDGE_LANE = 0
"""The rule's first-pass edge lanes, in cells from the area's edge (``LawnmowerPolicy.edge_lane``;
0 = off; a model's prior takes ``ObsSpec.edge_lane`` instead)."""
FEWEST_LANES = True
"""The rule's first pass has the fewest lanes that leave no cell unseen (``LawnmowerPolicy``'s
``fewest_lanes``: at most ``2 R_s - 1.5`` apart) instead of the lawnmower's nearest whole number
at its nominal spacing; the ``lawnmower-revisit`` prior plans the same sweep. Of the paper's
scenarios only four boats differ (paper-t2: two lanes of 12.5 per strip instead of three of 8.3,
a third less first pass; the pass back goes back for what the wider lanes leave doubtful):
paper-t2 mean search time 194.5 -> 166.3 (0..499), 196.6 -> 167.3 (901000..), 197.8 -> 169.7
(902000..), 203.3 -> 170.4 (903000..), at 100 / 99.6 / 99.6 / 100 % accuracy (docs/results.md,
"Fewest lanes"). Not part of a model's contract."""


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
    undecided = t > -s.sensor.threshold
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
        return np.where(has, steer_towards(s.pos, s.heading, s.mask, cell), heading)
