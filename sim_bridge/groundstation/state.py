"""What the ground station knows of the swarm, built from the messages it hears.

Every message is decoded with ``runtime.codec`` against the mission, the map shape and the
swarm size; whatever fails is dropped and counted, by reason, against the vehicle whose key it
came on (``world`` for the world's). Zenoh delivers samples on its own threads and the web
server reads from another, so every public method takes the one lock.

The fused map is the field protocol's station map: every vehicle's own observation counts
summed (evidence fusion, exact: each agent publishes its own counts), or, under consensus
fusion, the mean of the vehicles' log-odds maps. Searched cells are those with at least one
observation; undecided cells are those with ``|T|`` below the decision threshold (unseen cells
included); the declared cells are the union of the cells the vehicles declare in their latest
commands (what the world checks). A vehicle's link state comes from its liveliness token:
``alive`` while it is held, ``lost`` once it has gone, ``unknown`` before it was ever seen.
"""

from __future__ import annotations

import base64
import functools
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from runtime import codec, keys
from runtime.belief import from_counts, probability
from runtime.codec import DecodeError, MsgType
from runtime.completion import declared as test_declared
from runtime.completion import is_complete, need, probability_of, sums
from runtime.mapstate import HeldMap, take_map
from runtime.net import Counters
from runtime.swarm_config import SwarmConfig
from sim_bridge.mavlink.geo import mission_geo

NEEDED_P = 1e-3
"""An open cell is shown as still needed while its posterior of a target is at least this."""
NEEDED_MAX = 400
"""At most this many needed cells go to the page, the most likely first."""
TRACK_POINTS = 2000
"""Poses kept per vehicle for its track (a mission is at most a few hundred steps)."""


@dataclass
class VehicleView(HeldMap):
    """One vehicle as the station sees it: its map stream (``HeldMap``), pose, status."""

    pose: tuple[int, int, int] | None = None
    pose_step: int = -1
    collided: bool = False
    track: deque = field(default_factory=lambda: deque(maxlen=TRACK_POINTS))
    alive: bool | None = None
    lost: bool = False  # its token vanished while the mission ran (not at its end)
    heard: float | None = None  # monotonic time of its own last message (map, cmd, status, bridge)
    declared: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    status: dict | None = None
    bridge: dict | None = None
    counters: Counters = field(default_factory=Counters)


class StationState:
    """The station's view of one mission; feed it with :meth:`handle` and :meth:`liveliness`,
    read it with :meth:`snapshot`."""

    def __init__(self, cfg: SwarmConfig, clock=time.monotonic, wall=time.time) -> None:
        self.cfg, self.mc = cfg, cfg.mission_config()
        self.clock, self.wall = clock, wall
        self.mid = codec.mission_id(cfg.mission)
        self.shape = (self.mc.height, self.mc.width)
        self.n = self.mc.n_vehicles
        self.evidence = self.mc.fusion == "evidence"
        self.thr = np.float32(self.mc.sensor.threshold)
        self.geo = mission_geo(cfg.bridge, self.mc)
        self.vehicles = [VehicleView() for _ in range(self.n)]
        self.world = {"alive": None, "state": "waiting", "step": -1, "outcome": None, "targets": None}
        self.world_counters = Counters()
        self.started: float | None = None
        self.ended: float | None = None
        self.event_t = 0.0  # wall time of the newest message that changed the view
        self.stale: set[int] = set()  # vehicles whose delta found no map under it
        self._lock = threading.Lock()
        self._went_stale = threading.Condition(self._lock)
        self._map_version, self._map_cache = 0, (-1, {})
        self.risk_history: deque = deque(maxlen=4096)  # (step, P false, P missed), one per new step

    # ------------------------------------------------------------ input
    def handle(self, key: str, data: bytes) -> None:
        """One sample from ``usv/<m>/...``; never raises for bad bytes."""
        src = keys.parse_vehicle(key)
        with self._lock:
            owner = self.vehicles[src].counters if src is not None and src < self.n else self.world_counters
            owner.received += 1
            try:
                msg = codec.decode_from(key, data, self.mid, self.shape, self.n)
                self._apply(key, src, msg)
            except DecodeError as exc:
                owner.drop(exc.reason)
                if exc.reason == "gap" and src is not None:
                    self.stale.add(src)
                    self._went_stale.notify_all()
                return
            self.event_t = self.wall()

    def take_stale(self, wait: float = 0.0) -> list[int]:
        """The vehicles whose map the station lost track of since the last call (a delta with no
        map under it): their keyframe is worth asking for rather than waiting for. With none,
        waits up to ``wait`` seconds for one."""
        with self._went_stale:
            if not self.stale and wait > 0:
                self._went_stale.wait(wait)
            out = sorted(self.stale)
            self.stale.clear()
        return out

    def liveliness(self, key: str, alive: bool) -> None:
        """A liveliness token appeared (``alive``) or vanished."""
        with self._lock:
            if key == keys.alive(self.cfg.mission, "world"):
                self.world["alive"] = alive
            else:
                v = keys.parse_vehicle(key)
                if v is None or v >= self.n:
                    return
                self.vehicles[v].alive = alive
                self.vehicles[v].lost = not alive and self.world["state"] != "done"
            self.event_t = self.wall()

    def _apply(self, key: str, src: int | None, msg: codec.Message) -> None:
        if msg.type == MsgType.STATUS and key == keys.world_status(self.cfg.mission):
            self._world_status(msg)
            return
        if src is None or src != msg.vehicle:
            raise DecodeError("vehicle")
        v, now = self.vehicles[src], self.clock()
        if msg.type == MsgType.POSE:  # from the world or the vehicle's bridge
            if msg.step < v.pose_step:
                raise DecodeError("sequence")
            body = msg.body
            if not (0 <= body["x"] < self.mc.width and 0 <= body["y"] < self.mc.height):
                raise DecodeError("payload", "pose outside the area")
            if msg.step > v.pose_step or not v.track:
                v.track.append((body["x"], body["y"]))
            v.pose, v.pose_step, v.collided = (
                (body["x"], body["y"], body["heading"]),
                msg.step,
                body["collided"],
            )
            if self.started is None:
                self.started = now
            return
        v.heard = now
        if msg.type in (MsgType.MAP_KEY, MsgType.MAP_DELTA):
            take_map(v, msg, self.mc.width, self.evidence)
            self._map_version += 1
        elif msg.type == MsgType.CMD:
            v.declared = msg.body["declared"]
        elif msg.type == MsgType.STATUS:
            if key.endswith("/bridge"):
                v.bridge = msg.body
                if codec.mission_end(key, msg) is not None:  # a bridge ended the mission
                    self._world_status(msg)
            else:
                v.status = msg.body

    def _world_status(self, msg: codec.Message) -> None:
        b, now = msg.body, self.clock()
        if self.started is None:
            self.started = now
        self.world["step"] = max(self.world["step"], msg.step)
        self.world["state"] = str(b.get("state", "running"))
        if self.world["state"] == "done":
            self.ended = self.ended or now
            self.world["outcome"] = {k: v for k, v in b.items() if k not in ("state", "targets")}
            t = b.get("targets")
            if isinstance(t, list):
                self.world["targets"] = [[int(c) for c in xy][:2] for xy in t if isinstance(xy, list)]

    def _link(self, v) -> str:
        """unknown, alive, lost; and finished, for a vehicle whose token went with the mission's
        end (its process exits then: it is not lost)."""
        if v.alive is None:
            return "unknown"
        return "alive" if v.alive else "lost" if v.lost or self.world["state"] != "done" else "finished"

    # ----------------------------------------------------------- output
    def fused(self) -> tuple[np.ndarray, np.ndarray]:
        """The fused log-odds map (H, W) and which cells have been looked at."""
        with self._lock:  # deltas change the held maps in place: add them up under the lock
            held = [v.evidence() if self.evidence else v.logodds for v in self.vehicles]
            maps = [m for m in held if m is not None]
            if not maps:
                return np.zeros(self.shape, dtype=np.float32), np.zeros(self.shape, dtype=bool)
            total = np.sum(maps, axis=0) if self.evidence else np.mean(maps, axis=0).astype(np.float32)
        if self.evidence:
            return from_counts(total[0], total[1], self.mc.sensor), total.sum(0) > 0
        return total, total != 0

    def _map_view(self) -> dict:
        version = self._map_version
        if self._map_cache[0] != version:
            t, seen = self.fused()
            # one byte per cell: 0 unseen, else 1 + P(target) in 254 steps
            level = np.where(seen, 1 + np.rint(probability(t) * 254), 0).astype(np.uint8)
            self._map_cache = (
                version,
                {
                    "map": base64.b64encode(level.tobytes()).decode(),
                    "searched": float(seen.mean()),
                    "undecided": int((np.abs(t) < self.thr).sum()),
                    "completion": self._completion(t.ravel()),
                },
            )
        return self._map_cache[1]

    def _completion(self, t: np.ndarray) -> dict:
        """The completion test on the station's fused map (runtime.completion): the two error
        probabilities against their budgets, the cells the test declares, and the open cells
        that still carry at least ``NEEDED_P`` of a target (most likely first, at most
        ``NEEDED_MAX``): what the boats still have to look at."""
        c = self.mc.completion
        t, water = np.ravel(t), self.mc.water.ravel()  # a chart's land is no part of the test
        prior = None if c.prior_map is None else c.prior_map.ravel()
        false_sum, missed_sum = sums(t[water], c, None if prior is None else prior[water])
        p_false, p_missed = float(probability_of(false_sum)), float(probability_of(missed_sum))
        n = np.where(water, need(t, c, prior), 0.0)
        needed = np.flatnonzero(n >= NEEDED_P)
        needed = needed[np.argsort(-n[needed], kind="stable")][:NEEDED_MAX]
        step = max([self.world["step"]] + [v.pose_step for v in self.vehicles])
        if not self.risk_history or self.risk_history[-1][0] < step:
            self.risk_history.append((step, p_false, p_missed))
        return {
            "max_false": c.max_false,
            "max_missed": c.max_missed,
            "p_false": p_false,
            "p_missed": p_missed,
            "complete": bool(is_complete(false_sum, missed_sum, c)),
            "declared": np.flatnonzero(test_declared(t, c, prior) & water).tolist(),
            "needed": needed.tolist(),
            "open": int((n > 0).sum()),
            "history": [list(h) for h in self.risk_history],
        }

    def snapshot(self) -> dict:
        """Everything the page shows, as plain JSON types."""
        view = self._map_view()
        now = self.clock()
        with self._lock:
            declared = sorted(set().union(*(v.declared.tolist() for v in self.vehicles)))
            vehicles = [self._vehicle(i, v, now) for i, v in enumerate(self.vehicles)]
            w = dict(self.world)
            step = w["step"] if w["step"] >= 0 else max(v.pose_step for v in self.vehicles)
            elapsed = None if self.started is None else (self.ended or now) - self.started
            station = {
                "received": self.world_counters.received + sum(v.counters.received for v in self.vehicles),
                "dropped": self._dropped_total(),
            }
            event_t = self.event_t
        mc = self.mc
        return {
            "t": self.wall(),
            "event_t": event_t,
            "mission": self.cfg.mission,
            "scenario": mc.name,
            "fusion": mc.fusion,
            "protocol": mc.protocol,
            "width": mc.width,
            "height": mc.height,
            "n": self.n,
            "world": {"alive": w["alive"], "state": w["state"]},
            "progress": {
                "step": step,
                "k_max": mc.k_max,
                "searched": view["searched"],
                "undecided": view["undecided"],
                "declared": len(declared),
                "elapsed": elapsed,
                "outcome": w["outcome"],
            },
            "completion": view["completion"],
            "map": view["map"],
            "chart": self._chart_view,
            "declared": declared,
            "targets": w["targets"],
            "vehicles": vehicles,
            "station": station,
        }

    @functools.cached_property
    def _chart_view(self) -> dict:
        """What the page draws of the chart, once: the cells that are not water (a chart's land
        and the water outside its area; none on a rectangle), the cell size for a scale bar,
        the grid's bearing for a north arrow, and lat/lon at the grid's corners and edge
        midpoints for ticks."""
        mc, g = self.mc, self.geo
        w, h = mc.width - 1, mc.height - 1
        ticks = [(x, y) for x in (0, w / 2, w) for y in (0, h / 2, h) if (x, y) != (w / 2, h / 2)]
        return {
            "land": base64.b64encode(np.packbits(~mc.water.ravel()).tobytes()).decode(),
            "cell_m": g.cell_m,
            "bearing_deg": g.bearing_deg,
            "ticks": [[x, y, *g.to_latlon(x, y)] for x, y in ticks],
        }

    def _dropped_total(self) -> dict[str, int]:
        out = dict(self.world_counters.dropped)
        for v in self.vehicles:
            for r, c in v.counters.dropped.items():
                out[r] = out.get(r, 0) + c
        return out

    def _vehicle(self, i: int, v: VehicleView, now: float) -> dict:
        x, y, h = v.pose if v.pose is not None else (None, None, None)
        bridge, latlon = None, None
        if v.bridge is not None:
            reported = v.bridge
            bridge = {k: reported.get(k) for k in ("link", "mode", "armed", "holding", "step")}
            lat, lon = reported.get("lat"), reported.get("lon")
            if isinstance(lat, int | float) and isinstance(lon, int | float):
                latlon = [float(lat), float(lon)]
            elif x is not None:  # a bridge that reports no fix: the centre of its cell
                latlon = list(self.geo.to_latlon(x, y))
        agent_dropped = (v.status or {}).get("dropped", {})
        return {
            "id": i,
            "x": x,
            "y": y,
            "heading": h,
            "step": v.pose_step,
            "collided": v.collided,
            "track": [list(p) for p in v.track],
            "map_step": v.map_step,
            "link": self._link(v),
            "age": None if v.heard is None else now - v.heard,
            "received": v.counters.received,
            "dropped": dict(v.counters.dropped),
            "agent_dropped": agent_dropped if isinstance(agent_dropped, dict) else {},
            "policy": (v.status or {}).get("policy"),
            "declared": int(v.declared.size),
            "bridge": bridge,
            "latlon": latlon,
        }
