"""Finish: the revisit rule's first pass, then back for what the completion test still needs.

Why: the field protocol ends when the completion test (:mod:`runtime.completion`) holds, and
what keeps it from holding after the first pass is a few hundred cells scattered over the
area, each with a small chance of a target: cells a pass saw few times, or saw with unlucky
hits (under the null a cell's likelihood ratio is a martingale with mean 1, so the chance mass
never leaves a cell by sweeping past it once; it leaves only with more looks). The revisit
rule's pass back goes for the cells that lean to a target at ``P = 0.5`` per cell, then sweeps
the strip again; it does not look where the test's chance mass is.

During the pass back a vehicle steers to its *goal*: the cell of its own strip whose square
window of half-side ``R_s - 2`` (inside the sensing disc) holds the most *need*, the posterior
of a target in every open cell (neither declared nor cleared by the test's per-cell
thresholds; :func:`runtime.completion.need`), discounted by distance as ``need / (1 + d /
(FINISH_REACH R_s))``. It stays near the goal (under the turn limit it circles it, a look a
step) until the window's need falls, then takes the next. When the best window of its strip
holds less than ``FINISH_FLOOR`` of the mission's missed-target budget, it sweeps its strip's
pass back (the lawnmower's). Each vehicle works from its own (fused) map and its own strip, so no two
cross the area for one cell and no message is needed; the strips' edge cells, which the
neighbour's lanes see too, look needier in one boat's map than in the station's, and cost
that boat a few looks.

The first pass is the revisit rule's (the fewest lanes that see every cell) with look-again:
a cell about to leave the disc with ``T < -FINISH_TAU`` is looked at until the test declares
or the look clears it, so most targets are declared on the pass that finds them. The rule
keeps no state: the goal is chosen again every step from the map.
"""

from __future__ import annotations

import numpy as np

from runtime.completion import Completion, need
from runtime.policies.base import Situation
from runtime.policies.lawnmower import LawnmowerPolicy, steer_towards
from runtime.policies.lookagain import LookAgainPolicy
from runtime.policies.revisit import EDGE_LANE, FEWEST_LANES

FINISH_REACH = 2.0
"""Distance discount: a goal ``FINISH_REACH R_s`` cells away counts half as much as one here."""
FINISH_TAU = 1.0
"""Look-again: a leaving cell with ``T < -FINISH_TAU`` (more hits than one miss outweighs) is
looked at again before the vehicle moves on."""
FINISH_FLOOR = 0.05
"""A window needing less than this share of ``max_missed`` is not worth a goal."""


def completion_of(s: Situation) -> Completion:
    """The mission's completion test, which the rule cannot do without."""
    if s.completion is None:
        raise ValueError("the finish rule needs the mission's completion test (Situation.completion)")
    return s.completion


def box_sum(a: np.ndarray, r: int) -> np.ndarray:
    """(V, H, W) sums of ``a`` (V, H, W) over the square window of half-side ``r`` at every cell
    (cells outside count 0), from one integral image."""
    v, h, w = a.shape
    c = np.zeros((v, h + 1, w + 1), dtype=a.dtype)
    c[:, 1:, 1:] = a.cumsum(1).cumsum(2)
    y0, y1 = np.clip(np.arange(h) - r, 0, h), np.clip(np.arange(h) + r + 1, 0, h)
    x0, x1 = np.clip(np.arange(w) - r, 0, w), np.clip(np.arange(w) + r + 1, 0, w)
    return c[:, y1][:, :, x1] - c[:, y0][:, :, x1] - c[:, y1][:, :, x0] + c[:, y0][:, :, x0]


def best_window(
    gain: np.ndarray, d: np.ndarray, ok: np.ndarray, half_at: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each row's best window among the ``ok`` ones ((R, ...) arrays): its flat index, its
    ``gain`` and whether any was ``ok``, scoring ``gain / (1 + d / half_at)`` (a window
    ``half_at`` cells away counts half as much as one here)."""
    r = len(gain)
    score = np.where(ok, gain / (1.0 + d / half_at), -1.0).reshape(r, -1)
    j = np.argmax(score, axis=1)
    return j, gain.reshape(r, -1)[np.arange(r), j], score[np.arange(r), j] >= 0


def need_goals(
    s: Situation, planner: LawnmowerPolicy, reach: float = FINISH_REACH, floor: float = FINISH_FLOOR
) -> tuple[np.ndarray, np.ndarray]:
    """(has (V,) bool, goal (V, 2)): each row's goal, for rows in their pass back; holds the
    stall clock of the rows that have one."""
    test = completion_of(s)
    v = len(s.pos)
    has = np.zeros(v, dtype=bool)
    goal = np.zeros((v, 2), dtype=np.int64)
    rows = np.flatnonzero(planner.index >= planner.pass_end)
    if rows.size == 0:
        return has, goal
    pad, (_, h), wp, r_s = s.spec.pad, s.shape, s.belief_p.shape[-1], s.spec.r_s
    x0, x1 = planner.strip[rows, 0], planner.strip[rows, 1]
    span = int((x1 - x0).max())
    cx = x0[:, None] + np.arange(span)[None]  # (R, span)
    in_strip = cx < x1[:, None]
    read = np.minimum(cx, x1[:, None] - 1)
    idx = (np.arange(h)[None, :, None] + pad) * wp + read[:, None, :] + pad  # (R, h, span)
    t = s.belief_p.reshape(v, -1)[rows[:, None, None], idx]
    cells = (np.arange(h)[None, :, None], read[:, None, :])  # (R, h, span) of the area, no pad
    water = s.water[cells]
    prior = None if test.prior_map is None else test.prior_map[cells]  # a datum mission's own
    n = (need(t, test, prior) * (in_strip[:, None, :] & water)).astype(np.float32)
    gain = box_sum(n, max(1, r_s - 2))  # (R, h, span)
    d = np.sqrt(
        (cx[:, None, :] - s.pos[rows, 0, None, None]) ** 2
        + (np.arange(h)[None, :, None] - s.pos[rows, 1, None, None]) ** 2
    )
    # the land of a chart area is never looked at, needs nothing, and is no goal to sit on
    j, best, allowed = best_window(gain, d, in_strip[:, None, :] & water, reach * r_s)
    found = allowed & (best >= floor * test.max_missed)
    has[rows] = found
    goal[rows] = np.stack([cx[np.arange(rows.size), j % span], j // span], axis=-1)
    held = rows[found]
    planner.since[held] = 0
    planner.best[held] = np.inf
    return has, goal


class FinishPolicy(LookAgainPolicy):
    """The revisit rule's first pass and look-again, then the goals the completion test still
    needs during the pass back."""

    name = "finish"

    def __init__(
        self, reach: float = FINISH_REACH, floor: float = FINISH_FLOOR, tau: float = FINISH_TAU
    ) -> None:
        if reach <= 0:
            raise ValueError(f"reach must be positive, got {reach}")
        if floor < 0:
            raise ValueError(f"floor must be >= 0, got {floor}")
        super().__init__(tau=tau, edge_lane=EDGE_LANE, fewest_lanes=FEWEST_LANES)
        self.reach, self.floor = reach, floor

    def decided(self, s: Situation) -> float:
        """The completion test's declaration threshold: a target is looked at until the test
        declares it, not only until ``p_bar``."""
        return completion_of(s).t_declare

    def act(self, s: Situation) -> np.ndarray:
        heading = super().act(s)
        has, goal = need_goals(s, self, self.reach, self.floor)
        return np.where(has, steer_towards(s.pos, s.heading, s.mask, goal, s.water), heading)
