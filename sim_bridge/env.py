"""The PettingZoo face of the batched core: one episode, agents ``usv_0``, ``usv_1``, ...

Each observation is a dict ``{"observation": float32 (obs_size,), "action_mask": int8 (8,)}``
(the layout of ``runtime.observe``); actions are headings 0..7. An action the mask forbids is
replaced by the nearest allowed heading, and the collision rule may override the policy:
``infos[agent]["taken"]`` and ``["overridden"]`` say what happened. When the episode ends all
agents end together: terminated on success, collision or field completion, truncated at
``k_max``.

A step costs one batched-core step of one episode, its observations made in the same compiled
call where numba is installed (``sim_bridge.compiled``): observations, masks, rewards and infos
of all agents come from the core's arrays at once, and each agent's entries are rows of them. Training
that wants many episodes per call uses :mod:`sim_bridge.vector` (the same core, B episodes).
"""

from __future__ import annotations

import functools
from typing import Any, ClassVar

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv

from runtime.mission import DEFAULT_SCENARIO, MissionConfig, episode_seed, scenario
from sim_bridge.batch import BatchCore


def agent_spaces(cfg: MissionConfig) -> tuple[gymnasium.spaces.Dict, gymnasium.spaces.Discrete]:
    """One vehicle's observation and action spaces (the ParallelEnv's and each row's here)."""
    obs = gymnasium.spaces.Dict(
        {
            "observation": gymnasium.spaces.Box(-1.0, 1.0, (cfg.obs.size,), dtype=np.float32),
            "action_mask": gymnasium.spaces.Box(0, 1, (8,), dtype=np.int8),
        }
    )
    return obs, gymnasium.spaces.Discrete(8)


def agent_observations(core: BatchCore, index: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Observations (K, N, obs_size) float32 and masks (K, N, 8) int8 of the core's episodes
    (``index``, or all): every part but the c-map already lies in [-1, 1] and the c-map is
    >= 0, so clipping from above is the observation space's clip."""
    obs = core.observations(index, clip=True)
    mask = core.mask if index is None else core.mask[index]
    return obs, mask.astype(np.int8)


def ended_by_rule(core: BatchCore) -> np.ndarray:
    """(B,) an ended episode terminated (collision, success or field completion) rather than
    being truncated at ``k_max``."""
    rule = core.found_step if core.cfg.protocol == "paper" else core.complete_step
    return core.collided | (rule >= 0)


class USVSearchEnv(ParallelEnv):
    """Multi-USV cooperative target search (docs/model.md) as a PettingZoo ParallelEnv."""

    metadata: ClassVar[dict] = {"name": "usv_search_v0", "render_modes": ["rgb_array"]}

    def __init__(self, cfg: MissionConfig, render_mode: str | None = None) -> None:
        self.cfg = cfg
        self.render_mode = render_mode
        self.N = cfg.n_vehicles
        self.possible_agents = [f"usv_{i}" for i in range(cfg.n_vehicles)]
        self.agents: list[str] = []
        self.core = BatchCore(cfg, 1)
        self._out = self.core.new_out()  # reused: each step's values are read out before the next
        self._seeder = np.random.default_rng()
        self._obs_space, self._act_space = agent_spaces(cfg)

    @functools.cache  # noqa: B019 -- the spaces must be the same objects
    def observation_space(self, agent: str) -> gymnasium.spaces.Space:
        return self._obs_space

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> gymnasium.spaces.Space:
        return self._act_space

    def _observations(self, obs: np.ndarray | None = None) -> dict[str, dict[str, np.ndarray]]:
        # each agent's entries are rows (views) of one fresh array per step
        if obs is None:
            obs, mask = agent_observations(self.core)
        else:
            mask = self.core.mask.astype(np.int8)
        return {
            a: {"observation": o, "action_mask": m}
            for a, o, m in zip(self.agents, obs[0], mask[0], strict=True)
        }

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, dict]]:
        if seed is not None:
            self._seeder = np.random.default_rng(seed)
            seq: np.random.SeedSequence = np.random.SeedSequence(seed)
        else:
            seq = np.random.SeedSequence(int(self._seeder.integers(2**63)))
        if options and "episode" in options:  # the scenario's own episode e (docs/model.md: episode seeding)
            seq = episode_seed(self.cfg.name, int(options["episode"]))
        self.core.reset([seq])
        self.agents = self.possible_agents[:]
        return self._observations(), {a: {} for a in self.agents}

    def step(self, actions: dict[str, int]) -> tuple[dict, dict, dict, dict, dict]:
        get = actions.get
        core = self.core
        out = core.step(
            np.array([[get(a, 0) for a in self.possible_agents]], dtype=np.int64), True, self._out
        )
        agents = self.agents
        obs = self._observations(out.observations)
        rewards = dict(zip(agents, out.reward[0].tolist(), strict=True))
        ended = bool(out.ended[0])
        infos = {
            a: {"taken": t, "overridden": o}
            for a, t, o in zip(agents, out.taken[0].tolist(), out.overridden[0].tolist(), strict=True)
        }
        if not ended:
            return obs, rewards, dict.fromkeys(agents, False), dict.fromkeys(agents, False), infos
        by_rule = bool(ended_by_rule(core)[0])  # else truncated at k_max
        outcome = {k: v[0].item() for k, v in core.outcomes().items()}
        for info in infos.values():
            info["outcome"] = outcome
        self.agents = []
        return obs, rewards, dict.fromkeys(agents, by_rule), dict.fromkeys(agents, not by_rule), infos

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
