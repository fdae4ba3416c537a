"""One vehicle's map, as the agent keeps it: own evidence, what it heard, and the belief.

The arithmetic is the simulator's (``runtime.belief``, ``runtime.fusion``), so an agent in
lock-step with the world holds bit for bit the map the batched core computes for that vehicle
under evidence fusion.

* evidence: ``own`` (2, H, W) counts of the vehicle's own observations; ``copies[j]`` the latest
  counts of vehicle ``j`` fused (taken only while ``j`` is fresh and in range);
  ``T = from_counts(own + sum copies)``. The agent fuses a live vehicle's counts only while it
  is fresh and in range, and the last counts it received of a vehicle that left (liveliness
  token gone) whatever the range: a vehicle's loss loses none of the evidence its peers hold.
  ``earlier`` is the part of ``own`` from before this process started (recovered from the
  others' copies after a restart); what the vehicle publishes is ``stream = own - earlier``,
  the counts of its epoch, on which its peers' base of its earlier epochs adds up without a
  count taken twice (docs/protocol.md, "Epochs").
* consensus: ``T`` itself; fusion is ``T_i <- sum_j w_ij T_j`` over the neighbours' maps of the
  same step (their maps after sensing, before fusing). A vehicle that left is not fused any more:
  its information lives on in what its neighbours averaged while it was in range (the weights of
  eq. 7 have no place for a map of an older step).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from runtime.belief import SensorModel, declared, increment, resolved
from runtime.codec import DecodeError, MapKind, MapRole, Message, MsgType, epoch_after
from runtime.fusion import evidence_belief
from runtime.observe import disc_cells, square_window


class VehicleMap:
    """The map state of vehicle ``me`` of ``n`` in a ``width x height`` area."""

    def __init__(
        self, me: int, n: int, width: int, height: int, fusion: str, sensor: SensorModel, r_s: int
    ) -> None:
        self.me, self.n, self.w, self.h = me, n, width, height
        self.fusion, self.sensor, self.r_s = fusion, sensor, r_s
        self.own = np.zeros((2, height, width), dtype=np.int64)
        self.earlier = np.zeros((2, height, width), dtype=np.int64)
        self.copies = np.zeros((n, 2, height, width), dtype=np.int64)
        self.logodds = np.zeros((height, width), dtype=np.float32)
        self.obstacles = np.zeros((height, width), dtype=bool)
        self.disc_dy, self.disc_dx = disc_cells(r_s)

    # ----------------------------------------------------------------- sensing
    def disc(self, x: int, y: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cells (xs, ys) of the sensing disc around (x, y), and which lie inside the area."""
        xs, ys = x + self.disc_dx, y + self.disc_dy
        return xs, ys, (xs >= 0) & (xs < self.w) & (ys >= 0) & (ys < self.h)

    def sense(self, x: int, y: int, z: np.ndarray, r_o: int, obstacles: np.ndarray) -> np.ndarray:
        """Add one scan (z over the disc, obstacle bits over the R_o window); return the flat
        cells whose own counts changed."""
        xs, ys, inside = self.disc(x, y)
        xs, ys, zz = xs[inside], ys[inside], np.asarray(z, dtype=bool)[inside]
        if self.fusion == "evidence":
            self.own[0, ys, xs] += zz
            self.own[1, ys, xs] += ~zz
        else:
            self.logodds[ys, xs] = self.logodds[ys, xs] + increment(zz, self.sensor)
        oy, ox, ok = square_window(x, y, r_o, self.w, self.h)
        self.obstacles[oy[ok], ox[ok]] |= np.asarray(obstacles, dtype=bool).reshape(oy.shape)[ok]
        if self.fusion == "evidence":
            self._refresh()
        return ys * self.w + xs

    # ------------------------------------------------------------------ fusion
    def fuse_evidence(self, sources: dict[int, np.ndarray]) -> None:
        """Take the latest own counts (2, H, W) of each in-range source vehicle."""
        for j, counts in sources.items():
            if j != self.me:
                # counts only grow: a copy older than the one held must never roll it back
                self.copies[j] = np.maximum(self.copies[j], counts)
        self._refresh()

    def fuse_consensus(self, maps: dict[int, np.ndarray]) -> None:
        """``T_i <- sum_j w_ij T_j`` over ``maps`` (the neighbours' maps of this step)."""
        others = [j for j in maps if j != self.me]
        if not others:
            return
        w_other = np.float32(1.0 / self.n)
        w_self = np.float32(1.0 - len(others) / self.n)
        fused = w_self * self.logodds
        for j in sorted(others):
            fused = fused + w_other * maps[j].astype(np.float32)
        self.logodds = fused.astype(np.float32)

    def _refresh(self) -> None:
        held = self.copies.copy()
        held[self.me] = self.own  # what this holder knows of every source, itself included
        self.logodds = evidence_belief(held[None], self.sensor)[0]

    def recover_own(self, copies_of_me: list[np.ndarray]) -> None:
        """After a restart: the freshest copy of this vehicle's own evidence held by others,
        kept as ``earlier`` (not in the stream it publishes)."""
        for c in copies_of_me:
            gain = np.maximum(self.own, c) - self.own
            self.own += gain
            self.earlier += gain
        self._refresh()

    def stream(self) -> np.ndarray:
        """This vehicle's own counts of its epoch (evidence fusion): what it publishes."""
        return self.own - self.earlier

    # ------------------------------------------------------------------ views
    def declared_cells(self) -> np.ndarray:
        return np.flatnonzero(declared(self.logodds, self.sensor))

    def complete(self, slack: int = 0, area: np.ndarray | None = None) -> bool:
        """At most ``slack`` cells of ``area`` ((H, W) bool; default every cell) unresolved (the
        field protocol's belief-only completion)."""
        open_ = ~resolved(self.logodds, self.sensor)
        return int((open_ if area is None else open_ & area.reshape(open_.shape)).sum()) <= slack


def apply_map(
    held: np.ndarray | None, held_step: int, msg: Message, width: int, evidence: bool
) -> np.ndarray:
    """Another vehicle's map after its keyframe or delta ``msg`` (decoded against the mission's
    shape), on top of ``held``, its map as of step ``held_step`` (None and -1 before the first):
    own counts (2, H, W) under evidence fusion, log-odds (H, W) under consensus. A delta changes
    ``held`` in place. Raises DecodeError ``payload`` for the other fusion's kind, ``sequence`` for
    an older map or counts that shrink (counts never do), ``gap`` for a delta on a map not held
    (it waits for the next keyframe)."""
    body = msg.body
    if (body["kind"] == MapKind.COUNTS) != evidence:
        raise DecodeError("payload", "map kind of the other fusion")
    if msg.step < held_step:
        raise DecodeError("sequence")
    if msg.type == MsgType.MAP_KEY:
        if evidence and held is not None and (body["values"] < held).any():
            raise DecodeError("sequence", "counts shrink")
        return body["values"] if evidence else body["values"].astype(np.float32)
    if held is None or held_step < 0 or body["base"] != held_step:
        raise DecodeError("gap")
    ys, xs = np.divmod(body["cells"], width)
    if evidence:
        if (body["values"] < held[:, ys, xs]).any():
            raise DecodeError("sequence", "counts shrink")
        held[:, ys, xs] = body["values"]
    else:
        held[ys, xs] = body["values"]
    return held


@dataclass
class HeldMap:
    """What is held of another vehicle's map stream (an agent's peer, the station's vehicle)."""

    counts: np.ndarray | None = None  # evidence: its own counts of its epoch, as reconstructed
    base: np.ndarray | None = None  # evidence: its counts of earlier epochs (before a restart)
    epoch: int | None = None  # the epoch of its stream held here
    logodds: np.ndarray | None = None  # consensus: its map (belief T)
    map_step: int = -1

    def evidence(self) -> np.ndarray | None:
        """All of its own counts held here: earlier epochs' and this one's."""
        if self.base is None:
            return self.counts
        return self.base if self.counts is None else self.base + self.counts


def take_map(held: HeldMap, msg: Message, width: int, evidence: bool) -> None:
    """Another vehicle's keyframe or delta onto ``held`` (docs/protocol.md, "Epochs"). A message
    of a later epoch starts a new stream, with the evidence held so far as its base; an EARLIER
    keyframe raises the base to the sender's recovered counts. Raises DecodeError ``epoch`` for
    a message of an earlier epoch, and what ``apply_map`` raises."""
    epoch = msg.body["epoch"]
    if held.epoch is not None and epoch != held.epoch and not epoch_after(epoch, held.epoch):
        raise DecodeError("epoch", "a message of the stream before a restart")
    if epoch != held.epoch:
        if held.counts is not None:
            held.base = held.evidence()
        held.counts, held.map_step, held.epoch = None, -1, epoch
    if msg.type == MsgType.MAP_KEY and msg.body["role"] != MapRole.STREAM:
        if evidence and msg.body["role"] == MapRole.EARLIER:
            v = msg.body["values"]
            held.base = v if held.base is None else np.maximum(held.base, v)
        return
    got = apply_map(held.counts if evidence else held.logodds, held.map_step, msg, width, evidence)
    if evidence:
        held.counts = got
    else:
        held.logodds = got
    held.map_step = msg.step
