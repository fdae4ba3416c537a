"""``usv-swarm bridge``: one vehicle's agent <-> an ArduPilot Rover (boat) autopilot, real or SITL.

The bridge stands where the simulated world stands for its vehicle. It brings the autopilot up
(``bringup``: a position fix, then GUIDED and armed, held, on a bounded and logged schedule),
takes the boat's starting cell from its real position, and then

* publishes a pose (``usv/<m>/<v>/pose``) for every GLOBAL_POSITION_INT the autopilot sends (with
  a fix): the step and the step's cell while the boat sails, the cell it drifts into while it
  holds, so a holding boat is still seen and a restarted agent finds its boat;
* counts a step as reached within ``acceptance_m`` of the target cell's centre and publishes the
  step's pose; the boat's sensor source (a real sonar's process, or ``usv-swarm sonar`` on SITL;
  docs/protocol.md, "Sensors") answers it with the step's scan. The next command is then sent
  while the boat is still moving (look-ahead), so it does not stop at every cell;
* turns each agent command (``usv/<m>/<v>/cmd``) into the next cell's centre, checks it against
  the area and the chart's obstacles (geofence) and sends it as SET_POSITION_TARGET_GLOBAL_INT;
  in ``mission`` mode it uploads the vehicle's whole lawnmower plan and lets it fly in AUTO;
* commands HOLD when its agent has not answered a step for ``agent_silence_s``, and GUIDED
  again when the agent speaks; keeps retrying a lost link, publishing the link state;
* ends the mission by itself (``ending``: the field rule on every vehicle's scans, ``k_max``, a
  time limit) or on a world's / another bridge's ``done``, leaves the boat in ``end_mode`` and
  exits 0.

It flies the boat and nothing else: it draws no scan and knows no target, only the mission's
chart (``runtime.mission.charted_obstacles``). It never dies of a malformed or unexpected
message. Its status (``usv/<m>/<v>/bridge``, JSON, once a second) is docs/protocol.md's.
"""

from __future__ import annotations

import json
import queue
import signal
import sys
import time

import numpy as np
import zenoh

from runtime import codec, keys
from runtime.codec import DecodeError, MsgType
from runtime.grid import move
from runtime.mission import charted_obstacles
from runtime.net import session
from runtime.swarm_config import SwarmConfig
from sim_bridge.mavlink.bringup import Keeper, bring_up
from sim_bridge.mavlink.ending import MissionEnd
from sim_bridge.mavlink.geo import mission_geo
from sim_bridge.mavlink.link import Link, mode_name
from sim_bridge.mavlink.mission import upload
from sim_bridge.mavlink.safety import area_polygon, arm_safely, stand_down


class Bridge:
    def __init__(self, cfg: SwarmConfig, vehicle: int, url: str) -> None:
        self.cfg, self.me = cfg, vehicle
        st = self.settings = cfg.bridge  # BridgeConfig
        self.mc = cfg.mission_config()
        if not 0 <= vehicle < self.mc.n_vehicles:
            raise ValueError(f"vehicle {vehicle} out of range for a swarm of {self.mc.n_vehicles}")
        self.geo = mission_geo(st, self.mc)
        target_sys = st.target_system or vehicle + 1
        self.link = Link(
            url, st.sysid or target_sys, st.compid, target_sys, st.ready_timeout_s, st.retry_s, self.log
        )
        self.keeper = Keeper(self.link, self.settings.retry_s, self.log)
        self.mid = codec.mission_id(cfg.mission)
        self.obstacles = charted_obstacles(self.mc, cfg.episode)  # fenced off like the area's edge
        self.ending = MissionEnd(self.mc, self.settings.time_limit_s)
        self.inbox: queue.Queue = queue.Queue()
        self.step, self.seq, self.cell, self.heading = 0, 0, None, 0
        self.goal: codec.Goal | None = None
        self.target: tuple[int, int] | None = None
        self.sent_at = 0.0
        self.step_at = self.cmd_at = self.pose_at = time.monotonic()
        self.started = 0.0
        self.holding = False
        self.link_state = "starting"
        self.done = False
        self.end_reason = ""
        self.state = "running"  # in its status: running, done, or left (stopped before the end)
        self.starts: dict[int, int] = {}  # vehicle -> start x, for mission mode's strip ranks
        self.positions_seen = 0
        self.waypoints = 0  # mission mode: waypoints uploaded (1..N)
        self.timing: dict[str, float] = {}
        self.stats = dict.fromkeys(
            ("targets_sent", "refused_outside", "holds", "link_lost", "dropped", "poses"), 0
        )

    def log(self, text: str) -> None:
        print(f"bridge {self.me}: {text}", file=sys.stderr, flush=True)

    # ------------------------------------------------------------- safety
    def inside(self, cell: tuple[int, int]) -> bool:
        """The geofence: only cells of the mission area, never a charted obstacle."""
        x, y = cell
        return 0 <= x < self.mc.width and 0 <= y < self.mc.height and not self.obstacles[y, x]

    def aim(self, cell: tuple[int, int]) -> tuple[int, int]:
        """The cell the autopilot steers for: ``lead_cells`` beyond the target along the heading
        while those are in the area, so the boat passes through its target at speed instead of
        slowing down for it (look-ahead); the target itself at the edge of the area."""
        aim = cell
        for _ in range(self.settings.lead_cells):
            nxt = move(np.array(aim), np.array(self.heading))
            if not self.inside((int(nxt[0]), int(nxt[1]))):
                break
            aim = (int(nxt[0]), int(nxt[1]))
        return aim

    def send_target(self, cell: tuple[int, int], now: float) -> bool:
        """Steer for ``cell`` (through ``aim``); False, and counted, when the geofence refuses it."""
        if not self.inside(cell):
            self.stats["refused_outside"] += 1
            return False
        self.link.goto(*self.geo.to_latlon(*self.aim(cell)))
        self.sent_at = now
        return True

    def reached(self, pos: dict, cell: tuple[int, int]) -> bool:
        """The boat is in its target cell: within ``acceptance_m`` of the centre, or inside the
        cell's square (a boat steering beyond it may pass off-centre)."""
        near = self.geo.distance_m(pos["lat"], pos["lon"], *cell) <= self.settings.acceptance_m
        return near or self.geo.to_cell(pos["lat"], pos["lon"]) == cell

    # ------------------------------------------------------------ messages
    def on_sample(self, sample: zenoh.Sample) -> None:
        self.inbox.put((str(sample.key_expr), sample.payload.to_bytes()))

    def _drain(self, now: float) -> None:
        while True:
            try:
                key, data = self.inbox.get_nowait()
            except queue.Empty:
                return
            try:
                msg = codec.decode_from(
                    key, data, self.mid, (self.mc.height, self.mc.width), self.mc.n_vehicles
                )
            except DecodeError:
                self.stats["dropped"] += 1
                continue
            src = keys.parse_vehicle(key)
            ended = codec.mission_end(key, msg)
            if ended is not None:
                if not self.done and src != self.me:
                    self.done, self.end_reason = True, ended
            elif msg.type == MsgType.SCAN and src == msg.vehicle:
                self.ending.add(src, msg.step, msg.body["x"], msg.body["y"], msg.body["z"])
            elif msg.type == MsgType.STATUS and key.endswith("/bridge") and src == msg.vehicle:
                cell = msg.body.get("cell")
                if isinstance(cell, list) and len(cell) == 2 and src is not None:
                    self.starts.setdefault(src, cell)
            elif msg.type == MsgType.CMD and msg.vehicle == self.me and self.cell:
                if self.step == 0 and msg.step > 1:
                    # a restarted bridge: its agent is at step msg.step - 1 (it sends its latest
                    # command again while no step comes), and the mission goes on from there
                    self.log(
                        f"resuming the mission at step {msg.step - 1}, its agent's, from cell {self.cell}"
                    )
                    self.step = msg.step - 1
                if msg.step == self.step + 1:  # the next cell: the boat's, one move along the heading
                    nxt = move(np.array(self.cell), np.array(msg.body["heading"]))
                    self.target, self.heading = (int(nxt[0]), int(nxt[1])), msg.body["heading"]
                    self.goal = msg.body["goal"]  # relayed in the poses, as the world does
                    self.sent_at, self.cmd_at = 0.0, now

    def pose(self, pubs: dict) -> None:
        """The boat's pose now: the step's cell, or while holding the cell it has drifted into."""
        pos = self.link.position
        if self.holding and pos is not None:
            c = self.geo.to_cell(pos["lat"], pos["lon"])
            if self.inside(c):
                self.cell = c
        x, y = self.cell
        self.seq += 1
        pubs["pose"].put(
            codec.encode_pose(self.mid, self.me, self.seq, self.step, x, y, self.heading, False, self.goal)
        )
        self.stats["poses"] += 1

    def reach(self, pubs: dict, now: float) -> None:
        """The step is reached: its pose (the boat's sensor source answers it with the scan)."""
        self.step_at = now
        self.pose(pubs)

    def status(self, pubs: dict) -> None:
        link = self.link
        self.seq += 1
        pos = self.link.position or {}
        body = {
            "link": self.link_state,
            "step": self.step,
            "holding": self.holding,
            "mode": mode_name(link.custom_mode),
            "armed": link.armed,
            "fix": link.fix,
            "last_error": link.last_error,
            "lat": pos.get("lat"),
            "lon": pos.get("lon"),
            "malformed": link.malformed,
            "console_bytes": link.console_bytes,
            "completion": self.ending.completion(),
            "ended": self.end_reason,
            "state": self.state,
            "cell": list(self.cell) if self.cell else None,
            **self.timing,
            **self.stats,
        }
        pubs["status"].put(codec.encode_status(self.mid, self.me, self.seq, self.step, body))

    # --------------------------------------------------------------- loop
    def fly_mission(self, cells: list[tuple[int, int]]) -> bool:
        """Mission-upload mode: the planned cells (geofenced) as waypoints 1..N, then AUTO."""
        safe = [c for c in cells if self.inside(c)]
        self.waypoints = len(safe)
        self.stats["refused_outside"] += len(cells) - len(safe)
        pos = self.link.position
        ok = upload(self.link, (pos["lat"], pos["lon"]), [self.geo.to_latlon(*c) for c in safe])
        return ok and self.link.set_mode(
            "AUTO",
            timeout=self.settings.arm_timeout_s,
            tries=int(self.settings.arm_timeout_s / self.settings.retry_s) or 1,
        )

    def plan(self) -> list[tuple[int, int]]:
        """Mission mode: this vehicle's whole lawnmower plan among the swarm's start cells (the
        bridges' first poses, as the agents plan it: ``runtime.policies.lawnmower.vehicle_plan``)."""
        from runtime.policies.lawnmower import vehicle_plan

        missing = [v for v in range(self.mc.n_vehicles) if v not in self.starts]
        if missing:
            self.log(f"no start heard from vehicles {missing}; ranking them by index")
        shape = (self.mc.width, self.mc.height)
        return vehicle_plan(
            self.me, self.mc.n_vehicles, self.cell, self.starts, shape, self.mc.obs.r_s, self.mc.water
        )

    def run(self) -> int:
        cfg, m, me = self.cfg, self.cfg.mission, self.me
        stop = {"now": False}
        signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
        guided, st = self.settings.mode == "guided", self.settings
        fence = area_polygon(self.geo, self.mc, st.fence_buffer_m)
        prepare = (
            (
                lambda: arm_safely(
                    self.link,
                    fence,
                    st.fence_action,
                    st.failsafe_s,
                    st.failsafe_action,
                    self.link.sysid,
                    self.log,
                )
            )
            if st.fence
            else None
        )
        self.timing = {
            k: round(v, 2)
            for k, v in bring_up(
                self.link,
                "GUIDED" if guided else "HOLD",
                st.arm,
                st.ready_timeout_s,
                st.arm_timeout_s,
                st.retry_s,
                st.position_hz,
                self.log,
                prepare,
            ).items()
        }
        self.link_state = "ok"
        with session(cfg.net, name=f"bridge-{me}") as s:
            pubs = {
                t: s.declare_publisher(
                    keys.vehicle_key(m, me, t), congestion_control=zenoh.CongestionControl.BLOCK
                )
                for t in ("pose", "bridge")
            }
            pubs["status"] = pubs.pop("bridge")
            subs = [
                s.declare_subscriber(keys.vehicle_key(m, me, "cmd"), self.on_sample),
                s.declare_subscriber(keys.vehicle_key(m, "*", "scan"), self.on_sample),
                s.declare_subscriber(keys.vehicle_key(m, "*", "bridge"), self.on_sample),
                s.declare_subscriber(keys.world_status(m), self.on_sample),
            ]
            p = self.link.position
            cx, cy = self.geo.to_cell(p["lat"], p["lon"])
            self.cell = (min(max(cx, 0), self.mc.width - 1), min(max(cy, 0), self.mc.height - 1))
            if p["hdg"] is not None:  # the boat's own heading, so the turn limit starts from it
                self.heading = self.geo.heading_of(p["hdg"])
            self.log(f"starts in cell {self.cell} (from its position {p['lat']:.7f}, {p['lon']:.7f})")
            self._await_swarm(pubs)
            self.started = time.monotonic()
            self.reach(pubs, self.started)
            if not guided and not self.fly_mission(self.plan()):
                raise RuntimeError(
                    f"mission upload or AUTO refused: {self.link.last_error or 'no reason given'}"
                )
            self.positions_seen = self.link.positions
            last_status = 0.0
            while not (self.done or stop["now"]):
                now = time.monotonic()
                self.link.heartbeat(now)
                self.link.poll(0.01)
                self._drain(now)
                ok = self.link.link_ok(now, self.settings.link_timeout_s)
                if ok != (self.link_state == "ok"):
                    self.link_state = "ok" if ok else "lost"
                    self.stats["link_lost"] += not ok
                    self.log(f"link {self.link_state}")
                    self.sent_at = 0.0  # resend the target once it is back
                    self.status(pubs)
                if guided:
                    self._follow_agent(pubs, now, ok)
                else:
                    self._follow_mission(pubs, now)
                # every new position is a pose, at most position_hz a wall second (SITL at speedup
                # 10 sends ten times the rate it was asked for)
                if (
                    self.link.positions != self.positions_seen
                    and now - self.pose_at >= 1.0 / self.settings.position_hz
                ):
                    self.positions_seen, self.pose_at = self.link.positions, now
                    self.pose(pubs)
                reason = self.ending.reason(self.step, now - self.started)
                if not guided and not reason and self.waypoints and self.link.item_reached >= self.waypoints:
                    reason = "plan flown"  # the autopilot reached the last waypoint: nothing more to fly
                if reason and not self.done:
                    self.done, self.end_reason = True, reason
                    for _ in range(3):  # the end must reach everyone: repeat it
                        self.seq += 1
                        pubs["status"].put(
                            codec.encode_status(
                                self.mid,
                                me,
                                self.seq,
                                self.step,
                                {
                                    "state": "done",
                                    "reason": reason,
                                    "by": f"bridge {me}",
                                    "completion": self.ending.completion(),
                                },
                            )
                        )
                        time.sleep(0.05)
                if now - last_status > 1.0:
                    self.status(pubs)
                    last_status = now
            self.log(
                f"mission over ({self.end_reason or 'stopped'}) at step {self.step}; leaving the boat in {self.settings.end_mode}"
            )
            self._leave(self.settings.end_mode)
            if self.settings.fence:
                stand_down(self.link, self.log)
            # stopped before the end: the boat has left the mission, and its agent leaves the
            # swarm (its token goes, the others take its strip) until a bridge flies it again
            self.state = "done" if self.done else "left"
            for _ in range(3):
                self.status(pubs)
                time.sleep(0.05)
            del subs
        print(
            f"bridge {me}: done at step {self.step}; {self.stats}, malformed MAVLink {self.link.malformed} "
            f"(console text {self.link.console_bytes} bytes); "
            f"station map after {self.ending.scans} scans: {json.dumps(self.ending.completion())}",
            flush=True,
        )
        return 0

    def _await_swarm(self, pubs: dict) -> None:
        """The start line: every bridge of the swarm up (its status with its start cell heard),
        at most ``start_timeout``, so that the agents' first plans (the lawnmower's strip ranks)
        see every boat's start and not only the boats whose autopilots warmed up first. The
        status goes out five times a second meanwhile; no pose yet (a pose starts the agent)."""
        deadline = time.monotonic() + self.cfg.start_timeout
        last = 0.0
        while len(self.starts) < self.mc.n_vehicles and time.monotonic() < deadline:
            now = time.monotonic()
            self.link.heartbeat(now)
            self.link.poll(0.02)
            self._drain(now)
            if now - last > 0.2:
                self.status(pubs)
                last = now
        missing = sorted(set(range(self.mc.n_vehicles)) - set(self.starts))
        if missing:
            self.log(f"starting without bridges {missing} after {self.cfg.start_timeout:.0f} s")
        for _ in range(3):  # the last to arrive: make sure the others hear it before its poses
            self.status(pubs)
            time.sleep(0.1)

    def _leave(self, mode: str, timeout: float = 5.0) -> None:
        """End of the mission: ask for ``mode`` until it holds (at most ``timeout``)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not self.keeper.tick(mode, False, time.monotonic()):
            self.link.heartbeat(time.monotonic())
            self.link.poll(0.05)
        if not self.link.held(mode):
            self.log(
                f"the autopilot did not hold {mode} within {timeout:.0f} s: {self.link.last_error or 'no reason given'}"
            )

    def _follow_agent(self, pubs: dict, now: float, link_ok: bool) -> None:
        if self.target is not None:
            if self.holding:  # the agent spoke again
                self.holding = False
                self.log(f"agent back at step {self.step + 1}; GUIDED again")
            if link_ok:
                self.keeper.tick("GUIDED", self.settings.arm, now)
            if link_ok and now - self.sent_at > 1.0:  # send, and resend once a second
                if not self.send_target(self.target, now):
                    self.target = None  # refused by the geofence: wait for another command
                    return
                self.stats["targets_sent"] += 1
            pos = self.link.position
            if pos and self.reached(pos, self.target):
                self.cell, self.target = self.target, None
                self.step += 1
                self.reach(pubs, now)
        elif self.holding:
            if link_ok:
                self.keeper.tick("HOLD", False, now)
        elif now - max(self.step_at, self.cmd_at) > self.settings.agent_silence_s:
            self.holding = True
            self.stats["holds"] += 1
            self.log(f"no command for step {self.step + 1} in {self.settings.agent_silence_s:.1f} s; HOLD")
            self.keeper.tick("HOLD", False, now)
        elif link_ok:
            self.keeper.tick("GUIDED", self.settings.arm, now)

    def _follow_mission(self, pubs: dict, now: float) -> None:
        pos = self.link.position
        if not pos:
            return
        cx, cy = self.geo.to_cell(pos["lat"], pos["lon"])
        if (cx, cy) != self.cell and 0 <= cx < self.mc.width and 0 <= cy < self.mc.height:
            course = np.degrees(np.arctan2(pos["vy"], pos["vx"])) if pos["hdg"] is None else pos["hdg"]
            self.heading = self.geo.heading_of(float(course))
            self.cell = (cx, cy)
            self.step += 1
            self.reach(pubs, now)


def main(cfg: SwarmConfig, vehicle: int, url: str) -> int:
    return Bridge(cfg, vehicle, url).run()
