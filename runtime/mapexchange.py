"""How one vehicle's map travels: its keyframes and deltas out, the queryables that answer a
late joiner (its own map, and the others' evidence as they sent it), the intake of the others' maps, and
the recovery a (re)started agent makes from those answers. A component the agent
(:class:`runtime.agent.Agent`) holds: it owns the publishing state (what went out, the epoch,
the message numbers) and works on the vehicle map and the peers it is given; the one thing it
asks of the agent is its step clock's check of a sender's step (``plausible``).

Zenoh runs query handlers on its own threads: they answer from :class:`Served`, copies made on
the main loop once per step that nothing mutates, never from the live map.

A ``copy/<u>`` reply is not a summary the replier makes: it is ``u``'s own map messages of each
epoch (its EARLIER keyframe, its latest keyframe and the deltas since), the bytes as they came
(``runtime.peer.Peer.keep``). The asker rebuilds ``u``'s evidence from them with the receivers'
own ``take_map``; in secure mode each message carries ``u``'s signature (``runtime.signing``),
checked against ``u``'s certificate, so a replier can withhold or delay ``u``'s evidence but
not forge it.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import zenoh

from runtime import codec, keys
from runtime.codec import DecodeError, MapKind, MapRole, MsgType
from runtime.mapstate import HeldMap, VehicleMap, take_map
from runtime.net import Counters, query
from runtime.peer import Peer
from runtime.signing import Keyring, Signer
from runtime.swarm_config import SwarmConfig


@dataclass(frozen=True)
class Served:
    """What the queryables answer, made on the main loop once per step: Zenoh runs query handlers
    on its own threads, so they read these copies, which nothing mutates, never the live map."""

    step: int = 0
    values: np.ndarray | None = None  # own counts of this epoch (evidence) or belief T (consensus)
    copies: dict[int, tuple[bytes, ...]] = field(
        default_factory=dict
    )  # evidence: u's messages (Peer.relayed)
    earlier: np.ndarray | None = None  # evidence: own counts from before this epoch, if any


class MapExchange:
    """Publishing, serving, taking in and recovering maps, for vehicle ``cfg``'s ``vmap``."""

    def __init__(
        self,
        cfg: SwarmConfig,
        vmap: VehicleMap,
        peers: list[Peer],
        counters: Counters,
        plausible: Callable[[int, int], bool],
        signer: Signer | None = None,
        keyring: Keyring | None = None,
    ) -> None:
        self.cfg, self.map, self.peers, self.counters = cfg, vmap, peers, counters
        self.mc = cfg.mission_config()
        self.me, self.mid = vmap.me, codec.mission_id(cfg.mission)
        self.shape = (self.mc.height, self.mc.width)
        self.plausible = plausible  # the agent's step clock: (step, sender) -> accept
        self.signer = signer  # secure mode: signs this vehicle's map messages
        self.keyring = keyring  # secure mode: checks relayed evidence against its maker's certificate
        self.served = Served()
        self.published_own = np.zeros_like(vmap.own)
        self.published_t = np.zeros(self.shape, dtype=np.float32)
        self.published_step = -1
        self.last_key = -1
        self._seqs = itertools.count(1)  # next() is atomic: the query threads number replies too
        # a restarted process is a new epoch of its vehicle's map stream: its start time (after
        # recovery, later than any epoch of it the swarm holds)
        self.epoch = codec.new_epoch(time.time_ns())

    def _map_kind(self) -> MapKind:
        return MapKind.COUNTS if self.mc.fusion == "evidence" else MapKind.LOGODDS_F32

    def _signed(self, blob: bytes) -> bytes:
        return self.signer(blob) if self.signer is not None else blob

    def keyframe(self, step: int) -> bytes:
        """This vehicle's map as a keyframe: its own counts of this epoch (evidence) or its belief
        (consensus)."""
        values = self.map.stream() if self.mc.fusion == "evidence" else self.map.logodds
        return self._signed(
            codec.encode_map(self.mid, self.me, self.seq(), step, self._map_kind(), values, self.epoch)
        )

    def _latest(self) -> tuple[int, np.ndarray]:
        """(step, values) of what ``map/latest`` answers: the map this vehicle last published
        (the one its next delta is based on), or its map as it is before the first."""
        evidence = self.mc.fusion == "evidence"
        if self.published_step >= 0:
            return self.published_step, self.published_own if evidence else self.published_t
        return 0, self.map.stream() if evidence else self.map.logodds.copy()

    def serve(self) -> None:
        """Refresh what the queryables answer (main loop only)."""
        copies, earlier = {}, None
        if self.mc.fusion == "evidence":
            copies = {u: got for u, p in enumerate(self.peers) if u != self.me and (got := p.relayed())}
            earlier = self.map.earlier.copy() if self.map.earlier.any() else None
        self.served = Served(*self._latest(), copies, earlier)

    def counts_plausible(self, counts: np.ndarray, step: int) -> bool:
        """A vehicle adds one scan a step: no cell of its own counts exceeds the step."""
        if counts.sum(0).max(initial=0) <= step:
            return True
        self.counters.drop("counts")
        return False

    def absorb(self, peer: Peer, msg: codec.Message, data: bytes) -> None:
        """Take another vehicle's map message into what this vehicle holds of it (``peer``)."""
        if not self.plausible(msg.step, msg.vehicle):
            return
        evidence = self.mc.fusion == "evidence"
        # checked before take_map, which changes the held map in place for a delta
        if (
            evidence
            and msg.body["kind"] == MapKind.COUNTS
            and not self.counts_plausible(msg.body["values"], msg.step)
        ):
            return
        try:
            take_map(peer, msg, self.mc.width, evidence)
        except DecodeError as exc:
            self.counters.drop(exc.reason)
            return
        if evidence:
            peer.keep(msg, data)

    def publish(self, pub_key: zenoh.Publisher, pub_delta: zenoh.Publisher, step: int) -> None:
        evidence = self.mc.fusion == "evidence"
        kind = self._map_kind()
        if self.last_key < 0 or step - self.last_key >= self.cfg.keyframe_every:
            pub_key.put(self.keyframe(step))
            self.last_key = step
        else:
            if evidence:
                stream = self.map.stream()
                changed = np.flatnonzero((stream != self.published_own).any(0))
                vals = stream.reshape(2, -1)[:, changed]
            else:
                changed = np.flatnonzero(self.map.logodds != self.published_t)
                vals = self.map.logodds.ravel()[changed]
            pub_delta.put(
                self._signed(
                    codec.encode_delta(
                        self.mid,
                        self.me,
                        self.seq(),
                        step,
                        kind,
                        self.shape,
                        self.published_step,
                        changed,
                        vals,
                        self.epoch,
                    )
                )
            )
        self.published_own = self.map.stream()
        self.published_t = self.map.logodds.copy()
        self.published_step = step
        # a late joiner follows the deltas from the map that map/latest answers, so that is this
        # map from the moment it is out (serve() runs at the step's end, in lock-step most of a
        # step later: a reply of the step before would leave the asker with a gap)
        self.served = Served(*self._latest(), self.served.copies, self.served.earlier)

    def seq(self) -> int:
        """The next message number of this vehicle (its commands and status share them)."""
        return next(self._seqs)

    def on_query(self, query: zenoh.Query) -> None:
        """Zenoh callback (a query thread): answer from ``self.served`` only."""
        key, served = str(query.key_expr), self.served
        if served.values is None:
            return  # not up yet: nothing to tell
        try:
            if key.endswith("/map/latest"):
                reply_key = keys.vehicle_key(self.cfg.mission, self.me, "map/latest")
                blob = codec.encode_map(
                    self.mid, self.me, self.seq(), served.step, self._map_kind(), served.values, self.epoch
                )
                query.reply(reply_key, self._signed(blob))
                if served.earlier is not None:  # a joiner adds the stream on top of these
                    blob = codec.encode_map(
                        self.mid,
                        self.me,
                        self.seq(),
                        served.step,
                        MapKind.COUNTS,
                        served.earlier,
                        self.epoch,
                        MapRole.EARLIER,
                    )
                    query.reply(reply_key, self._signed(blob))
            elif "/copy/" in key and self.mc.fusion == "evidence":
                u = int(key.rsplit("/", 1)[1])
                for blob in served.copies.get(u, ()):
                    query.reply(keys.vehicle_key(self.cfg.mission, self.me, f"copy/{u}"), blob)
        except (ValueError, zenoh.ZError):
            self.counters.drop("query")

    def recover(self, s: zenoh.Session) -> int:
        """A (re)started agent asks the others for their maps and for their copies of its own
        evidence; returns how many replies it used."""
        m = self.cfg.mission
        replies = [
            (str(reply.ok.key_expr), reply.ok.payload.to_bytes(), copy)
            for sel, copy in (
                (keys.vehicle_key(m, "*", f"copy/{self.me}"), True),
                (keys.vehicle_key(m, "*", "map/latest"), False),
            )
            for reply in query(s, sel)
        ]
        return self.recover_from(replies)

    def recover_from(self, replies: list[tuple[str, bytes, bool]]) -> int:
        """``recover`` on the replies it got: (key, payload, whether a copy of this vehicle's
        own); a reply whose header is not about the vehicle its key names is dropped, and so, in
        secure mode, is a copy this vehicle did not sign."""
        used = 0
        rebuilt: dict[str, HeldMap] = {}  # this vehicle's evidence as each replier relayed it
        latest: dict[str, int] = {}  # the step of the latest message each replier relayed
        seen: set[tuple[str, bytes]] = set()
        for key, blob, copy in replies:
            if (key, blob) in seen:  # the same reply by two routes
                continue
            seen.add((key, blob))
            try:
                msg = codec.decode_from(key, blob, self.mid, self.shape, self.mc.n_vehicles)
            except DecodeError as exc:
                self.counters.drop(exc.reason)
                continue
            if msg.type not in (MsgType.MAP_KEY, MsgType.MAP_DELTA):
                continue
            if copy and msg.vehicle == self.me and msg.body["kind"] == MapKind.COUNTS:
                if self.keyring is not None and not self.keyring.verify(self.me, blob):
                    self.counters.drop("signature")
                    continue
                try:
                    take_map(rebuilt.setdefault(key, HeldMap()), msg, self.mc.width, True)
                except DecodeError as exc:
                    self.counters.drop(exc.reason)
                    continue
                latest[key] = max(latest.get(key, 0), msg.step)
                used += 1
            elif not copy and msg.vehicle != self.me and msg.type == MsgType.MAP_KEY:
                self.absorb(self.peers[msg.vehicle], msg, blob)
                used += 1
        mine = [
            (h, e)
            for k, h in rebuilt.items()
            if (e := h.evidence()) is not None and self.counts_plausible(e, latest[k])
        ]
        for h, _ in mine:
            if h.epoch is not None and not codec.epoch_after(self.epoch, h.epoch):
                self.epoch = codec.next_epoch(h.epoch)  # later than any the others hold
        if mine:
            self.map.recover_own([e for _, e in mine])
        if self.mc.fusion == "evidence":
            self.map.fuse_evidence(
                {j: e for j, p in enumerate(self.peers) if (e := p.evidence()) is not None}
            )
        else:
            maps = [p.logodds for j, p in enumerate(self.peers) if p.logodds is not None and j != self.me]
            if maps:
                self.map.logodds = np.mean(maps, axis=0).astype(np.float32)
        self.serve()
        return used
