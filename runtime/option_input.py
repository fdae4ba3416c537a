"""The input of a learned choice among options: what a boat has when its option ends.

One row per deciding vehicle, built only from what that boat holds (its own fused map, the
poses it heard, the mission's clock), so the simulator, the trainer and the agent build the
same numbers:

* the policy observation of ``runtime.observe`` with the multi-scale view
  (``ObsSpec.multiscale``): the paper's windows, the pyramid of uncertainty and suspects,
  the neighbours within ``R_c``, ``k / k_max``;
* per option (``runtime.options``, ``K`` of each): its gain (the greedy rule's, the need along
  its line in the vehicle's Voronoi share) as ``log1p(gain / max_missed) / GAIN_SCALE``, its
  length in steps over the longest option's, and whether it is offered;
* per option, the share of the cells in the windows along its line (those of its gain) that
  another boat's sensing disc has covered, from the poses this boat heard
  (``runtime.policies.options.OthersLooks``): where the others have been, which the boat's
  own map shows only for the scans fusion brought it (within ``R_c``);
* the completion test on the boat's own map: ``log10`` of its two sums over their budgets,
  clipped to ``+-RISK_CLIP`` and scaled to ``+-1`` (what is still needed, as this boat sees it);
* every other vehicle it knows of, nearest first, ``OTHERS`` of them: its offset over the
  area's longer side and 1, then its option's goal as an offset on the same scale and 1 where
  one was heard (zeros where there are fewer vehicles or no goal): the rules use every pose,
  whatever the range, and so does this input. A boat hears another's goal in that boat's poses
  (the world or its bridge relays the option its last command named, docs/protocol.md), so at
  a decision of step ``k`` it holds the goals chosen up to step ``k - 1``; the simulator
  builds the same from the policy's own state (``runtime.policies.options.with_goals``).
"""

from __future__ import annotations

import numpy as np

from runtime.completion import sums
from runtime.options import OPTION_RANGES, OPTION_SLACK, OPTION_TURN, OPTIONS, RULE_OPTION
from runtime.policies.base import Situation
from runtime.policies.finish import box_sum

GAIN_SCALE = 5.0
"""``log1p(gain / max_missed)`` over this is about 1 for a window of fresh water."""
RISK_CLIP = 3.0
"""Orders of magnitude of the two sums over their budgets the input tells apart."""
OTHERS = 4
"""Other vehicles in the input (the paper's scenarios have at most five boats)."""
OTHER_FIELDS = 6
"""Numbers per other vehicle: its offset and 1, its goal's offset and 1 (module docstring)."""


def input_parts(obs_size: int) -> dict[str, slice]:
    """Where each part of a row of :func:`option_input` lies, in order (module docstring)."""
    sizes = {
        "obs": obs_size,
        "gain": OPTIONS,
        "length": OPTIONS,
        "available": OPTIONS,
        "cover": OPTIONS,
        "risks": 2,
        "others": OTHER_FIELDS * OTHERS,
    }
    ends = np.cumsum(list(sizes.values()))
    return {k: slice(int(e - n), int(e)) for (k, n), e in zip(sizes.items(), ends, strict=True)}


def option_input_size(obs_size: int) -> int:
    """Length of a row of :func:`option_input` for a policy observation of ``obs_size``."""
    return input_parts(obs_size)["others"].stop


def option_contract(obs_size: int) -> dict[str, object]:
    """What a network over options was trained against: the option set and this input's layout.
    An exported model carries it (``option_contract`` in its metadata) and a runtime whose
    contract differs refuses the model: the same numbers would mean other options or inputs."""
    return {
        "options": OPTIONS,
        "rule_option": RULE_OPTION,
        "option_ranges": list(OPTION_RANGES),
        "option_slack": OPTION_SLACK,
        "option_turn": OPTION_TURN,
        "gain_scale": GAIN_SCALE,
        "risk_clip": RISK_CLIP,
        "others": OTHERS,
        "other_fields": OTHER_FIELDS,
        "others_looked": True,
        "input_size": option_input_size(obs_size),
    }


def others_cover(s: Situation, rows: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """(R, K) the share of the cells in each option's gain windows that another boat has looked
    at (``s.others_looked``)."""
    from runtime.policies.options import option_gain

    if s.others_looked is None:
        raise ValueError(
            "the option input needs where the others looked (runtime.policies.options.OthersLooks)"
        )
    half, pos = max(1, s.spec.r_s - 2), s.pos[rows]
    seen = box_sum((s.others_looked[rows] > 0).astype(np.float64) * s.water, half)
    cells = box_sum(np.broadcast_to(s.water, seen.shape).astype(np.float64), half)
    return option_gain(seen, pos, goals, s.spec.r_s) / np.maximum(
        option_gain(cells, pos, goals, s.spec.r_s), 1.0
    )


def own_risks(s: Situation, rows: np.ndarray) -> np.ndarray:
    """(R, 2) the completion test's two sums on each row's own map, as input (module docstring)."""
    test, pad, (w, h) = s.completion, s.spec.pad, s.shape
    out = np.zeros((rows.size, 2), dtype=np.float32)
    water = s.water
    for i, r in enumerate(rows):
        t = s.belief_p[r, pad : pad + h, pad : pad + w][water]
        prior = None if test.prior_map is None else test.prior_map[water]
        f, m = sums(t, test, prior)
        ratio = np.array([f / test.false_budget, m / test.missed_budget])
        out[i] = np.clip(np.log10(np.maximum(ratio, 1e-12)), -RISK_CLIP, RISK_CLIP) / RISK_CLIP
    return out


def others_input(s: Situation, rows: np.ndarray) -> np.ndarray:
    """(R, OTHER_FIELDS OTHERS) every other known vehicle's offset over the area's longer side,
    nearest first, and its goal's (``s`` needs the goals: ``runtime.policies.options.with_goals``)."""
    if s.swarm_goal is None or s.swarm_goal_known is None:
        raise ValueError("the option input needs the vehicles' goals (runtime.policies.options.with_goals)")
    out = np.zeros((rows.size, OTHERS, OTHER_FIELDS), dtype=np.float32)
    scale = float(max(s.shape))
    for i, r in enumerate(rows):
        known = s.swarm_known[r].copy()
        known[s.vehicle[r]] = False
        j = np.flatnonzero(known)
        rel = (s.swarm_pos[r, j] - s.pos[r]).astype(np.float64)
        j = j[np.argsort(np.hypot(rel[:, 0], rel[:, 1]), kind="stable")[:OTHERS]]
        heard = s.swarm_goal_known[r, j]
        out[i, : j.size, :2] = (s.swarm_pos[r, j] - s.pos[r]) / scale
        out[i, : j.size, 2] = 1.0
        out[i, : j.size, 3:5] = np.where(heard[:, None], (s.swarm_goal[r, j] - s.pos[r]) / scale, 0.0)
        out[i, : j.size, 5] = heard
    return out.reshape(rows.size, -1)


def option_input(
    s: Situation, rows: np.ndarray, obs: np.ndarray, goals: np.ndarray, available: np.ndarray
) -> np.ndarray:
    """(R, option_input_size) float32 input rows for ``rows`` (R,) with policy observations
    ``obs`` (R, obs_size), option ``goals`` (R, K, 2) and ``available`` (R, K)."""
    from runtime.policies.options import option_gain, voronoi_need

    r_s = s.spec.r_s
    window = box_sum(voronoi_need(s, rows), max(1, r_s - 2))
    gain = option_gain(window, s.pos[rows], goals, r_s)
    length = np.abs(goals - s.pos[rows][:, None, :]).max(-1) / (max(OPTION_RANGES) * r_s)
    parts = [
        obs.astype(np.float32),
        (np.log1p(gain / s.completion.max_missed) / GAIN_SCALE).astype(np.float32),
        length.astype(np.float32),
        available.astype(np.float32),
        others_cover(s, rows, goals).astype(np.float32),
        own_risks(s, rows),
        others_input(s, rows),
    ]
    return np.ascontiguousarray(np.concatenate(parts, axis=1), dtype=np.float32)
