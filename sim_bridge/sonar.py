"""``usv-swarm sonar``: the simulated sonar of one boat, a sensor source beside a real autopilot.

It speaks the sensor contract of docs/protocol.md ("Sensors") as a real sonar or ATR process
does: it hears its boat's poses (``usv/<m>/<v>/pose``, published by the boat's bridge), and
for each new step ``k >= 1`` publishes the scan of that step at the pose's cell
(``usv/<m>/<v>/scan``). Its returns are drawn from the scenario episode's targets (the truth
the lock-step simulator draws, ``sim_bridge.homes.episode_truth``) under the mission's sensor
model, with a generator of its own per boat, and its obstacle bits are the episode's chart.
Until the boat's command for step ``k + 1`` is heard (``usv/<m>/<v>/cmd``) it repeats the scan
of step ``k`` once a second: an agent restarted after the scan went out needs it to go on.
It stops when the mission ends (a world's or a bridge's end, ``runtime.codec.mission_end``) or
on SIGTERM.
"""

from __future__ import annotations

import queue
import signal
import time

import numpy as np
import zenoh

from runtime import codec, keys
from runtime.codec import DecodeError, MsgType
from runtime.net import session
from runtime.observe import disc_cells
from runtime.swarm_config import SwarmConfig
from sim_bridge.homes import episode_truth
from sim_bridge.world_model import scan

REPEAT_S = 1.0
"""Seconds between repeats of a step's scan while the boat's next command has not come."""


class Sonar:
    """The simulated sonar of vehicle ``vehicle``: poses in, scans out."""

    def __init__(self, cfg: SwarmConfig, vehicle: int) -> None:
        self.cfg, self.me = cfg, vehicle
        self.mc = cfg.mission_config()
        if not 0 <= vehicle < self.mc.n_vehicles:
            raise ValueError(f"vehicle {vehicle} out of range for a swarm of {self.mc.n_vehicles}")
        self.mid = codec.mission_id(cfg.mission)
        self.truth = episode_truth(cfg)
        self.rng = np.random.default_rng([cfg.episode, vehicle, 7])
        self.disc_size = len(disc_cells(self.mc.obs.r_s)[0])
        self.inbox: queue.Queue = queue.Queue()
        self.scanned = 0  # the latest step scanned
        self.answered = 0  # the latest step the boat's command has left behind
        self.last: bytes | None = None
        self.sent_at = 0.0
        self.seq = 0
        self.scans = self.repeats = self.dropped = 0
        self.ended = ""

    def on_sample(self, sample: zenoh.Sample) -> None:
        self.inbox.put((str(sample.key_expr), sample.payload.to_bytes()))

    def scan_at(self, step: int, x: int, y: int) -> bytes:
        """The scan message of ``step`` at cell (x, y)."""
        mc = self.mc
        draws = self.rng.random(self.disc_size, dtype=np.float32)
        z, _, obst, _ = scan(self.truth, x, y, draws, mc.obs.r_s, mc.obs.r_o, mc.sensor)
        self.seq += 1
        return codec.encode_scan(self.mid, self.me, self.seq, step, x, y, mc.obs.r_s, mc.obs.r_o, z, obst)

    def handle(self, key: str, data: bytes, pub: zenoh.Publisher, now: float) -> None:
        try:
            msg = codec.decode_from(key, data, self.mid, (self.mc.height, self.mc.width), self.mc.n_vehicles)
        except DecodeError:
            self.dropped += 1
            return
        ended = codec.mission_end(key, msg)
        if ended is not None:
            self.ended = ended
        elif msg.vehicle != self.me:
            return
        elif msg.type == MsgType.POSE and msg.step > self.scanned and msg.step >= 1:
            self.last = self.scan_at(msg.step, msg.body["x"], msg.body["y"])
            self.scanned, self.sent_at = msg.step, now
            pub.put(self.last)
            self.scans += 1
        elif msg.type == MsgType.CMD:
            self.answered = max(self.answered, msg.step - 1)

    def run(self) -> int:
        cfg, m, me = self.cfg, self.cfg.mission, self.me
        stop = {"now": False}
        signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
        with session(cfg.net, name=f"sonar-{me}") as s:
            pub = s.declare_publisher(
                keys.vehicle_key(m, me, "scan"), congestion_control=zenoh.CongestionControl.BLOCK
            )
            subs = [s.declare_subscriber(keys.vehicle_key(m, me, t), self.on_sample) for t in ("pose", "cmd")]
            subs += [
                s.declare_subscriber(keys.vehicle_key(m, "*", "bridge"), self.on_sample),
                s.declare_subscriber(keys.world_status(m), self.on_sample),
            ]
            print(f"sonar {me}: up; scanning at each step of boat {me}", flush=True)
            while not (self.ended or stop["now"]):
                try:
                    key, data = self.inbox.get(timeout=0.05)
                    self.handle(key, data, pub, time.monotonic())
                except queue.Empty:
                    pass
                now = time.monotonic()
                if self.last is not None and self.answered < self.scanned and now - self.sent_at > REPEAT_S:
                    pub.put(self.last)
                    self.sent_at = now
                    self.repeats += 1
            del subs
        print(
            f"sonar {me}: {self.ended or 'stopped'} at step {self.scanned}; {self.scans} scans, "
            f"{self.repeats} repeats, {self.dropped} messages dropped",
            flush=True,
        )
        return 0


def main(cfg: SwarmConfig, vehicle: int) -> int:
    return Sonar(cfg, vehicle).run()
