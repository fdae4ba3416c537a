"""The PettingZoo face of the batched core: one episode, agents ``usv_0``, ``usv_1``, ...

Each observation is a dict ``{"observation": float32 (obs_size,), "action_mask": int8 (8,)}``
(the layout of ``runtime.observe``); actions are headings 0..7. An action the mask forbids is
replaced by the nearest allowed heading, and the collision rule may override the policy:
``infos[agent]["taken"]`` and ``["overridden"]`` say what happened. When the episode ends all
agents end together: terminated on success, collision or field completion, truncated at
``k_max``.
"""

from __future__ import annotations

import functools
from typing import Any, ClassVar

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv

from sim_bridge.batch import BatchCore
from sim_bridge.scenarios import DEFAULT_SCENARIO, MissionConfig, episode_seed, scenario


class USVSearchEnv(ParallelEnv):
    """Multi-USV cooperative target search (SPEC §1) as a PettingZoo ParallelEnv."""

    metadata: ClassVar[dict] = {"name": "usv_search_v0", "render_modes": ["rgb_array"]}

    def __init__(self, cfg: MissionConfig, render_mode: str | None = None) -> None:
        self.cfg = cfg
        self.render_mode = render_mode
        self.possible_agents = [f"usv_{i}" for i in range(cfg.n_vehicles)]
        self.agents: list[str] = []
        self.core = BatchCore(cfg, 1)
        self._seeder = np.random.default_rng()
        self._obs_space = gymnasium.spaces.Dict(
            {
                "observation": gymnasium.spaces.Box(-1.0, 1.0, (cfg.obs.size,), dtype=np.float32),
                "action_mask": gymnasium.spaces.Box(0, 1, (8,), dtype=np.int8),
            }
        )
        self._act_space = gymnasium.spaces.Discrete(8)

    @functools.cache  # noqa: B019 -- the spaces must be the same objects
    def observation_space(self, agent: str) -> gymnasium.spaces.Space:
        return self._obs_space

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> gymnasium.spaces.Space:
        return self._act_space

    def _observations(self) -> dict[str, dict[str, np.ndarray]]:
        obs = np.clip(self.core.observe()[0], -1.0, 1.0)
        mask = self.core.mask[0].astype(np.int8)
        return {a: {"observation": obs[i], "action_mask": mask[i]} for i, a in enumerate(self.agents)}

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, dict]]:
        if seed is not None:
            self._seeder = np.random.default_rng(seed)
            seq: np.random.SeedSequence = np.random.SeedSequence(seed)
        else:
            seq = np.random.SeedSequence(int(self._seeder.integers(2**63)))
        if options and "episode" in options:  # the scenario's own episode e (SPEC §2 seeding)
            seq = episode_seed(self.cfg.name, int(options["episode"]))
        self.core.reset([seq])
        self.agents = self.possible_agents[:]
        return self._observations(), {a: {} for a in self.agents}

    def step(self, actions: dict[str, int]) -> tuple[dict, dict, dict, dict, dict]:
        act = np.array([[int(actions.get(a, 0)) for a in self.possible_agents]], dtype=np.int64)
        out = self.core.step(act)
        obs = self._observations()
        rewards = {a: float(out.reward[0, i]) for i, a in enumerate(self.agents)}
        ended = bool(out.ended[0])
        core = self.core
        by_rule = (
            core.collided[0]
            or (core.found_step[0] if self.cfg.protocol == "paper" else core.complete_step[0]) >= 0
        )
        trunc = ended and not by_rule
        terminations = dict.fromkeys(self.agents, ended and not trunc)
        truncations = dict.fromkeys(self.agents, trunc)
        infos = {
            a: {"taken": int(out.taken[0, i]), "overridden": bool(out.overridden[0, i])}
            for i, a in enumerate(self.agents)
        }
        if ended:
            outcome = {k: v[0].item() for k, v in self.core.outcomes().items()}
            for a in self.agents:
                infos[a]["outcome"] = outcome
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        from sim_bridge.render import episode_figure, figure_to_rgb

        return figure_to_rgb(episode_figure(self.core, 0))

    def close(self) -> None:
        pass


def parallel_env(
    scenario_name: str = DEFAULT_SCENARIO, render_mode: str | None = None, **overrides: Any
) -> USVSearchEnv:
    """Make the env for a named scenario, with MissionConfig field overrides."""
    return USVSearchEnv(scenario(scenario_name, **overrides), render_mode=render_mode)
