"""What an agent knows of another vehicle (``runtime.agent``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from runtime.codec import MapRole, Message, MsgType
from runtime.mapstate import HeldMap


@dataclass
class Peer(HeldMap):
    """What this agent knows of another vehicle: its map stream (``HeldMap``), pose and life."""

    pose: tuple[int, int, int] | None = None
    goal: tuple[int, int, int] | None = None  # (option, x, y) its latest pose relayed, if any
    pose_step: int = -1
    heard: float = 0.0
    fused_map: int = -1  # consensus out of lock-step: the step of its map last fused (each once)
    alive: bool = False
    left: bool = False  # its liveliness token was held and is gone: lost, or restarting
    # evidence fusion: per epoch of its stream, its EARLIER keyframe and its latest keyframe with
    # the deltas since, as they came (signed by it in secure mode): a copy/<u> reply relays
    # these bytes, so what the asker rebuilds from them is the vehicle's own word
    relay: dict[int, tuple[bytes | None, tuple[bytes, ...]]] = field(default_factory=dict)

    def keep(self, msg: Message, data: bytes) -> None:
        """Keep the bytes of a map message of this vehicle that ``take_map`` took."""
        earlier, chain = self.relay.get(msg.body["epoch"], (None, ()))
        if msg.type == MsgType.MAP_DELTA:
            chain = (*chain, data)
        elif msg.body["role"] == MapRole.EARLIER:
            earlier = data
        else:
            chain = (data,)
        self.relay[msg.body["epoch"]] = (earlier, chain)

    def relayed(self) -> tuple[bytes, ...]:
        """What a copy reply sends, in the order it was taken: each epoch's EARLIER keyframe, then
        its keyframe and deltas."""
        return tuple(
            blob
            for earlier, chain in self.relay.values()
            for blob in (*((earlier,) if earlier else ()), *chain)
        )
