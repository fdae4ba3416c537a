"""Look again: the lawnmower, plus more looks at a cell it is about to leave undecided.

Why: with ``d = 0.9, f = 0.3`` one miss outweighs 1.8 hits, so a target seen 13 times in a pass is
left undeclared about 3 % of the time (4 misses among 13 looks), and the lawnmower finds it on the
pass back, 100-300 steps later, or not within ``k_max``: on held-out episodes 900000..900299 of
paper-c3, 11 % of the lawnmower's episodes ran past the end of its first pass.
A few more looks while the cell is still close settle it: a target's ``T`` falls by 1.1 per look
nine times in ten, an empty cell's rises by 1.9 seven times in ten.

A *leaving* cell of a vehicle lies in the vehicle's own strip, within ``R_s`` now but not after
the lawnmower's next move, is not within ``R_s - LOOK_MARGIN`` of the rest of the vehicle's
current pass (it would be seen again anyway), and leans to a target without being declared:
``-ln(p_bar/(1-p_bar)) < T < -tau``. The look-again heading steers towards the leaving cell with
the lowest ``T`` (ties: row-major, north first). The rule keeps no state of its own: the next step
tests again, so the vehicle keeps the cell in view while it stays ambiguous, and returns to its
lane (the lawnmower's waypoint) once the cell is declared or cleared.

``LookAgainPolicy`` always takes the look-again heading.
"""

from __future__ import annotations

import numpy as np

from runtime.grid import DX, DY
from runtime.observe import disc_cells
from runtime.policies.base import Situation
from runtime.policies.lawnmower import LawnmowerPolicy, steer_towards

LOOK_MARGIN = 1.5
"""A cell this much inside ``R_s`` of the rest of the pass counts as seen again (a few looks)."""


def leaving_cells(
    s: Situation, planner: LawnmowerPolicy, heading: np.ndarray, tau: float, decided: float | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(has (V,) bool, cell (V, 2), its T (V,)): each row's leaving cell, given the lawnmower's
    ``heading`` (V,) and ``planner`` after it chose that heading; a cell with ``T <= decided``
    counts as declared (default ``-ln(p_bar/(1-p_bar))``)."""
    decided = -s.sensor.threshold if decided is None else decided
    r_s = s.spec.r_s
    dy, dx = disc_cells(r_s)
    t, inside = s.belief_around(dy, dx)
    rows = np.arange(len(s.pos))
    cx, cy = s.pos[:, :1] + dx[None], s.pos[:, 1:] + dy[None]
    nx, ny = s.pos[:, :1] + DX[heading][:, None], s.pos[:, 1:] + DY[heading][:, None]
    leaves = (cx - nx) ** 2 + (cy - ny) ** 2 > r_s**2
    own = (cx >= planner.strip[:, :1]) & (cx < planner.strip[:, 1:])
    cand = inside & own & leaves & (t < -tau) & (t > decided)
    v, c = np.nonzero(cand)
    if v.size:
        again = seen_again(planner, v, np.stack([cx[v, c], cy[v, c]], axis=-1), r_s - LOOK_MARGIN)
        cand[v[again], c[again]] = False
    j = np.argmin(np.where(cand, t, np.inf), axis=1)
    cell = np.stack([cx[rows, j], cy[rows, j]], axis=-1)
    return cand[rows, j], cell, t[rows, j]


def seen_again(planner: LawnmowerPolicy, rows: np.ndarray, cells: np.ndarray, reach: float) -> np.ndarray:
    """(n,) whether each of ``cells`` (n, 2) lies within ``reach`` of the rest of the current pass
    of its row in ``rows`` (n,): the legs after the one to the current waypoint."""
    plan = planner.plan[rows].astype(np.float64)
    a, b = plan[:, :-1], plan[:, 1:]
    index = planner.index[rows]
    end = np.where(index < planner.pass_end[rows], planner.pass_end[rows], planner.length[rows])
    j = np.arange(a.shape[1])[None]
    legs = (j >= index[:, None]) & (j < end[:, None] - 1)
    p = cells[:, None, :].astype(np.float64)
    ab = b - a
    length2 = np.maximum((ab**2).sum(-1), 1e-12)
    u = np.clip(((p - a) * ab).sum(-1) / length2, 0.0, 1.0)
    d = np.sqrt(((a + u[..., None] * ab - p) ** 2).sum(-1))
    return (legs & (d <= reach)).any(-1)


class LookAgainPolicy(LawnmowerPolicy):
    """The lawnmower, steering towards a leaving cell whenever there is one."""

    name = "lookagain"

    def __init__(
        self,
        tau: float = 3.0,
        lane_spacing: int | None = None,
        stall: int = 25,
        edge_lane: int = 0,
        fewest_lanes: bool = False,
    ) -> None:
        if tau <= 0:
            raise ValueError(f"tau must be positive, got {tau}")
        super().__init__(lane_spacing, stall, edge_lane, fewest_lanes)
        self.tau = tau

    def decided(self, s: Situation) -> float:
        """``T`` at or below which the rule counts a cell declared: the paper's ``p_bar``."""
        return -s.sensor.threshold

    def act(self, s: Situation) -> np.ndarray:
        heading = super().act(s)
        has, cell, _ = leaving_cells(s, self, heading, self.tau, self.decided(s))
        return np.where(has, steer_towards(s.pos, s.heading, s.mask, cell, s.water), heading)
