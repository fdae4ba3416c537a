"""The policy interface and its registry."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass
class Situation:
    """What a policy may know about V vehicles at one decision (arrays over V)."""

    pos: np.ndarray
    """(V, 2) cells."""
    heading: np.ndarray
    """(V,) current headings."""
    mask: np.ndarray
    """(V, 8) allowed headings."""
    vehicle: np.ndarray
    """(V,) each vehicle's index in its swarm."""
    n_vehicles: int
    """Swarm size N."""
    shape: tuple[int, int]
    """(W, H) of the area."""
    rngs: Sequence[np.random.Generator]
    """One Generator per vehicle row (rows of one episode may share one)."""
    observation: Callable[[], np.ndarray] | None = None
    """Builds the (V, obs_size) policy inputs on demand (learned policies need them)."""
    extra: dict = field(default_factory=dict)
    """Anything else a policy needs (beliefs, neighbours), by name."""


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


POLICIES: dict[str, Callable[..., Policy]] = {"random": RandomPolicy}


def make_policy(name: str, **kwargs: object) -> Policy:
    """The policy called ``name``; a clear error for an unknown one."""
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; choose one of {', '.join(POLICIES)}")
    return POLICIES[name](**kwargs)
