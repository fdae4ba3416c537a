"""The policy interface: what a policy sees (:class:`Situation`) and what it returns.

Every policy module imports this one and nothing imports the policies from here; the registry
that names them is :mod:`runtime.policies.registry`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from runtime.belief import SensorModel
from runtime.completion import Completion
from runtime.observe import ObsSpec, centre_index


@dataclass
class Situation:
    """What a policy may know about V vehicles at one decision (arrays over V rows)."""

    pos: np.ndarray
    """(V, 2) cells."""
    heading: np.ndarray
    """(V,) current headings."""
    mask: np.ndarray
    """(V, 8) allowed headings."""
    vehicle: np.ndarray
    """(V,) each vehicle's index in its swarm."""
    step: np.ndarray
    """(V,) steps taken so far in the vehicle's episode (0 = a new mission: re-plan)."""
    swarm_pos: np.ndarray
    """(V, N, 2) the latest known cell of every vehicle of the swarm (own row included)."""
    swarm_known: np.ndarray
    """(V, N) which of those are known (heard recently); the own entry is always True."""
    belief_p: np.ndarray
    """(V, Hp, Wp) each vehicle's belief T, padded by ``spec.pad`` cells."""
    inside_p: np.ndarray
    """(Hp, Wp) True on cells of the area."""
    shape: tuple[int, int]
    """(W, H) of the area."""
    spec: ObsSpec
    """Radii and observation layout."""
    sensor: SensorModel
    """Sensor model (thresholds, beta_eta)."""
    rngs: Sequence[np.random.Generator]
    """One Generator per row (the rows of one simulated episode share its policy stream)."""
    observation: Callable[[], np.ndarray] | None = None
    """Builds the (V, obs_size) policy inputs on demand (learned policies need them)."""
    swarm_alive: np.ndarray | None = None
    """(V, N) which vehicles' agents hold their liveliness token, as each row last heard (the
    own entry always True); ``None``, as in the simulator, where no agent is ever lost."""
    completion: Completion | None = None
    """The mission's completion test (the field protocol's prior and thresholds): what a rule
    that finishes the mission goes back for."""
    swarm_goal: np.ndarray | None = None
    """(V, N, 2) each vehicle's option goal as its poses last relayed it (an agent's; ``None``
    in the simulator, whose option policies hold every vehicle's:
    ``runtime.policies.options.with_goals``)."""
    swarm_goal_known: np.ndarray | None = None
    """(V, N) which of those goals were heard (the vehicle flies an option, its pose counts)."""
    others_looked: np.ndarray | None = None
    """(V, H, W) per row, the steps each cell lay in another boat's sensing disc, from the poses
    it heard (``runtime.policies.options.OthersLooks``; an option policy fills it in)."""

    def policy_input(self) -> np.ndarray:
        """The (V, spec.size) float32 network input, contiguous: what a learned policy sees."""
        if self.observation is None:
            raise ValueError("a learned policy needs observations")
        return np.ascontiguousarray(self.observation(), dtype=np.float32)

    @property
    def water(self) -> np.ndarray:
        """(H, W) bool: the area's cells (all True but on a chart area)."""
        p = self.spec.pad
        return self.inside_p[p : p + self.shape[1], p : p + self.shape[0]]

    @property
    def n_vehicles(self) -> int:
        return self.swarm_pos.shape[1]

    def belief_around(self, dy: np.ndarray, dx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(V, K) each row's belief T at its own cell moved by the offsets ``(dy, dx)`` (K,), at
        most ``spec.pad`` cells, and whether those cells lie in the area."""
        wp = self.belief_p.shape[-1]
        idx = centre_index(self.pos, self.spec.pad, wp)[:, None] + (dy * wp + dx)[None]
        rows = np.arange(len(self.pos))[:, None]
        return self.belief_p.reshape(len(self.pos), -1)[rows, idx], self.inside_p.ravel()[idx]


class Policy(Protocol):
    name: str

    def act(self, s: Situation) -> np.ndarray:
        """(V,) headings; the caller enforces the mask and the collision rule."""
        ...


class RandomPolicy:
    """Uniform over the allowed headings."""

    name = "random"

    def act(self, s: Situation) -> np.ndarray:
        u = np.stack([rng.random(8) for rng in s.rngs])
        return np.argmax(np.where(s.mask, u, -1.0), axis=-1)


BASELINES = ("random", "coverage", "lawnmower")
POLICY_NAMES = (
    "random",
    "coverage",
    "lawnmower",
    "lookagain",
    "revisit",
    "finish",
    "probsweep",
    "greedy",
    "ddqn",
)
"""The names ``make_policy`` knows, here so that the CLI's help needs no policy module; the
registry checks at import that its table has exactly these names."""
