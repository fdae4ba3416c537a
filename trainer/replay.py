"""The replay buffer, and how the trainer's per-step rows become its transitions.

Every step a vehicle's policy chose is one transition (reward ``r``, the bootstrap discounted
by ``gamma``). A step the collision rule took over is dropped, as the policy did not choose it.
Each transition keeps the allowed headings of its state (``mask``) and of the next
(``next_mask``, for the Double-DQN target's masked argmax).
"""

from __future__ import annotations

import numpy as np
import torch

FIELDS = ("obs", "mask", "action", "reward", "next_obs", "next_mask", "done", "vehicle")


class ReplayBuffer:
    """A ring of transitions (obs, mask, action, reward, next_obs, next_mask, done, vehicle)."""

    def __init__(self, capacity: int, obs_dim: int) -> None:
        self.obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.mask = np.zeros((capacity, 8), dtype=bool)
        self.action = np.zeros(capacity, dtype=np.int64)
        self.reward = np.zeros(capacity, dtype=np.float32)
        self.next_mask = np.zeros((capacity, 8), dtype=bool)
        self.done = np.zeros(capacity, dtype=np.float32)
        self.vehicle = np.zeros(capacity, dtype=np.int64)
        self.capacity, self.size, self.pos = capacity, 0, 0

    def add(self, batch: dict[str, np.ndarray]) -> None:
        n = len(batch["action"])
        idx = (self.pos + np.arange(n)) % self.capacity
        for name in FIELDS:
            getattr(self, name)[idx] = batch[name]
        self.pos = (self.pos + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch: int, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        i = rng.integers(0, self.size, size=batch)
        return {k: torch.from_numpy(getattr(self, k)[i]) for k in FIELDS}


def transitions(
    obs: np.ndarray,
    mask: np.ndarray,
    taken: np.ndarray,
    chosen: np.ndarray,
    reward: np.ndarray,
    stepped: np.ndarray,
    next_obs: np.ndarray,
    next_mask: np.ndarray,
    terminal: np.ndarray,
    vehicle: np.ndarray,
) -> dict[str, np.ndarray]:
    """One step of R rows (all arrays over the rows) as :meth:`ReplayBuffer.add` takes it:
    ``obs``/``mask`` before it, ``taken`` headings, ``chosen`` = the policy's heading was taken
    (not the collision rule's), ``stepped`` = the row's episode ran this step, ``terminal`` = it
    ended here without bootstrapping. Only rows that stepped and chose make a transition."""
    keep = stepped & chosen
    return {
        "obs": obs[keep],
        "mask": mask[keep],
        "action": taken[keep],
        "reward": reward[keep].astype(np.float32),
        "next_obs": next_obs[keep],
        "next_mask": next_mask[keep],
        "done": terminal[keep].astype(np.float32),
        "vehicle": vehicle[keep],
    }
