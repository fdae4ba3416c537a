"""The replay buffer, and how the trainer's per-step rows become its transitions.

With ``decision_steps`` off every step a vehicle's policy chose is one transition (reward ``r``,
discount ``gamma``). With it on (semi-MDP Q-learning, the options view) only the steps where
the policy had a choice (two or more allowed headings) start a transition; it runs over the
forced steps that follow until the vehicle's next choice or the episode's end, with the
discounted sum ``r_0 + gamma r_1 + ... + gamma^(k-1) r_(k-1)`` as its reward and ``gamma^k`` as
its discount. Where most steps are forced (a turn limit with one allowed heading), the value
of a choice then reaches it in one backup instead of through a chain of forced steps, each of
them a bootstrap on a noisy estimate.

With ``n_step`` n > 1 (every-step mode) each step the policy chose starts a transition that
runs over the next n steps (the n-step return ``r_0 + ... + gamma^(n-1) r_(n-1)``, discount
``gamma^n``), or fewer where the episode ends first: the value of a move reaches it in one
backup from n steps on instead of through n bootstraps.

A transition whose first step the collision rule took over is dropped, as the policy did not
choose it; a later forced step the rule took over stays inside the transition (the policy's
move led there). Each transition keeps the allowed headings of its first step (``mask``) and
whether a demonstrator chose its move (``demo``), for the large-margin loss on demonstrated
moves (``TrainConfig.demo_margin``).
"""

from __future__ import annotations

import numpy as np
import torch

FIELDS = ("obs", "mask", "action", "reward", "next_obs", "next_mask", "done", "discount", "vehicle", "demo")


class ReplayBuffer:
    """A ring of transitions (obs, mask, action, reward, next_obs, next_mask, done, discount,
    vehicle, demo)."""

    def __init__(self, capacity: int, obs_dim: int) -> None:
        self.obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.mask = np.zeros((capacity, 8), dtype=bool)
        self.demo = np.zeros(capacity, dtype=np.float32)
        self.action = np.zeros(capacity, dtype=np.int64)
        self.reward = np.zeros(capacity, dtype=np.float32)
        self.next_mask = np.zeros((capacity, 8), dtype=bool)
        self.done = np.zeros(capacity, dtype=np.float32)
        self.discount = np.zeros(capacity, dtype=np.float32)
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


def check_n_step(n_step: int, decision_steps: bool) -> None:
    """n-step returns run over every step: n >= 1, and 1 where transitions run choice to choice."""
    if n_step < 1 or (decision_steps and n_step > 1):
        raise ValueError(f"n_step must be >= 1, and 1 with decision_steps; got {n_step}")


class Transitions:
    """Open transitions of R rows (one per vehicle of a batched core), closed into buffer rows.

    Each row holds up to ``n_step`` open transitions, one started at each of its last
    ``n_step`` steps (a ring of slots): each adds the discounted rewards of the steps that
    follow it and closes after ``n_step`` of them, at the episode's end, or (``decision_steps``,
    one slot) at the vehicle's next choice."""

    def __init__(self, rows: int, obs_dim: int, gamma: float, decision_steps: bool, n_step: int = 1) -> None:
        check_n_step(n_step, decision_steps)
        self.gamma, self.decision_steps, self.n = gamma, decision_steps, n_step
        self.limit = np.iinfo(np.int64).max if decision_steps else n_step  # steps a slot runs at most
        self.obs = np.zeros((rows, n_step, obs_dim), dtype=np.float32)
        self.mask = np.zeros((rows, n_step, 8), dtype=bool)
        self.demo = np.zeros((rows, n_step), dtype=bool)
        self.action = np.zeros((rows, n_step), dtype=np.int64)
        self.reward = np.zeros((rows, n_step), dtype=np.float64)
        self.discount = np.ones((rows, n_step), dtype=np.float64)
        self.age = np.zeros((rows, n_step), dtype=np.int64)
        self.open = np.zeros((rows, n_step), dtype=bool)
        self.slot = np.zeros(rows, dtype=np.int64)  # where each row's next transition starts

    def _choice(self, mask: np.ndarray) -> np.ndarray:
        return mask.sum(1) >= 2 if self.decision_steps else np.ones(len(mask), dtype=bool)

    def step(
        self,
        obs: np.ndarray,
        mask: np.ndarray,
        taken: np.ndarray,
        chosen: np.ndarray,
        reward: np.ndarray,
        stepped: np.ndarray,
        next_obs: np.ndarray,
        next_mask: np.ndarray,
        ended: np.ndarray,
        terminal: np.ndarray,
        vehicle: np.ndarray,
        demo: np.ndarray | None = None,
    ) -> dict[str, np.ndarray]:
        """One step of every row (all arrays over the R rows): ``obs``/``mask`` before it,
        ``taken`` headings, ``chosen`` = the policy's heading was taken (not the collision
        rule's), ``stepped`` = the row's episode ran this step, ``ended``/``terminal`` = it
        ended here / without bootstrapping, ``demo`` = a demonstrator chose the move (default:
        none did). Returns the transitions that closed, as
        :meth:`ReplayBuffer.add` takes them."""
        rows = np.flatnonzero(stepped & self._choice(mask))
        k = self.slot[rows]
        self.open[rows, k] = chosen[rows]
        self.obs[rows, k], self.mask[rows, k], self.action[rows, k] = obs[rows], mask[rows], taken[rows]
        self.demo[rows, k] = False if demo is None else demo[rows]
        self.reward[rows, k], self.discount[rows, k], self.age[rows, k] = 0.0, 1.0, 0
        self.slot[rows] = (k + 1) % self.n
        run = self.open & stepped[:, None]
        self.reward[run] += self.discount[run] * np.broadcast_to(reward[:, None], run.shape)[run]
        self.discount[run] *= self.gamma
        self.age[run] += 1
        until = (ended | (self.decision_steps & self._choice(next_mask)))[:, None]
        close = run & (until | (self.age >= self.limit))
        self.open[close] = False
        r = np.nonzero(close)[0]
        return {
            "obs": self.obs[close],
            "mask": self.mask[close],
            "action": self.action[close],
            "reward": self.reward[close].astype(np.float32),
            "next_obs": next_obs[r],
            "next_mask": next_mask[r],
            "done": terminal[r].astype(np.float32),
            "discount": self.discount[close].astype(np.float32),
            "vehicle": vehicle[r],
            "demo": self.demo[close].astype(np.float32),
        }
