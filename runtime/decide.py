"""One boat's decision: the heading of its next step from what it holds, and nothing else.

A pure function of explicit state (the mission, the vehicle's fused map, what it knows of the
others' poses, its policy and its Generator), so the agent's step loop only gathers that state:
the masks (turn limit, edges, known obstacles), the policy's input (``runtime.observe``, built
only when the policy asks for it), the policy's heading, and then the collision rule, which
every boat resolves jointly from the same poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from runtime.avoid import collision_rule, rule_applies
from runtime.grid import M, allowed_mask, nearest_allowed
from runtime.mapstate import VehicleMap
from runtime.mission import MissionConfig
from runtime.observe import observe, pad_map
from runtime.policies import Policy, Situation

NO_POSE = -(10**6)
"""The x and y a vehicle with no pose yet stands at in the policy's input: far outside any area,
so no rule takes it for a neighbour (its ``known`` entry is False as well)."""


@dataclass(frozen=True)
class SwarmView:
    """What one boat knows of every vehicle (itself included) at a step."""

    pos: np.ndarray
    """(N, 2) each vehicle's latest cell (``NO_POSE`` where none was heard)."""
    heading: np.ndarray
    """(N,) each vehicle's latest heading."""
    known: np.ndarray
    """(N,) its pose counts: fresh, its own, or a lost boat's last (a lost boat holds its cell)."""
    alive: np.ndarray
    """(N,) its liveliness token is held (its own always)."""
    goal: np.ndarray
    """(N, 2) each vehicle's option goal as its latest pose relayed it (``NO_POSE`` where none)."""
    goal_known: np.ndarray
    """(N,) a goal was heard and the vehicle's pose counts."""


def decide(
    mc: MissionConfig,
    policy: Policy,
    me: int,
    view: SwarmView,
    vmap: VehicleMap,
    inside_p: np.ndarray,
    step: int,
    rng: np.random.Generator,
) -> int:
    """Fused map -> observation -> policy -> collision rule: vehicle ``me``'s heading for step + 1."""
    pos, head = view.pos[me][None], view.heading[me][None]
    obstacles = vmap.obstacles if mc.safety_filter else None
    mask = allowed_mask(pos, head, mc.width, mc.height, mc.turn_limit, obstacles)
    pad = mc.obs.pad
    belief_p = pad_map(vmap.logodds[None], pad, 0.0)
    others = view.known & (np.arange(mc.n_vehicles) != me)

    def observation() -> np.ndarray:
        return observe(
            belief_p,
            inside_p,
            pad_map(vmap.obstacles, pad, True),
            pos,
            head,
            (view.pos - pos[0])[None],
            others[None],
            mc.obs,
            mc.sensor,
            shape=(mc.width, mc.height),
            progress=np.array([step / mc.k_max]),
        )

    s = Situation(
        pos=pos,
        heading=head,
        mask=mask,
        vehicle=np.array([me]),
        step=np.array([step]),
        swarm_pos=view.pos[None],
        swarm_known=view.known[None],
        belief_p=belief_p,
        inside_p=inside_p,
        shape=(mc.width, mc.height),
        spec=mc.obs,
        sensor=mc.sensor,
        rngs=[rng],
        observation=observation,
        swarm_alive=view.alive[None],
        completion=mc.completion,
        swarm_goal=view.goal[None],
        swarm_goal_known=view.goal_known[None],
    )
    a = nearest_allowed(policy.act(s), mask, head)
    rows = np.flatnonzero(view.known)  # the rule sees the vehicles whose poses count
    sub = view.pos[rows][None]
    if mc.avoidance and rule_applies(sub, mc.obs.r_d, mc.collision_rule)[0]:
        # every boat works out the same joint answer from the same poses: each neighbour's masks
        # from its pose and this boat's known obstacles; a lost boat holds its cell
        heads = view.heading[rows][None]
        masks = allowed_mask(sub, heads, mc.width, mc.height, mc.turn_limit, obstacles)
        wide = allowed_mask(sub, heads, mc.width, mc.height, M // 2, obstacles)
        held = ~view.alive[rows]
        masks[0, held], wide[0, held] = False, False
        req = np.where(rows == me, a[0], heads[0])[None]
        taken, _ = collision_rule(mc.collision_rule, sub, heads, masks, wide, req, mc.obs.r_d)
        a = taken[:, rows == me][0]
    return int(a[0])
