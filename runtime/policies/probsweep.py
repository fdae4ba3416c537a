"""Probability-ordered sweep: high-probability water first (the datum search's baseline).

Why: when something is known beforehand (a last known position, a survey's contacts; a chart
mission's datums, docs/missions.md) the chance of a target is not even over the area, and a
search planner looks where it is highest first, instead of sweeping strips in order. The
lawnmower looks at a datum only when its lane comes there.

Each step every vehicle steers (by water distance) to its *goal*: the water cell whose square
window of half-side ``R_s - 2`` holds the most *need* (the completion test's posterior of a
target in every open cell, under the mission's prior: at the start the prior itself), discounted
by distance as ``need / (1 + d / (PROB_REACH R_s))``, among the windows farther than
``PROB_APART`` from every other vehicle's last known cell, so that the vehicles spread over the
high-probability water instead of crowding one window. A vehicle near its goal circles it (a look
a step) until the window's need falls; when no window holds ``PROB_FLOOR`` of the mission's
missed-target budget it sweeps its strip (the lawnmower's). The rule keeps no state.
"""

from __future__ import annotations

import numpy as np

from runtime.completion import need
from runtime.policies.base import Situation
from runtime.policies.finish import best_window, box_sum, completion_of
from runtime.policies.lawnmower import LawnmowerPolicy, steer_towards

PROB_REACH = 2.0
"""Distance discount: a goal ``PROB_REACH R_s`` cells away counts half as much as one here."""
PROB_APART = 2.0
"""Goals lie more than ``PROB_APART R_s`` from every other vehicle."""
PROB_FLOOR = 0.05
"""A window needing less than this share of ``max_missed`` is no goal."""


def need_map(s: Situation) -> np.ndarray:
    """(V, H, W) float32: every row's need over the area's water, from its own map."""
    test = completion_of(s)
    pad, (w, h) = s.spec.pad, s.shape
    t = s.belief_p[:, pad : pad + h, pad : pad + w]
    return (need(t, test, test.prior_map) * s.water[None]).astype(np.float32)


def probability_goals(
    s: Situation, reach: float = PROB_REACH, apart: float = PROB_APART, floor: float = PROB_FLOOR
) -> tuple[np.ndarray, np.ndarray]:
    """(has (V,) bool, goal (V, 2)): each row's goal cell, where it has one."""
    test, r_s = completion_of(s), s.spec.r_s
    (w, h), v = s.shape, len(s.pos)
    gain = box_sum(need_map(s), max(1, r_s - 2))  # (V, H, W)
    ys, xs = np.mgrid[0:h, 0:w]
    d = np.sqrt((xs[None] - s.pos[:, 0, None, None]) ** 2 + (ys[None] - s.pos[:, 1, None, None]) ** 2)
    ok = np.broadcast_to(s.water[None], gain.shape).copy()
    others = s.swarm_known.copy()
    others[np.arange(v), s.vehicle] = False
    for j in range(s.swarm_pos.shape[1]):  # keep clear of the windows the others are at
        near = (xs[None] - s.swarm_pos[:, j, 0, None, None]) ** 2 + (
            ys[None] - s.swarm_pos[:, j, 1, None, None]
        ) ** 2
        ok &= ~(others[:, j, None, None] & (near <= (apart * r_s) ** 2))
    j, best, allowed = best_window(gain, d, ok, reach * r_s)
    has = allowed & (best >= floor * test.max_missed)
    return has, np.stack([j % w, j // w], axis=-1)


class ProbabilitySweepPolicy(LawnmowerPolicy):
    """High-probability water first; the lawnmower's strips where nothing stands out."""

    name = "probsweep"

    def __init__(
        self, reach: float = PROB_REACH, apart: float = PROB_APART, floor: float = PROB_FLOOR
    ) -> None:
        if reach <= 0 or apart < 0 or floor < 0:
            raise ValueError("reach must be positive, apart and floor >= 0")
        super().__init__(fewest_lanes=True)
        self.reach, self.apart, self.floor = reach, apart, floor

    def act(self, s: Situation) -> np.ndarray:
        heading = super().act(s)
        has, goal = probability_goals(s, self.reach, self.apart, self.floor)
        self.since[has] = 0  # the strip's waypoints wait while the vehicle is away
        self.best[has] = np.inf
        return np.where(has, steer_towards(s.pos, s.heading, s.mask, goal, s.water), heading)
