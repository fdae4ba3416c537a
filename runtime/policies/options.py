"""Option policies: a vehicle decides only when its option ends, and flies the goal meanwhile.

:class:`OptionPolicy` holds each vehicle's :class:`runtime.options.OptionState` (what an agent
keeps between decisions), asks :meth:`OptionPolicy.choose` for a new option where one ended,
and steers to the goal under the turn limit (:func:`runtime.policies.lawnmower.steer_towards`;
the caller applies the masks and the collision rule, as for every policy). It steps a finish
rule every step, whatever the option, so that the rule's plan follows the vehicle and the rule
option (``RULE_OPTION``) takes its heading. Before it decides it adds to the situation what the
option input needs beyond the boat's map: the others' goals as heard (:func:`with_goals`) and
where the others have looked (:class:`OthersLooks`).

:class:`GreedyOptionPolicy` (``greedy``) is the greedy information-gain choice among the
options: each option's *gain* is the need (:func:`runtime.completion.need`: the posterior of a
target in every cell the completion test still holds open) in the windows of half-side
``R_s - 2`` at every ``R_s`` along its line, counting only the cells nearer this vehicle than
any other it knows of (its Voronoi share, so that two boats do not go for the same cells), per
step of the option's deadline (it never takes the rule option, whose gain it cannot see
ahead). Where no option gains ``GREEDY_FLOOR`` of the mission's
missed-target budget, it takes the option whose goal is nearest the best window of its share
over the whole area (the finish rule's choice: need discounted by distance). It needs no
training: the baseline a learned choice among the same options must beat by a wide margin.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from runtime.completion import need
from runtime.observe import disc_cells
from runtime.options import (
    OPTION_SLACK,
    OPTION_TURN,
    RULE_OPTION,
    OptionState,
    option_available,
    option_goals,
)
from runtime.policies.base import Situation
from runtime.policies.finish import FINISH_REACH, FinishPolicy, best_window, box_sum
from runtime.policies.lawnmower import steer_towards

GREEDY_FLOOR = 0.05
"""An option gaining less than this share of ``max_missed`` counts as gaining nothing."""


def with_goals(s: Situation, state: OptionState) -> Situation:
    """``s`` with every vehicle's heard goal: as it is where ``s`` has them (an agent's, from the
    poses), else (the simulator, whose one policy flies every vehicle of each episode, rows
    episode by episode) each vehicle's goal in ``state`` before this step's decisions, none at a
    mission's step 0 (the poses of step 0 follow no command)."""
    if s.swarm_goal is not None:
        return s
    n = s.n_vehicles
    goal = state.goal.reshape(-1, n, 2)
    known = ((state.option >= 0) & (s.step > 0)).reshape(-1, n)
    return dataclasses.replace(s, swarm_goal=np.repeat(goal, n, 0), swarm_goal_known=np.repeat(known, n, 0))


class OthersLooks:
    """Where the other boats have looked, built from the poses each row heard: per row and
    cell, the steps at which the cell lay in another known boat's sensing disc (an agent's
    policy holds one row and steps it every step, the simulator's every vehicle of the batch;
    in lock-step both hear every pose of every step, so both count the same)."""

    def __init__(self) -> None:
        self.count = np.zeros((0, 0, 0), dtype=np.int32)

    def add(self, s: Situation) -> Situation:
        """Count the discs at ``s``'s known poses of the other vehicles (a row at step 0 starts
        from nothing); ``s`` with the counts as ``others_looked``."""
        (w, h), v = s.shape, len(s.pos)
        if self.count.shape != (v, h, w):
            self.count = np.zeros((v, h, w), dtype=np.int32)
        self.count[s.step == 0] = 0
        dy, dx = disc_cells(s.spec.r_s)
        other = s.swarm_known.copy()
        other[np.arange(v), s.vehicle] = False
        r, j = np.nonzero(other)
        xs, ys = s.swarm_pos[r, j, 0, None] + dx, s.swarm_pos[r, j, 1, None] + dy
        ok = (xs >= 0) & (xs < w) & (ys >= 0) & (ys < h)
        rows = np.broadcast_to(r[:, None], xs.shape)
        np.add.at(self.count, (rows[ok], ys[ok], xs[ok]), 1)
        return dataclasses.replace(s, others_looked=self.count)


class OptionPolicy:
    """Options held between decisions; subclasses choose."""

    name = "options"

    def __init__(self) -> None:
        self.state = OptionState.empty(0)
        self.rule = FinishPolicy()
        self.looks = OthersLooks()

    def choose(self, s: Situation, rows: np.ndarray, goals: np.ndarray, available: np.ndarray) -> np.ndarray:
        """(R,) an option for each of ``rows`` (R,), given their option ``goals`` (R, K, 2) and
        which are ``available`` (R, K)."""
        raise NotImplementedError

    def due(self, s: Situation) -> np.ndarray:
        """(V,) which vehicles decide this step: those whose option ended."""
        return self.state.ended(s.pos, s.step)

    def act(self, s: Situation) -> np.ndarray:
        v = len(s.pos)
        if len(self.state.option) != v:
            self.state = OptionState.empty(v)
        rule = self.rule.act(s)
        s = self.looks.add(with_goals(s, self.state))  # the goals heard before this step's decisions
        rows = np.flatnonzero(self.due(s))
        if rows.size:
            goals = option_goals(s.pos[rows], s.shape, s.spec.r_s)
            available = option_available(s.pos[rows], goals, s.water)
            pick = self.choose(s, rows, goals, available)
            self.state.begin(rows, pick, goals, s.pos[rows], s.step[rows], s.spec.r_s)
        return fly(s, self.state, rule)


def held_goal(policy: object) -> tuple[int, int, int] | None:
    """(option, x, y): the option an agent's option policy (one vehicle) flies, for its command;
    None for any other policy or before its first decision."""
    if not isinstance(policy, OptionPolicy) or len(policy.state.option) != 1 or policy.state.option[0] < 0:
        return None
    return int(policy.state.option[0]), int(policy.state.goal[0, 0]), int(policy.state.goal[0, 1])


def fly(s: Situation, state: OptionState, rule: np.ndarray) -> np.ndarray:
    """(V,) headings: to each goal option's goal, the finish rule's ``rule`` (V,) under the rule
    option."""
    goal = steer_towards(s.pos, s.heading, s.mask, state.goal, s.water)
    return np.where(state.option == RULE_OPTION, rule, goal)


def voronoi_need(s: Situation, rows: np.ndarray) -> np.ndarray:
    """(R, H, W) float32: each row's need over the water cells nearer it than any other vehicle
    it knows of (ties: its own)."""
    test = s.completion
    if test is None:
        raise ValueError("an option policy needs the mission's completion test (Situation.completion)")
    pad, (w, h) = s.spec.pad, s.shape
    t = s.belief_p[rows, pad : pad + h, pad : pad + w]
    n = need(t, test, test.prior_map) * s.water
    gy, gx = np.mgrid[0:h, 0:w]
    own = s.pos[rows]
    d_own = (gx[None] - own[:, 0, None, None]) ** 2 + (gy[None] - own[:, 1, None, None]) ** 2
    others = s.swarm_known[rows].copy()
    others[np.arange(rows.size), s.vehicle[rows]] = False
    share = np.ones_like(d_own, dtype=bool)
    for j in range(s.n_vehicles):
        o = s.swarm_pos[rows, j]
        d = (gx[None] - o[:, 0, None, None]) ** 2 + (gy[None] - o[:, 1, None, None]) ** 2
        share &= ~others[:, j, None, None] | (d_own <= d)
    return (n * share).astype(np.float32)


def option_gain(window: np.ndarray, pos: np.ndarray, goals: np.ndarray, r_s: int) -> np.ndarray:
    """(R, K) need in the windows ``window`` (R, H, W) (box sums) at every ``r_s`` cells along
    each option's line from ``pos`` (R, 2) to its goal (R, K, 2), the goal's own window last."""
    r, k = goals.shape[:2]
    h, w = window.shape[1:]
    length = np.abs(goals - pos[:, None, :]).max(-1)  # (R, K)
    gain = np.zeros((r, k), dtype=np.float64)
    rows = np.arange(r)[:, None]
    for i in range(1, int(length.max() // max(r_s, 1)) + 2):
        u = np.minimum(i * r_s / np.maximum(length, 1), 1.0)
        at = np.rint(pos[:, None, :] + u[..., None] * (goals - pos[:, None, :])).astype(np.int64)
        fresh = (i - 1) * r_s < length  # each point once, the goal (u = 1) last
        gain += np.where(
            fresh, window[rows, np.clip(at[..., 1], 0, h - 1), np.clip(at[..., 0], 0, w - 1)], 0.0
        )
    return gain


class GreedyOptionPolicy(OptionPolicy):
    """The option with the most need per step of its deadline (module docstring)."""

    name = "greedy"

    def __init__(self, floor: float = GREEDY_FLOOR) -> None:
        if floor < 0:
            raise ValueError(f"floor must be >= 0, got {floor}")
        super().__init__()
        self.floor = floor

    def choose(self, s: Situation, rows: np.ndarray, goals: np.ndarray, available: np.ndarray) -> np.ndarray:
        r_s, pos = s.spec.r_s, s.pos[rows]
        n = voronoi_need(s, rows)
        window = box_sum(n, max(1, r_s - 2))
        gain = option_gain(window, pos, goals, r_s)
        steps = OPTION_SLACK * np.abs(goals - pos[:, None, :]).max(-1) + OPTION_TURN
        offered = available.copy()
        offered[:, RULE_OPTION] = False
        rate = np.where(offered, gain / steps, -1.0)
        pick = np.argmax(rate, axis=1)
        budget = self.floor * s.completion.max_missed
        idle = gain[np.arange(rows.size), pick] < budget
        if idle.any():
            # nothing worth it nearby: towards the best window of the share over the whole area
            (w, h), sub = s.shape, np.flatnonzero(idle)
            gy, gx = np.mgrid[0:h, 0:w]
            d = np.sqrt((gx[None] - pos[sub, 0, None, None]) ** 2 + (gy[None] - pos[sub, 1, None, None]) ** 2)
            j, _, _ = best_window(window[sub], d, s.water[None] & (n[sub] >= 0), FINISH_REACH * r_s)
            target = np.stack([j % w, j // w], axis=-1)
            off = np.abs(goals[sub] - target[:, None, :]).max(-1).astype(np.float64)
            pick[sub] = np.argmin(np.where(offered[sub], off, np.inf), axis=1)
        return pick
