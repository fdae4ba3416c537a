"""``usv-swarm world``: the ground truth and the simulated sensors, served over Zenoh.

It seeds episode ``cfg.episode`` of the scenario exactly as the batched simulator does (same
world, same sensor draws), waits for the agents' liveliness tokens, then loops: publish every
vehicle's pose and own scan of step ``k``; wait until every live agent has sent its command for
step ``k + 1`` (or ``step_timeout``: a silent vehicle holds its position; one that missed the
step before is waited for only ``LATE_WAIT`` more, so a stopped agent does not slow every
step while its liveliness token outlives it, nor one catching up after it); check the mission
against the declared cells the commands carry; move. It ends on success, collision, field
completion or ``k_max``, publishes the final status, and writes ``episode.json`` (trajectories,
ground truth, outcome) and ``episode.png`` under ``cfg.out``.

Exit status: 0 success, 3 mission ended without success, 2 bad configuration, 1 no agent came
up within ``start_timeout`` (nothing is run or written) or the network could not be joined.
"""

from __future__ import annotations

import json
import queue
import time
from pathlib import Path

import numpy as np
import zenoh

from runtime import codec, keys
from runtime.codec import DecodeError, MsgType
from runtime.grid import allowed_mask, move, nearest_allowed
from runtime.mission import episode_seed
from runtime.net import Counters, session
from runtime.observe import disc_cells
from runtime.stationmap import Station
from runtime.swarm_config import SwarmConfig
from sim_bridge.world_model import collisions, sample_world, scan

LATE_WAIT = 0.25
"""Seconds the world waits for a late vehicle once every on-time one has answered."""


class World:
    def __init__(self, cfg: SwarmConfig) -> None:
        self.cfg, self.mc = cfg, cfg.mission_config()
        self.mid = codec.mission_id(cfg.mission)
        env_ss, _ = episode_seed(self.mc.name, cfg.episode).spawn(2)
        self.rng = np.random.Generator(np.random.PCG64(env_ss))  # the batched core's stream
        self.truth = sample_world(self.mc, self.rng)
        n = self.mc.n_vehicles
        self.pos, self.head = self.truth.starts.copy(), self.truth.headings.copy()
        # each vehicle's option as its last command said, relayed in its poses (none before one)
        self.goal: list[codec.Goal | None] = [None] * self.mc.n_vehicles
        self.disc_size = len(disc_cells(self.mc.obs.r_s)[0])
        self.step = 0
        self.alive = np.zeros(n, dtype=bool)
        self.cmds: dict[int, dict] = {}
        self.late: set[int] = set()  # live vehicles whose command for the last step never came
        self.inbox: queue.Queue = queue.Queue()
        self.counters = Counters()
        self.traj = [self.pos.copy()]
        self.found_step, self.complete_step, self.exact, self.collided = -1, -1, False, False
        self.field_success = False
        self.seq = 0
        # the ground station hears every scan: the field protocol's default completion test
        self.station = Station(
            1, self.mc.water, self.mc.sensor, self.mc.completion, self.mc.completion.prior_map
        )

    def on_sample(self, sample: zenoh.Sample) -> None:
        self.inbox.put((str(sample.key_expr), sample.payload.to_bytes()))

    def on_alive(self, sample: zenoh.Sample) -> None:
        v = keys.parse_vehicle(str(sample.key_expr))
        if v is not None and 0 <= v < self.mc.n_vehicles:
            self.alive[v] = sample.kind == zenoh.SampleKind.PUT

    def _drain(self, timeout: float) -> None:
        try:
            key, data = self.inbox.get(timeout=timeout)
        except queue.Empty:
            return
        while True:
            try:  # the commanded vehicle is the key's, which the router authorised (secure mode)
                msg = codec.decode_from(
                    key, data, self.mid, (self.mc.height, self.mc.width), self.mc.n_vehicles
                )
            except DecodeError as exc:
                self.counters.drop(exc.reason)
            else:
                if msg.type == MsgType.CMD and msg.step == self.step + 1:
                    self.cmds[msg.vehicle] = msg.body
                elif msg.type == MsgType.CMD:
                    self.counters.drop("stale")
            try:
                key, data = self.inbox.get_nowait()
            except queue.Empty:
                return

    def _collect(self) -> None:
        """Gather the commands for step k + 1: wait up to step_timeout for every live vehicle
        that answered the step before, and only LATE_WAIT more for the late ones (an agent
        stopped or catching up): a stalled vehicle holds its position instead of stalling all."""
        self.cmds = {}
        t0 = time.monotonic()
        alive = [int(v) for v in np.flatnonzero(self.alive)]
        on_time = [v for v in alive if v not in self.late]
        deadline = t0 + self.cfg.step_timeout
        while time.monotonic() < deadline and not all(v in self.cmds for v in on_time):
            self._drain(0.01)
        grace = min(deadline, time.monotonic() + LATE_WAIT)
        while time.monotonic() < grace and not all(v in self.cmds for v in alive):
            self._drain(0.01)
        self.late = {v for v in alive if v not in self.cmds}

    def _publish(self, pubs: dict, hit: np.ndarray) -> None:
        mc, k = self.mc, self.step
        n, s = mc.n_vehicles, self.disc_size
        u = self.rng.random(n * s, dtype=np.float32).reshape(n, s) if k >= 1 else None
        r_o = mc.obs.r_o
        for i in range(n):
            x, y = (int(c) for c in self.pos[i])
            self.seq += 1
            pubs["pose"][i].put(
                codec.encode_pose(
                    self.mid, i, self.seq, k, x, y, int(self.head[i]), bool(hit[i]), self.goal[i]
                )
            )
            if u is None:
                continue
            z, inside, obst, flat = scan(self.truth, x, y, u[i], mc.obs.r_s, r_o, mc.sensor)
            self.station.add_scan(flat, z, inside)
            self.seq += 1
            pubs["scan"][i].put(codec.encode_scan(self.mid, i, self.seq, k, x, y, mc.obs.r_s, r_o, z, obst))

    def _check(self, hit: np.ndarray) -> bool:
        """Mission status after the commands of this step: has it ended?"""
        mc, k = self.mc, self.step
        declared = [set(c["declared"].tolist()) for c in self.cmds.values()]
        union = set().union(*declared) if declared else set()
        truth = {int(y) * mc.width + int(x) for x, y in self.truth.targets}
        if self.found_step < 0 and k >= 1 and truth <= union:
            self.found_step, self.exact = k, union == truth
        self.collided |= bool(hit.any())
        if mc.protocol == "paper":
            ended = self.found_step >= 0
        elif mc.field_rule == "station":
            ended = bool(self.station.complete(0))
            if ended and self.complete_step < 0:
                self.complete_step = k
                self.field_success = set(self.station.declared(0).tolist()) == truth and not self.collided
        else:
            done = [
                v
                for v, c in self.cmds.items()
                if c["complete"] and (mc.field_rule == "resolved" or len(c["declared"]) == mc.n_targets)
            ]
            if done and self.complete_step < 0:
                self.complete_step = k
                self.field_success = (
                    set(self.cmds[done[0]]["declared"].tolist()) == truth and not self.collided
                )
            ended = bool(done)
        return ended or self.collided or k >= mc.k_max

    def outcome(self) -> dict:
        k, mc = self.step, self.mc
        found = self.found_step >= 0
        return {
            "mission": self.cfg.mission,
            "scenario": mc.name,
            "episode": self.cfg.episode,
            "policy": self.cfg.policy,
            "fusion": mc.fusion,
            "protocol": mc.protocol,
            "steps": k,
            "found": found,
            "collided": self.collided,
            "search_time": self.found_step if found else mc.k_max,
            "success": found and not self.collided,
            "exact": found and self.exact and not self.collided,
            "complete": self.complete_step >= 0,
            "field_time": self.complete_step if self.complete_step >= 0 else mc.k_max,
            "field_success": self.field_success,
            "dropped": self.counters.snapshot(),
            "completion": self.station.status(0),
        }

    def run(self) -> int:
        cfg, mc, m = self.cfg, self.mc, self.cfg.mission
        n = mc.n_vehicles
        with session(cfg.net, name="world") as s:
            pubs = {
                t: [
                    s.declare_publisher(
                        keys.vehicle_key(m, i, t), congestion_control=zenoh.CongestionControl.BLOCK
                    )
                    for i in range(n)
                ]
                for t in ("pose", "scan")
            }
            status = s.declare_publisher(
                keys.world_status(m), congestion_control=zenoh.CongestionControl.BLOCK
            )
            sub = s.declare_subscriber(keys.vehicle_key(m, "*", "cmd"), self.on_sample)
            live = s.liveliness().declare_subscriber(keys.alive(m), history=True, handler=self.on_alive)
            token = s.liveliness().declare_token(keys.alive(m, "world"))
            t0 = time.monotonic()
            while not self.alive.all() and time.monotonic() - t0 < cfg.start_timeout:
                time.sleep(0.05)
            if not self.alive.any():
                # nothing would move: no steps, no result (an earlier run's result stays its own)
                print(
                    f"world: no agent of mission {m} came up within {cfg.start_timeout:g} s; "
                    "no mission run, no result written",
                    flush=True,
                )
                return 1
            print(f"world: {int(self.alive.sum())}/{n} agents alive; mission {m} starts", flush=True)
            hit = np.zeros(n, dtype=bool)
            while True:
                started = time.monotonic()  # the step period counts from here, publishing included
                self._publish(pubs, hit)
                self._collect()
                if self.step % 10 == 0:
                    print(f"world: step {self.step}, {len(self.cmds)}/{n} commands", flush=True)
                self.seq += 1
                status.put(
                    codec.encode_status(
                        self.mid,
                        0,
                        self.seq,
                        self.step,
                        {"state": "running", "step": self.step, "completion": self.station.status(0)},
                    )
                )
                if self._check(hit):
                    break
                time.sleep(max(0.0, cfg.step_period - (time.monotonic() - started)))
                hit = self._move()
                self.step += 1
            out = self.outcome()
            # the truth is told once the mission is over (the ground station marks it)
            done = {"state": "done", **out, "targets": self.truth.targets.tolist()}
            for _ in range(3):  # the end must reach everyone: repeat it
                self.seq += 1
                body = {**done, "step": self.step}
                status.put(codec.encode_status(self.mid, 0, self.seq, self.step, body))
                time.sleep(0.05)
            del sub, live, token
        self._write(out)
        return 0 if out["success"] or (mc.protocol == "field" and out["field_success"]) else 3

    def _move(self) -> np.ndarray:
        mc = self.mc
        mask = allowed_mask(
            self.pos,
            self.head,
            mc.width,
            mc.height,
            mc.turn_limit,
            self.truth.obstacles if mc.safety_filter else None,
        )
        new, head = self.pos.copy(), self.head.copy()
        for v, c in self.cmds.items():
            a = int(nearest_allowed(np.array([c["heading"]]), mask[v : v + 1], self.head[v : v + 1])[0])
            new[v], head[v] = move(self.pos[v], np.array(a)), a
            self.goal[v] = c["goal"]
        hit = collisions(self.pos, new, self.truth.obstacles)
        self.pos, self.head = new, head
        self.traj.append(self.pos.copy())
        return hit

    def _write(self, out: dict) -> None:
        folder = Path(self.cfg.out)
        folder.mkdir(parents=True, exist_ok=True)
        log = {
            "outcome": out,
            "width": self.mc.width,
            "height": self.mc.height,
            "targets": self.truth.targets.tolist(),
            "obstacles": np.argwhere(self.truth.obstacles).tolist(),
            "trajectories": np.array(self.traj).tolist(),
            "station_belief": np.round(self.station.belief(0), 3)
            .reshape(self.mc.height, self.mc.width)
            .tolist(),
        }
        (folder / "episode.json").write_text(json.dumps(log))
        (folder / "result.json").write_text(json.dumps(out, indent=2))
        try:  # the picture needs matplotlib, which a runtime-only install (the boat image) lacks
            from sim_bridge.render import log_figure, save
        except ModuleNotFoundError as exc:
            print(
                f"world: no episode.png ({exc.name} not installed); episode.json has the tracks", flush=True
            )
            return
        save(log_figure(log), folder / "episode.png")


def main(cfg: SwarmConfig) -> int:
    return World(cfg).run()
