"""What an agent knows of another vehicle (``runtime.agent``)."""

from __future__ import annotations

from dataclasses import dataclass

from runtime.mapstate import HeldMap


@dataclass
class Peer(HeldMap):
    """What this agent knows of another vehicle: its map stream (``HeldMap``), pose and life."""

    pose: tuple[int, int, int] | None = None
    pose_step: int = -1
    heard: float = 0.0
    fused_map: int = -1  # consensus out of lock-step: the step of its map last fused (each once)
    alive: bool = False
    left: bool = False  # its liveliness token was held and is gone: lost, or restarting
