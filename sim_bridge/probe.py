"""An outside Zenoh client that queries every agent's queryables (``map/latest`` and
``copy/<u>``) back to back and decodes every reply: the load of ground stations and late
joiners, for the fault suite and ``bench/startup.py``."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import zenoh

from runtime import codec, keys
from runtime.codec import DecodeError, MsgType
from runtime.net import session
from runtime.swarm_config import NetConfig, SwarmConfig


@dataclass
class Tally:
    """Replies that decoded, error replies, the reasons of those that did not decode, and the
    mission steps the decoded ones carried. Several querying threads share one tally."""

    ok: int = 0
    errors: int = 0
    bad: list[str] = field(default_factory=list)
    steps: set[int] = field(default_factory=set)
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)

    def count(self, step: int | None = None, error: bool = False, bad: str | None = None) -> None:
        """One reply: decoded at ``step``, an error reply, or undecodable for reason ``bad``."""
        with self.lock:
            if error:
                self.errors += 1
            elif bad is not None:
                self.bad.append(bad)
            else:
                self.ok += 1
                self.steps.add(int(step))


def query_until(
    endpoint: str, cfg: SwarmConfig, stop: threading.Event, tally: Tally, pause: float = 0.0
) -> None:
    """Query until ``stop`` is set, ``pause`` seconds between rounds; count into ``tally``."""
    mc = cfg.mission_config()
    mid, shape, n = codec.mission_id(cfg.mission), (mc.height, mc.width), mc.n_vehicles
    sels = [keys.vehicle_key(cfg.mission, "*", "map/latest")]
    sels += [keys.vehicle_key(cfg.mission, "*", f"copy/{u}") for u in range(n)]
    with session(NetConfig(mode="client", connect=[endpoint])) as s:
        while not stop.is_set():
            for sel in sels:
                for reply in s.get(sel, timeout=1.0, consolidation=zenoh.ConsolidationMode.NONE):
                    if reply.ok is None:
                        tally.count(error=True)
                        continue
                    try:
                        msg = codec.decode_from(
                            str(reply.ok.key_expr), reply.ok.payload.to_bytes(), mid, shape, n
                        )
                    except DecodeError as exc:
                        tally.count(bad=exc.reason)
                        continue
                    if msg.type in (MsgType.MAP_KEY, MsgType.MAP_DELTA):  # a copy relays deltas too
                        tally.count(msg.step)
                    else:
                        tally.count(bad=f"type {msg.type.name}")
            if pause:
                time.sleep(pause)


def start_querying(endpoint: str, cfg: SwarmConfig, clients: int = 2, pause: float = 0.0):
    """``clients`` querying threads; returns (tally, stop): set ``stop``, then join nothing, the
    threads are daemons that end within a query timeout."""
    stop, tally = threading.Event(), Tally()
    for _ in range(clients):
        threading.Thread(target=query_until, args=(endpoint, cfg, stop, tally, pause), daemon=True).start()
    return tally, stop
