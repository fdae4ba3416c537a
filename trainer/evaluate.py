"""Evaluation: the protocols' metrics (docs/model.md, "Protocols") over seeded episodes, on both cores.

Every policy meets the same episodes: episode ``e`` of a scenario is seeded from its name and
``e``. Search times of episodes that never succeed count as ``k_max`` (paper protocol: the step
every target was first declared; field protocol: the step the swarm declared completion).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from runtime.mission import MissionConfig
from runtime.policies import make_policy
from sim_bridge.bound import full_sweep, sweep_bound
from sim_bridge.rollout import run_episodes

SUMMARY_KEYS = (
    "scenario",
    "policy",
    "fusion",
    "protocol",
    "episodes",
    "search_time_mean",
    "search_time_median",
    "search_time_p90",
    "accuracy",
    "failures",
    "exact_rate",
    "collision_rate",
    "sweep_bound_mean",
    "time_over_bound_mean",
    "full_sweep",
)
EPISODE_KEYS = (
    "episode",
    "search_time",
    "success",
    "exact",
    "collided",
    "steps",
    "field_time",
    "field_success",
)
"""The per-episode outcomes an evaluation's JSON lists, one row per episode."""


def _chunk(args: tuple[MissionConfig, str, dict, list[int], int]) -> dict[str, np.ndarray]:
    cfg, policy, kwargs, episodes, batch = args
    res = run_episodes(cfg, make_policy(policy, **kwargs), episodes, batch=batch)
    res["bound"] = np.array(
        [
            sweep_bound(res_t, cfg.width, cfg.height, cfg.n_vehicles, cfg.obs.r_s)
            for res_t in res.pop("targets")
        ]
    )
    return res


def run(
    cfg: MissionConfig,
    policy: str,
    episodes: Sequence[int],
    workers: int = 1,
    batch: int = 64,
    progress: bool = True,
    policy_kwargs: dict | None = None,
) -> dict[str, np.ndarray]:
    """Per-episode outcomes of ``policy`` on ``episodes`` of ``cfg``, in episode order."""
    from tqdm import tqdm

    kwargs = policy_kwargs or {}
    make_policy(policy, **kwargs)  # a bad name or model fails here, before any process starts
    episodes = list(episodes)
    size = max(1, min(batch, math.ceil(len(episodes) / max(1, workers * 4))))
    chunks = [(cfg, policy, kwargs, episodes[i : i + size], batch) for i in range(0, len(episodes), size)]
    bar = tqdm(
        total=len(episodes),
        desc=f"{cfg.name} {policy} {cfg.fusion}",
        unit="ep",
        disable=not progress,
        leave=False,
    )
    parts = []
    if workers <= 1:
        for c in chunks:
            parts.append(_chunk(c))
            bar.update(len(c[2]))
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            for part in pool.map(_chunk, chunks):
                parts.append(part)
                bar.update(len(part["episode"]))
    bar.close()
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def summarize(res: dict[str, np.ndarray], cfg: MissionConfig, policy: str) -> dict[str, Any]:
    """The summary metrics of per-episode outcomes ``res`` under ``cfg.protocol``."""
    if cfg.protocol == "paper":
        time, success = res["search_time"], res["success"]
    else:
        time, success = res["field_time"], res["field_success"]
    time = np.asarray(time, dtype=np.float64)
    bound = np.asarray(res["bound"], dtype=np.float64)
    return {
        "scenario": cfg.name,
        "policy": policy,
        "fusion": cfg.fusion,
        "protocol": cfg.protocol,
        "episodes": len(time),
        "search_time_mean": float(time.mean()),
        "search_time_median": float(np.median(time)),
        "search_time_p90": float(np.percentile(time, 90)),
        "accuracy": float(np.mean(success)),
        "failures": int(len(time) - np.count_nonzero(success)),
        "exact_rate": float(np.mean(res["exact"] if cfg.protocol == "paper" else res["field_success"])),
        "collision_rate": float(np.mean(res["collided"])),
        "sweep_bound_mean": float(bound.mean()),
        "time_over_bound_mean": float(np.mean(time / np.maximum(bound, 1))),
        "full_sweep": full_sweep(cfg.width, cfg.height, cfg.n_vehicles, cfg.obs.r_s),
        **(
            {"max_false": cfg.max_false, "max_missed": cfg.max_missed, "k_max": cfg.k_max}
            if cfg.protocol == "field"
            else {}
        ),
    }


def episode_rows(res: dict[str, np.ndarray], cfg: MissionConfig) -> list[dict[str, Any]]:
    """One row per episode of ``res``: its index and outcomes (``EPISODE_KEYS``) and, under the
    field protocol, the success that protocol counts."""
    keys = [k for k in EPISODE_KEYS if k in res]
    return [{k: res[k][i].item() for k in keys} for i in range(len(res["episode"]))]


def format_summary(s: dict[str, Any]) -> str:
    model = f" (model {s['model']})" if s.get("model") else ""
    return (
        f"{s['scenario']} / {s['policy']}{model} / {s['fusion']} / {s['protocol']}: {s['episodes']} episodes"
        f" ({s.get('first_episode', 0)}..{s.get('first_episode', 0) + s['episodes'] - 1})\n"
        f"  {'search time' if s['protocol'] == 'paper' else 'completion time'}  mean {s['search_time_mean']:.1f}  median {s['search_time_median']:.0f}  "
        f"p90 {s['search_time_p90']:.0f}\n"
        + (
            f"  accuracy {100 * s['accuracy']:.1f}% ({s['failures']} failed: targets not found, or a collision)  "
            f"exact {100 * s['exact_rate']:.1f}% (every target declared at the end)  "
            if s["protocol"] == "paper"
            else f"  success {100 * s['accuracy']:.1f}% ({s['failures']} failed: not done, not exactly the targets "
            "declared, or a collision)  "
        )
        + f"collisions {100 * s['collision_rate']:.1f}%\n"
        f"  sweep bound mean {s['sweep_bound_mean']:.1f}  search time / bound {s['time_over_bound_mean']:.2f}  "
        f"full sweep {s['full_sweep']}"
        + (
            f"\n  field completion at <= {100 * s['max_false']:g} % false declaration, "
            f"<= {100 * s['max_missed']:g} % missed target; k_max {s['k_max']}"
            if "max_false" in s
            else ""
        )
    )


def for_policy(
    cfg: MissionConfig, policy: str, model: str | None, fusion_given: bool
) -> tuple[MissionConfig, dict]:
    """The mission and policy arguments for an evaluation: a ``ddqn`` model brings its own
    observation flags, and its fusion mode unless the caller chose one (then they must agree)."""
    if policy != "ddqn":
        if model is not None:
            raise ValueError("--model applies to --policy ddqn only")
        return cfg, {}
    from runtime.policies.onnx import DEFAULT_MODEL, model_layout

    path = model or str(DEFAULT_MODEL)
    spec, meta = model_layout(cfg.obs, path)
    cfg = cfg.replace(obs=spec)
    if not fusion_given and meta.get("fusion"):
        cfg = cfg.replace(fusion=meta["fusion"])
    return cfg, {"model": path, "spec": cfg.obs, "sensor": cfg.sensor, "fusion": cfg.fusion}
