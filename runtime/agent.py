"""``usv-swarm agent``: one vehicle's process. numpy, eclipse-zenoh and onnxruntime only.

Each step ``k`` it takes its own scan of step ``k`` (world or MAVLink bridge), adds it to its
map, publishes its map (keyframe every ``keyframe_every`` steps, compressed deltas between),
fuses the maps of the neighbours whose latest pose is fresh and within ``R_c`` (in lock-step:
their pose of step ``k``, and it waits up to ``map_wait`` for their step-``k`` maps; out of
lock-step, where every boat counts its own steps: a pose received at most ``pose_max_age``
seconds ago), builds the observation, lets the collision rule or the policy choose a heading,
and publishes its command for step ``k + 1`` with its declared cells. It answers late joiners'
queries with its latest keyframe and its copies of the others' evidence, holds a liveliness
token, and drops (and counts) every message it cannot trust.
"""

from __future__ import annotations

import json
import queue
import sys
import time

import numpy as np
import zenoh

from runtime import codec, keys, signing
from runtime.clock import StepClock
from runtime.codec import DecodeError, MsgType
from runtime.decide import NO_POSE, SwarmView, decide
from runtime.fusion import fusable, pose_ages
from runtime.mapexchange import MapExchange
from runtime.mapstate import VehicleMap
from runtime.net import Counters, session
from runtime.observe import pad_map
from runtime.peer import Peer
from runtime.policies import make_policy
from runtime.policies.onnx import model_layout
from runtime.policies.options import held_goal
from runtime.swarm_config import SwarmConfig

RESEND_CMD_S = 1.0
"""Seconds without a new step after which the latest command goes out again (for a restarted bridge)."""


class Agent:
    """The vehicle's state machine; ``run`` drives it from Zenoh messages. Its map travels
    through the map exchange it holds (``self.maps``, :mod:`runtime.mapexchange`)."""

    def __init__(self, cfg: SwarmConfig, vehicle: int) -> None:
        self.cfg, self.me = cfg, vehicle
        self.mc = cfg.mission_config()
        if not 0 <= vehicle < self.mc.n_vehicles:
            raise ValueError(f"vehicle {vehicle} out of range for a swarm of {self.mc.n_vehicles}")
        self.mid = codec.mission_id(cfg.mission)
        self.shape = (self.mc.height, self.mc.width)
        self.inside_p = pad_map(self.mc.water, self.mc.obs.pad, False)
        self.map = VehicleMap(
            vehicle,
            self.mc.n_vehicles,
            self.mc.width,
            self.mc.height,
            self.mc.fusion,
            self.mc.sensor,
            self.mc.obs.r_s,
        )
        if cfg.policy == "ddqn":
            # the model carries its observation layout; the radii and the fusion must agree
            spec, _ = model_layout(self.mc.obs, cfg.model)
            self.mc = self.mc.replace(obs=spec)
            self.policy = make_policy(
                "ddqn", model=cfg.model, spec=spec, sensor=self.mc.sensor, fusion=self.mc.fusion
            )
        else:
            self.policy = make_policy(cfg.policy)
        self.peers = [Peer() for _ in range(self.mc.n_vehicles)]
        self.counters = Counters()
        signer, keyring = signing.for_vehicle(cfg.net, vehicle, self.mc.n_vehicles)
        self.maps = MapExchange(cfg, self.map, self.peers, self.counters, self._plausible, signer, keyring)
        self.inbox: queue.Queue = queue.Queue()
        self.scans: dict[int, dict] = {}
        self.step, self.heading = -1, 0
        self.pos: tuple[int, int] | None = None
        self.pending: tuple[int, float] | None = None  # (step, deadline) between sensing and deciding
        self.done = False
        self.world_heard = time.monotonic()
        # the world's liveliness token: before the mission the world waits (up to start_timeout)
        # for the whole swarm in silence, which is not a lost world
        self.world_alive = False
        self.rng = np.random.default_rng([cfg.episode, vehicle])
        self.fused_step = np.full(self.mc.n_vehicles, -1, dtype=np.int64)
        self.fusions = np.zeros(self.mc.n_vehicles, dtype=np.int64)  # steps each peer was fused
        # out of lock-step each boat counts its own steps: each peer's are checked against a
        # clock of that peer's own stream (runtime.clock), not against this vehicle's
        self.peer_clocks = [StepClock(self.mc.k_max) for _ in range(self.mc.n_vehicles)]
        self.clock = StepClock(self.mc.k_max)
        self.missed_scans = 0  # scans of steps this agent never received (stopped, cut off)
        self.boat_left = False  # its bridge said its boat has left the mission (stopped)
        self.last_cmd, self.cmd_at = b"", 0.0  # its latest command, sent again while no step comes

    # ------------------------------------------------------------ messages
    def on_sample(self, sample: zenoh.Sample) -> None:
        """Zenoh callback: decode off the network thread's hands, queue for the main loop."""
        self.inbox.put((str(sample.key_expr), sample.payload.to_bytes()))

    def on_alive(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if key == keys.alive(self.cfg.mission, "world"):
            self.world_alive = sample.kind == zenoh.SampleKind.PUT
            return
        v = keys.parse_vehicle(key)
        if v is not None and 0 <= v < len(self.peers):
            p, up = self.peers[v], sample.kind == zenoh.SampleKind.PUT
            p.left = (p.left or p.alive) and not up
            p.alive = up

    def handle(self, key: str, data: bytes) -> None:
        self.counters.received += 1
        try:
            msg = codec.decode_from(key, data, self.mid, self.shape, self.mc.n_vehicles)
        except DecodeError as exc:
            self.counters.drop(exc.reason)
            return
        src = keys.parse_vehicle(key)
        if msg.type == MsgType.STATUS:
            if key.endswith("world/status"):
                self.world_heard = time.monotonic()
            elif key == keys.vehicle_key(self.cfg.mission, self.me, "bridge"):
                self.boat_left = msg.body.get("state") == "left"  # its bridge stopped, or is back
            self.done = self.done or codec.mission_end(key, msg) is not None
            return
        if src is None or src != msg.vehicle:  # a put on a copy/<u> key is about u, not from it
            self.counters.drop("vehicle")
            return
        peer = self.peers[src]
        if msg.type == MsgType.POSE:
            self.world_heard = time.monotonic()
            body = msg.body
            if not (0 <= body["x"] < self.mc.width and 0 <= body["y"] < self.mc.height):
                self.counters.drop("payload")
                return
            ok = self._clock_accepts(msg.step) if src == self.me else self._plausible(msg.step, src)
            if not (ok and self._not_older(msg.step, peer.pose_step)):
                return
            peer.pose, peer.pose_step, peer.heard = (
                (body["x"], body["y"], body["heading"]),
                msg.step,
                time.monotonic(),
            )
            peer.goal = body["goal"]
        elif msg.type == MsgType.SCAN and src == self.me:
            if msg.body["r_s"] != self.mc.obs.r_s or len(msg.body["z"]) != len(self.map.disc_dx):
                self.counters.drop("shape")
                return
            if self._plausible(msg.step) and msg.step > self.step:
                self.scans[msg.step] = msg.body
        elif msg.type in (MsgType.MAP_KEY, MsgType.MAP_DELTA) and src != self.me:
            self.maps.absorb(peer, msg, data)

    def _plausible(self, step: int, src: int | None = None) -> bool:
        """A step not far ahead of the world's as heard here (runtime.clock); else dropped.

        Out of lock-step a peer's (``src``) steps are its own boat's count, which may lead this
        one's by any number: they are checked against that peer's clock instead, moved by its
        poses and maps as the world's poses move this vehicle's (near its latest step, or a jump
        it confirms with its next step; a confirmed jump back forgets what was held of it)."""
        if src is None or self.cfg.lockstep:
            ok = self.clock.plausible(step)
        else:
            c, p, jumps = self.peer_clocks[src], self.peers[src], self.peer_clocks[src].jumps
            ok = c.world(step)
            if ok and c.jumps != jumps:
                p.pose_step = -1 if p.pose_step > c.now else p.pose_step
                p.map_step = -1 if p.map_step > c.now else p.map_step
                p.fused_map = min(p.fused_map, p.map_step)
        if not ok:
            self.counters.drop("step")
        return ok

    def _not_older(self, step: int, held: int) -> bool:
        """Not older than the step held of that sender and key; else dropped as ``sequence``."""
        if step >= held:
            return True
        self.counters.drop("sequence")
        return False

    def _clock_accepts(self, step: int) -> bool:
        """The world's pose of this vehicle moves the clock (runtime.clock); a confirmed jump back
        forgets whatever this agent held of steps the world has not reached."""
        jumps = self.clock.jumps
        if not self.clock.world(step):
            self.counters.drop("step")
            return False
        if self.clock.jumps != jumps:
            now = self.clock.now
            for p in self.peers:
                p.pose_step = -1 if p.pose_step > now else p.pose_step
                p.map_step = -1 if p.map_step > now else p.map_step
            self.scans = {s: sc for s, sc in self.scans.items() if s <= now}
            if self.step >= now:
                self.step, self.pending = -1, None  # begin again at the world's step
        return True

    # ------------------------------------------------------------- a step
    def _pose_ages(self, step: int, now: float) -> tuple[np.ndarray, float]:
        """(N,) ages of the latest pose held of each vehicle, and the largest that is fresh."""
        heard = np.array([np.nan if p.pose is None else p.heard for p in self.peers])
        steps = np.array([p.pose_step for p in self.peers])
        return pose_ages(step, now, steps, heard, self.cfg.lockstep, self.cfg.pose_max_age)

    def _fresh_neighbours(self, step: int, now: float) -> list[int]:
        """The range filter (runtime.fusion.fusable): vehicles alive (liveliness token held) whose
        latest pose is fresh (``_pose_ages``) and strictly within R_c."""
        others = [j for j, p in enumerate(self.peers) if j != self.me and p.alive and p.pose is not None]
        if not others:
            return []
        poses = np.array([self.peers[j].pose[:2] for j in others])
        ages, max_age = self._pose_ages(step, now)
        ok = fusable(np.array(self.pos, dtype=np.float64), poses, ages[others], self.mc.obs.r_c, max_age)
        return [j for j, keep in zip(others, ok, strict=True) if keep]

    def view(self, step: int, now: float) -> SwarmView:
        """What this boat knows of every vehicle now (``runtime.decide``)."""
        n = self.mc.n_vehicles
        has_pose = np.array([j == self.me or p.pose is not None for j, p in enumerate(self.peers)])
        pos = np.array([p.pose[:2] if p.pose is not None else (NO_POSE, NO_POSE) for p in self.peers])
        heading = np.array([p.pose[2] if p.pose is not None else 0 for p in self.peers])
        pos[self.me], heading[self.me] = self.pos, self.heading
        ages, max_age = self._pose_ages(step, now)
        alive = np.array([j == self.me or p.alive for j, p in enumerate(self.peers)])
        # a lost boat holds its cell (the world holds it; a stopped bridge leaves it holding): its
        # last pose stays known however old (no step waits for it), and the rule keeps clear of it
        known = (ages <= max_age) | (np.arange(n) == self.me) | (~alive & has_pose)
        goal = np.array([p.goal[1:] if p.goal is not None else (NO_POSE, NO_POSE) for p in self.peers])
        goal_known = known & np.array([p.goal is not None for p in self.peers])
        return SwarmView(pos=pos, heading=heading, known=known, alive=alive, goal=goal, goal_known=goal_known)

    def decide(self, step: int, now: float) -> int:
        """The heading for step + 1 (``runtime.decide``, from this boat's view and fused map)."""
        return decide(
            self.mc, self.policy, self.me, self.view(step, now), self.map, self.inside_p, step, self.rng
        )

    def status(self) -> dict:
        peers = {
            j: {"alive": p.alive, "map_step": p.map_step, "pose_step": p.pose_step}
            for j, p in enumerate(self.peers)
            if j != self.me
        }
        return {
            "vehicle": self.me,
            "step": self.step,
            "received": self.counters.received,
            "dropped": self.counters.snapshot(),
            "policy": self.cfg.policy,
            "peers": peers,
            "fused": {j: int(self.fused_step[j]) for j in peers},
            "fusions": {j: int(self.fusions[j]) for j in peers},
            "missed_scans": self.missed_scans,
            "clock_jumps": self.clock.jumps,
        }

    # --------------------------------------------------------------- loop
    def try_step(self, pubs: dict[str, zenoh.Publisher], now: float) -> None:
        own = self.peers[self.me]
        if self.pending is None:
            k = own.pose_step
            if own.pose is None or k <= self.step:
                if self.last_cmd and now - self.cmd_at > RESEND_CMD_S:  # a restarted bridge starts from it
                    pubs["cmd"].put(self.last_cmd)
                    self.cmd_at = now
                return
            # a (re)started agent begins at the current step; a running one applies every scan it
            # holds since its last step. The world sends a step's scan after its pose, on one
            # ordered link: once the scan of step k is here, a missing older one is lost (an agent
            # stopped or cut off for a while), and waiting for it would hold the vehicle for good
            first = k if self.step < 0 else self.step + 1
            if k >= 1 and k not in self.scans:
                return  # the scan of this step is still on its way
            applied = 0
            for s in sorted(self.scans):
                sc = self.scans.pop(s)
                if first <= s <= k:
                    self.map.sense(sc["x"], sc["y"], sc["z"], sc["r_o"], sc["obstacles"])
                    applied += 1
            self.missed_scans += max(0, k - max(first, 1) + 1 - applied)
            self.pos, self.heading = own.pose[:2], own.pose[2]
            if k >= 1:
                self.maps.publish(pubs["map"], pubs["delta"], k)
            self.pending = (k, now + self.cfg.map_wait)
        k, deadline = self.pending
        if self.step < 0 and now < deadline and any(p.alive and p.pose is None for p in self.peers):
            return  # the first plan (the lawnmower's strip ranks) needs every live peer's start cell
        if self.cfg.lockstep and now < deadline:
            # wait for every live vehicle's pose of this step, then the in-range neighbours' maps
            if any(p.alive and p.pose_step < k for j, p in enumerate(self.peers) if j != self.me):
                return
            if k >= 1 and any(self.peers[j].map_step < k for j in self._fresh_neighbours(k, now)):
                return
        # out of lock-step nothing above waits: a neighbour's step k may never come (its boat
        # counts its own steps), so its latest map is fused as it is
        nbrs = self._fresh_neighbours(k, now)
        for j in nbrs:
            if self.peers[j].map_step >= 0:
                self.fused_step[j] = k
                self.fusions[j] += 1
        if self.mc.fusion == "evidence":
            # a vehicle that left keeps counting: its last counts received here are fused whatever
            # its range (fusion takes the larger of held and new counts, so nothing counts twice);
            # a vehicle that is alive is fused only within R_c, as in the simulator
            gone = [j for j, p in enumerate(self.peers) if p.left and j != self.me]
            self.map.fuse_evidence({j: e for j in nbrs + gone if (e := self.peers[j].evidence()) is not None})
        else:
            # in lock-step the maps of this step; out of lock-step each map received once
            new = (
                [j for j in nbrs if self.peers[j].map_step == k]
                if self.cfg.lockstep
                else [j for j in nbrs if self.peers[j].map_step > self.peers[j].fused_map]
            )
            for j in new:
                self.peers[j].fused_map = self.peers[j].map_step
            self.map.fuse_consensus({j: self.peers[j].logodds for j in new})
        heading = self.decide(k, now)
        self.last_cmd = codec.encode_cmd(
            self.mid,
            self.me,
            self.maps.seq(),
            k + 1,
            heading,
            self.map.complete(int(self.mc.field_tolerance * self.mc.cells), self.mc.water),
            self.map.declared_cells(),
            held_goal(self.policy),
        )
        pubs["cmd"].put(self.last_cmd)
        self.cmd_at = now
        self.step, self.pending = k, None
        self.maps.serve()
        if k % 10 == 0:
            pubs["status"].put(codec.encode_status(self.mid, self.me, self.maps.seq(), k, self.status()))

    def run(self) -> int:
        cfg, m, me = self.cfg, self.cfg.mission, self.me
        block = zenoh.CongestionControl.BLOCK
        with session(cfg.net, name=f"usv-{me}") as s:
            subs = [
                s.declare_subscriber(keys.vehicle_key(m, "*", t), self.on_sample)
                for t in ("pose", "map", "map/delta")
            ]
            subs += [
                s.declare_subscriber(keys.vehicle_key(m, me, "scan"), self.on_sample),
                s.declare_subscriber(keys.vehicle_key(m, "*", "bridge"), self.on_sample),
                s.declare_subscriber(keys.world_status(m), self.on_sample),
            ]
            live = s.liveliness().declare_subscriber(keys.alive(m), history=True, handler=self.on_alive)
            qs = [
                s.declare_queryable(keys.vehicle_key(m, me, t), self.maps.on_query)
                for t in ("map/latest", "copy/*")
            ]
            pubs = {
                "cmd": s.declare_publisher(keys.vehicle_key(m, me, "cmd"), congestion_control=block),
                "map": s.declare_publisher(keys.vehicle_key(m, me, "map"), congestion_control=block),
                "delta": s.declare_publisher(keys.vehicle_key(m, me, "map/delta"), congestion_control=block),
                "status": s.declare_publisher(keys.vehicle_key(m, me, "status")),
            }
            print(f"agent {me}: session open; asking the swarm for maps", flush=True)
            used = self.maps.recover(s)
            token = s.liveliness().declare_token(keys.alive(m, me))
            seen = int((self.map.own.sum(0) > 0).sum())
            print(
                f"agent {me}: up ({cfg.policy}, {self.mc.fusion}); recovered {used} map(s) from the swarm, "
                f"own evidence on {seen} cells",
                flush=True,
            )
            code, holding = 0, False
            self.world_heard = time.monotonic()
            while not self.done:
                try:
                    key, data = self.inbox.get(timeout=0.02)
                    self.handle(key, data)
                    while True:
                        key, data = self.inbox.get_nowait()
                        self.handle(key, data)
                except queue.Empty:
                    pass
                now = time.monotonic()
                self.try_step(pubs, now)
                if self.boat_left == (token is not None):  # away, the others take its strip over
                    token = (
                        token.undeclare()
                        if token is not None
                        else s.liveliness().declare_token(keys.alive(m, me))
                    )
                    print(
                        f"agent {me}: its boat {'is back' if token else 'left (its bridge stopped)'}",
                        flush=True,
                    )
                if self.world_alive and self.step < 0:
                    self.world_heard = now
                silent = now - self.world_heard
                if silent > cfg.world_timeout and not holding:
                    # the vehicle holds (no command: the world or the bridge keeps it in place)
                    # and this agent waits for the world to come back
                    print(
                        f"agent {me}: no word from the world for {cfg.world_timeout:.0f} s; holding",
                        file=sys.stderr,
                        flush=True,
                    )
                    holding = True
                elif holding and silent < cfg.world_timeout:
                    print(f"agent {me}: the world is back; rejoining at step {self.clock.now}", flush=True)
                    holding = False
                if cfg.world_give_up and silent > cfg.world_give_up:
                    print(
                        f"agent {me}: no word from the world for {cfg.world_give_up:.0f} s; exiting",
                        file=sys.stderr,
                        flush=True,
                    )
                    code = 3
                    break
            pubs["status"].put(
                codec.encode_status(self.mid, me, self.maps.seq(), max(self.step, 0), self.status())
            )
            print(f"agent {me}: status {json.dumps(self.status())}", flush=True)
            print(
                f"agent {me}: {'mission over' if self.done else 'stopped'} at step {self.step}; "
                f"dropped {self.counters.snapshot() or 'nothing'}",
                flush=True,
            )
            del subs, live, qs, token
            return code


def main(cfg: SwarmConfig, vehicle: int) -> int:
    """Run vehicle ``vehicle``'s agent until the mission ends; the process exit status."""
    return Agent(cfg, vehicle).run()
