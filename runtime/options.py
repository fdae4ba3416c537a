"""Options: temporally extended moves, a goal cell flown under the turn limit until it ends.

A per-step heading asks a decision maker to carry a sweep's value back through a hundred
bootstraps; an *option* is one decision that lasts ``OPTION_RANGES`` of the sensing radius
(7-28 cells at ``R_s = 7``), so a mission is tens of decisions, not hundreds (Sutton, Precup and
Singh 1999). The option set is egocentric and the same on every area: ``GOAL_OPTIONS = 8 x
len(OPTION_RANGES)`` goals, option ``k`` at heading ``k // len(OPTION_RANGES)`` (the grid's
eight, ``runtime.grid``) and range ``OPTION_RANGES[k % len(OPTION_RANGES)] x R_s``; a diagonal
goal is as far in steps (Chebyshev) as a straight one. Goals are clipped to the area; a goal
option is *available* when its clipped goal is another cell of water (on a chart area an option
whose goal is land or outside is not offered, and the path follower goes round land,
:func:`runtime.policies.lawnmower.steer_towards`). The last option, ``RULE_OPTION``, flies the
finish rule (``runtime.policies.finish``) for ``R_s`` steps: the sweep and the cleanup a hand
rule would do, always available, so a learned choice starts from the best rule's moves and
decides where to leave them.

A goal option ends when the vehicle is within one cell (Chebyshev) of its goal, or at its
*deadline*: ``OPTION_SLACK`` times its length in steps, plus ``OPTION_TURN`` steps for the turn
onto it, after it began (the collision rule, an obstacle or the turn limit may keep a vehicle
from its goal); the rule option ends at its deadline. Everything here is a numpy function of
explicit state, shared by the simulator, the trainer and the agent process.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from runtime.grid import DX, DY, M

OPTION_RANGES = (1, 2, 4)
"""Option lengths in units of ``R_s``: a look beside the boat, a window further on, a lane run."""
GOAL_OPTIONS = M * len(OPTION_RANGES)
"""The goal options (heading x range)."""
RULE_OPTION = GOAL_OPTIONS
"""The index of the option that flies the finish rule for ``R_s`` steps."""
OPTIONS = GOAL_OPTIONS + 1
"""The number of options ``K``."""
OPTION_SLACK = 1.5
"""A deadline allows this many steps per step of the option's length."""
OPTION_TURN = 4
"""Steps added to every deadline: a turn of up to 180 degrees under the 45-degree turn limit."""


def option_goals(pos: np.ndarray, shape: tuple[int, int], r_s: int) -> np.ndarray:
    """(V, K, 2) every option's goal cell for vehicles at ``pos`` (V, 2) on an area ``shape``
    ``(W, H)`` cells, clipped to the area; the rule option's is the vehicle's own cell."""
    heading = np.repeat(np.arange(M), len(OPTION_RANGES))
    reach = np.tile(np.array(OPTION_RANGES) * r_s, M)
    step = np.stack([DX[heading], DY[heading]], axis=-1) * reach[:, None]
    goal = pos[:, None, :] + step[None]
    w, h = shape
    goal = np.stack([np.clip(goal[..., 0], 0, w - 1), np.clip(goal[..., 1], 0, h - 1)], axis=-1)
    return np.concatenate([goal, pos[:, None, :]], axis=1)


def option_available(pos: np.ndarray, goals: np.ndarray, water: np.ndarray) -> np.ndarray:
    """(V, K) whether each option is offered: a goal option when its goal is water ((H, W)
    bool) and not the vehicle's own cell or a neighbour of it (an option that would end at
    once); the rule option always."""
    far = np.abs(goals - pos[:, None, :]).max(-1) > 1
    ok = far & water[goals[..., 1], goals[..., 0]]
    ok[:, RULE_OPTION] = True
    return ok


def option_length(pos: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """(V,) steps from ``pos`` to ``goal`` (both (V, 2)) at one cell a step (Chebyshev)."""
    return np.abs(goal - pos).max(-1)


@dataclass
class OptionState:
    """The option each of V vehicles is flying: what an agent holds between decisions."""

    goal: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))
    """(V, 2) the goal cell."""
    option: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """(V,) the option's index, ``-1`` for none (a new mission: decide first)."""
    began: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """(V,) the step the option began at."""
    deadline: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """(V,) the step at which it ends whether or not the goal was reached."""

    @classmethod
    def empty(cls, v: int) -> OptionState:
        """V vehicles with no option yet."""
        return cls(
            goal=np.zeros((v, 2), dtype=np.int64),
            option=np.full(v, -1, dtype=np.int64),
            began=np.zeros(v, dtype=np.int64),
            deadline=np.zeros(v, dtype=np.int64),
        )

    def ended(self, pos: np.ndarray, step: np.ndarray) -> np.ndarray:
        """(V,) whose option is over at ``step`` (V,): none yet, a new mission (step 0), a goal
        option's goal within one cell, or the deadline reached."""
        arrived = (np.abs(self.goal - pos).max(-1) <= 1) & (self.option != RULE_OPTION)
        return (self.option < 0) | (step == 0) | arrived | (step >= self.deadline)

    def begin(
        self,
        rows: np.ndarray,
        option: np.ndarray,
        goals: np.ndarray,
        pos: np.ndarray,
        step: np.ndarray,
        r_s: int,
    ) -> None:
        """Rows ``rows`` (R,) take ``option`` (R,) of their ``goals`` (R, K, 2) at ``pos`` (R, 2)
        and ``step`` (R,); the rule option lasts ``r_s`` steps."""
        goal = goals[np.arange(len(rows)), option]
        self.goal[rows] = goal
        self.option[rows] = option
        self.began[rows] = step
        length = option_length(pos, goal)
        run = np.ceil(OPTION_SLACK * length).astype(np.int64) + OPTION_TURN
        self.deadline[rows] = step + np.where(option == RULE_OPTION, r_s, run)
