"""Training checkpoints: write, load, resume.

A checkpoint is one ``torch.save`` file holding the run's ``TrainConfig`` (as a dict), the online
and target networks, the optimiser and the loop's counters (``step``, ``grad_steps``,
``core_steps``, ``episode``). Resume restores all of them; the replay buffer is not checkpointed
(it refills within ``learning_starts`` steps) and the loop reseeds its Generator from the seed and
the step reached.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING

import torch

if TYPE_CHECKING:
    from trainer.ddqn import TrainConfig
    from trainer.network import VehicleQ


def save_checkpoint(
    path: Path, tc: TrainConfig, q: VehicleQ, target: VehicleQ, opt: torch.optim.Optimizer, state: dict
) -> None:
    """Write the run's config, both networks, the optimiser and the loop's counters to ``path``."""
    torch.save(
        {
            "config": dataclasses.asdict(tc),
            "q": q.state_dict(),
            "target": target.state_dict(),
            "optimizer": opt.state_dict(),
            "state": state,
        },
        path,
    )


def read_checkpoint(path: Path) -> dict:
    """The raw checkpoint at ``path`` (of either trainer); a clear error if it is not one."""
    try:
        ck = torch.load(path, map_location="cpu", weights_only=False)
    except FileNotFoundError:
        raise
    except Exception as exc:  # torch raises many kinds for a file that is not a checkpoint
        raise ValueError(f"{path}: not a usv-swarm training checkpoint ({exc.__class__.__name__})") from None
    if not isinstance(ck, dict) or not isinstance(ck.get("config"), dict):
        raise ValueError(f"{path}: not a usv-swarm training checkpoint (no config)")
    return ck


def load_checkpoint(path: Path, ck: dict | None = None) -> tuple[TrainConfig, VehicleQ, dict]:
    """(config, online network, raw checkpoint) of a checkpoint (``ck``: the file as
    :func:`read_checkpoint` read it, where the caller has it); a clear error if it is not one."""
    from trainer.ddqn import TrainConfig  # trainer.ddqn imports this module for its loop

    ck = read_checkpoint(path) if ck is None else ck
    config = ck["config"]
    # fields of features this version no longer has are dropped: a run that used one has a
    # network of another input width, refused below
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    try:
        tc = TrainConfig(
            **{k: v for k, v in config.items() if k in known} | {"scenarios": tuple(config["scenarios"])}
        )
    except Exception as exc:  # torch raises many kinds for a file that is not a checkpoint
        raise ValueError(f"{path}: not a usv-swarm training checkpoint ({exc.__class__.__name__})") from None
    q = tc.q_network()
    try:
        q.load_state_dict(ck["q"])
    except RuntimeError as exc:  # another shape: trained on an input this version does not build
        first = str(exc).strip().splitlines()[-1].strip()
        raise ValueError(f"{path}: its network does not fit this version's observation ({first})") from None
    return tc, q, ck


def restore(path: Path, q: VehicleQ, target: VehicleQ, opt: torch.optim.Optimizer) -> dict:
    """Load a checkpoint's networks and optimiser into ``q``, ``target`` and ``opt``; return its
    loop counters (``core_steps`` 0 where the checkpoint has none)."""
    _, _, ck = load_checkpoint(path)
    q.load_state_dict(ck["q"])
    target.load_state_dict(ck["target"])
    opt.load_state_dict(ck["optimizer"])
    return {"core_steps": 0, **ck["state"]}


def default_checkpoint_every(total_steps: int) -> int:
    """Checkpoints of a run of ``total_steps``: four over the run, at most every 500 000."""
    return max(1, min(500_000, total_steps // 4))
