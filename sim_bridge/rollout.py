"""Run a policy over seeded episodes of a scenario on the batched core."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from runtime.mission import MissionConfig, episode_seed
from runtime.policies.base import Policy
from sim_bridge.batch import BatchCore


def run_batch(
    core: BatchCore, policy: Policy, episodes: list[int], on_step: Callable[[int], None] | None = None
) -> dict[str, np.ndarray]:
    """Play episodes ``episodes`` of ``core.cfg`` (at most ``core.B``) to their end; return their
    outcomes (docs/model.md, "Protocols") plus ``eta_curve`` (episodes, k_max + 1), the swarm's
    mean uncertainty, and under the field protocol's station rule ``risk_curve`` (episodes,
    k_max + 1, 2), the station map's P(a declared cell is empty) and P(an undeclared target remains)."""
    k = len(episodes)
    if k > core.B:
        raise ValueError(f"{k} episodes do not fit a batch of {core.B}")
    cfg = core.cfg
    core.reset([episode_seed(cfg.name, e) for e in episodes], index=range(k))
    core.done[k:] = True
    while not core.done.all():
        actions = policy.act(core.situation()).reshape(core.B, core.N)
        out = core.step(actions)
        if on_step is not None:
            on_step(int(out.stepped.sum()))
    res = {key: val[:k] for key, val in core.outcomes().items()}
    # After an episode ends its curve stays at its last value.
    curve = core.eta_hist[:k].copy()
    steps = core.steps[:k]
    idx = np.minimum(np.arange(cfg.k_max + 1)[None, :], steps[:, None])
    res["eta_curve"] = np.take_along_axis(curve, idx, axis=1)
    if core.station is not None and cfg.protocol == "field":  # the completion test's two probabilities
        res["risk_curve"] = np.take_along_axis(core.risk_hist[:k], idx[..., None], axis=1)
    res["episode"] = np.asarray(episodes)
    res["targets"] = core.targets[:k].copy()
    return res


def run_episodes(
    cfg: MissionConfig,
    policy: Policy,
    episodes: list[int],
    batch: int = 64,
    on_step: Callable[[int], None] | None = None,
) -> dict[str, np.ndarray]:
    """Outcomes of ``episodes`` of ``cfg`` under ``policy``, in batches of ``batch``."""
    core = BatchCore(cfg, min(batch, len(episodes)))
    parts = [
        run_batch(core, policy, episodes[i : i + core.B], on_step) for i in range(0, len(episodes), core.B)
    ]
    return {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
