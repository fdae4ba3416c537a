"""A swarm on real ArduPilot Rover SITL boats, as docs/sitl.md runs it: one SITL per boat
(``start.sh`` from the SITL folder, cold), a Zenoh router, one ``usv-swarm bridge`` and one
``usv-swarm agent`` per boat, and a watcher per boat on the autopilot's SERIAL1 recording what
the autopilot itself reports (modes, armed state, the position target it holds, its position).

The SITL folder is ``$USV_SITL_DIR`` or ``<repo>/../shared/sitl``. Instance numbers are chosen
so that every port an instance opens (tcp 5760/5762/5763 + 10 I, udp 5501 + 10 I) is free.
Used by tests/e2e/test_sitl.py (correctness) and bench/sitl_bench.py (the figures).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink import mavutil

from runtime import codec, keys
from runtime.net import session
from runtime.swarm_config import BridgeConfig, NetConfig, SwarmConfig
from sim_bridge.homes import episode_truth, home_loc, homes
from sim_bridge.mavlink.geo import Geo, mission_geo
from sim_bridge.swarm import free_port, stop, wait_listening

ROOT = Path(__file__).resolve().parents[2]
CMD = [sys.executable, "-m", "usv_swarm"]
mav = mavutil.mavlink
MODES = {n: k for k, n in mavutil.mode_mapping_bynumber(mav.MAV_TYPE_SURFACE_BOAT).items()}


def sitl_dir() -> Path | None:
    """The SITL bundle (``start.sh`` and ``bin/ardurover``), or None where there is none."""
    d = Path(os.environ.get("USV_SITL_DIR", ROOT.parent / "shared" / "sitl"))
    return d if (d / "start.sh").is_file() and (d / "bin" / "ardurover").is_file() else None


def _free(port: int, kind: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def free_instances(n: int, first: int = 20) -> list[int]:
    """``n`` SITL instance numbers whose ports are all free now."""
    out, i = [], first
    while len(out) < n and i < 600:
        tcp = [5760 + 10 * i, 5762 + 10 * i, 5763 + 10 * i]
        if all(_free(p, socket.SOCK_STREAM) for p in tcp) and _free(5501 + 10 * i, socket.SOCK_DGRAM):
            out.append(i)
        i += 1
    return out


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is gone for our purposes
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


@dataclass
class Sitl:
    """One SITL instance started by ``start.sh`` in the background: ardurover and its keeper."""

    instance: int
    pid: int
    keeper: int
    workdir: Path

    @property
    def serial0(self) -> str:
        return f"tcp:127.0.0.1:{5760 + 10 * self.instance}"

    @property
    def serial1(self) -> str:
        return f"tcp:127.0.0.1:{5762 + 10 * self.instance}"

    @classmethod
    def start(
        cls,
        folder: Path,
        instance: int,
        speedup: int,
        home: tuple[float, float, float],
        sysid: int,
        workdir: Path,
    ) -> Sitl:
        env = {**os.environ, "HOME_LOC": home_loc(home), "SYSID": str(sysid), "SITL_WORKDIR": str(workdir)}
        out = subprocess.run(
            [str(folder / "start.sh"), str(instance), str(speedup)],
            env=env,
            capture_output=True,
            text=True,
            timeout=30,
            check=True,
        ).stdout.split()
        pid = int(out[out.index("pid") + 1])
        keeper = int(Path(f"/proc/{pid}/stat").read_text().split()[3])
        return cls(instance, pid, keeper, workdir)

    def kill(self) -> None:
        for pid in (self.pid, self.keeper):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGTERM)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and (pid_alive(self.pid) or pid_alive(self.keeper)):
            time.sleep(0.05)
        for pid in (self.pid, self.keeper):
            if pid_alive(pid):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)


class Watcher(threading.Thread):
    """What one autopilot reports on its SERIAL1: (t, mode, armed), (t, lat, lon) targets,
    (t, lat, lon, speed m/s) positions; t is time.monotonic()."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url = url
        self.modes: list[tuple[float, int, bool]] = []
        self.targets: list[tuple[float, float, float]] = []
        self.positions: list[tuple[float, float, float, float]] = []
        self.halt = threading.Event()
        self.lock = threading.Lock()

    def run(self) -> None:
        host, port = self.url.split(":")[1:]
        while not self.halt.is_set():  # until SITL listens (pymavlink would print each refusal)
            try:
                socket.create_connection((host, int(port)), timeout=0.5).close()
                break
            except OSError:
                time.sleep(0.1)
        conn = None
        while conn is None and not self.halt.is_set():
            try:
                conn = mavutil.mavlink_connection(self.url, source_system=250, source_component=190)
            except OSError:
                time.sleep(0.2)
        asked = False
        while not self.halt.is_set():
            m = conn.recv_match(blocking=True, timeout=0.2)
            if m is None:
                continue
            t, now = m.get_type(), time.monotonic()
            with self.lock:
                if t == "HEARTBEAT" and m.type == mav.MAV_TYPE_SURFACE_BOAT:
                    self.modes.append(
                        (now, m.custom_mode, bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED))
                    )
                    if not asked:  # SERIAL1's own stream rates: the target held, and the position
                        for msg_id in (87, 33):
                            conn.mav.command_long_send(
                                m.get_srcSystem(), 1, 511, 0, msg_id, 200_000, 0, 0, 0, 0, 0
                            )
                        asked = True
                elif t == "POSITION_TARGET_GLOBAL_INT" and (m.lat_int or m.lon_int):
                    self.targets.append((now, m.lat_int / 1e7, m.lon_int / 1e7))
                elif t == "GLOBAL_POSITION_INT" and (m.lat or m.lon):
                    self.positions.append(
                        (now, m.lat / 1e7, m.lon / 1e7, float(np.hypot(m.vx, m.vy)) / 100.0)
                    )
        conn.close()

    def mode_at(self, t: float) -> int | None:
        with self.lock:
            before = [mode for s, mode, _ in self.modes if s <= t]
        return before[-1] if before else None

    def first(self, since: float, mode: int) -> float | None:
        """When the heartbeats first reported ``mode`` after ``since``."""
        with self.lock:
            return next((s for s, m, _ in self.modes if s >= since and m == mode), None)

    def moving_after(self, since: float, speed: float = 1.0) -> float | None:
        """When the boat was first faster than ``speed`` m/s after ``since``."""
        with self.lock:
            return next((s for s, *_, v in self.positions if s >= since and v > speed), None)


@dataclass
class Run:
    """What one SITL mission did."""

    cfg: SwarmConfig
    truth: object
    geo: Geo
    codes: dict[str, int | None] = field(default_factory=dict)
    logs: dict[str, str] = field(default_factory=dict)
    watchers: list[Watcher] = field(default_factory=list)
    sitls: list[Sitl] = field(default_factory=list)
    status: dict[int, list[dict]] = field(default_factory=dict)  # the bridges' statuses
    steps: dict[int, list[tuple[float, int]]] = field(default_factory=dict)  # (t, step) of each command
    declared: dict[int, set] = field(default_factory=dict)
    found_step: int = -1
    started: float = 0.0
    ended: float = 0.0
    kill: dict = field(default_factory=dict)
    leftover: list[int] = field(default_factory=list)  # pids still alive after the run
    homes: list[tuple[float, float, float]] = field(default_factory=list)  # each SITL's home
    sim_params: list[dict] = field(default_factory=list)  # what each SITL read back of sim_params

    @property
    def targets(self) -> set[int]:
        return {int(y) * self.cfg.mission_config().width + int(x) for x, y in self.truth.targets}

    def seconds_within(self, i: int, j: int, r: float) -> float:
        """How long boats ``i`` and ``j`` were closer than ``r`` cells, from the positions their
        autopilots reported (interpolated on a common 0.2 s grid)."""
        tracks = []
        for ws in (self.watchers[i], self.watchers[j]):
            with ws.lock:
                p = np.array([(t, *self.geo.to_grid(lat, lon)) for t, lat, lon, _ in ws.positions])
            tracks.append(p)
        t = np.arange(max(p[0, 0] for p in tracks), min(p[-1, 0] for p in tracks), 0.2)
        a, b = ([np.interp(t, p[:, 0], p[:, k]) for k in (1, 2)] for p in tracks)
        return 0.2 * float((np.hypot(a[0] - b[0], a[1] - b[1]) < r).sum())


def agent_status(log: str) -> dict:
    """The status an agent prints as it stops (``agent <v>: status {...}``), from its log."""
    line = next(x for x in reversed(log.splitlines()) if ": status {" in x)
    return json.loads(line.split(": status ", 1)[1])


def sitl_config(
    n: int,
    router: str,
    episode: int = 0,
    overrides: dict | None = None,
    area: str = "",
    policy: str = "lawnmower",
    **bridge,
) -> SwarmConfig:
    """The swarm config of docs/sitl.md for ``n`` boats on the small scenario, or on the
    compiled chart ``area`` (``overrides``: more mission fields)."""
    b = {
        "agent_silence_s": 3.0,
        "retry_s": 1.0,
        "ready_timeout_s": 90.0,
        "arm_timeout_s": 90.0,
        "time_limit_s": 240.0,
        "failsafe_s": 30.0,
        **bridge,
    }
    return SwarmConfig(
        mission=f"sitl{n}",
        scenario="small",
        area=area,
        vehicles=n,
        policy=policy,
        lockstep=False,
        episode=episode,
        world_timeout=60.0,
        start_timeout=60.0,
        overrides={"fusion": "evidence", **(overrides or {})},
        net=NetConfig(mode="client", connect=[router], lease_ms=1000),
        bridge=BridgeConfig(**b),
    )


def rogue_target(url: str, sysid: int, lat: float, lon: float, seconds: float) -> float | None:
    """Behind the bridge's back, on another port of the autopilot: heartbeats as the boat's
    companion (``sysid``), GUIDED, and a position target at (lat, lon), for ``seconds``; when
    the autopilot first showed GUIDED (monotonic), None if never."""
    conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=192)
    guided, last_beat, last_ask = None, 0.0, 0.0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        now = time.monotonic()
        if now - last_beat > 0.2:
            conn.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            last_beat = now
        if now - last_ask > 0.5:
            if guided is None:
                conn.mav.command_long_send(
                    sysid, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, MODES["GUIDED"], 0, 0, 0, 0, 0
                )
            conn.mav.set_position_target_global_int_send(
                0,
                sysid,
                1,
                mav.MAV_FRAME_GLOBAL_INT,
                3576,
                round(lat * 1e7),
                round(lon * 1e7),
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
            )
            last_ask = now
        m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.05)
        if (
            guided is None
            and m is not None
            and m.get_srcSystem() == sysid
            and m.custom_mode == MODES["GUIDED"]
        ):
            guided = time.monotonic()
    conn.close()
    return guided


def set_sim_params(url: str, sysid: int, params: dict[str, float], timeout: float = 10.0) -> dict[str, float]:
    """SITL's own parameters (SIM_WIND_SPD, ...) set on another port of the autopilot; the values
    it reads back."""
    end = time.monotonic() + timeout
    conn = None
    while conn is None:  # SITL opens its other ports once its loop runs
        try:
            conn = mavutil.mavlink_connection(url, source_system=250, source_component=191)
        except OSError:
            if time.monotonic() > end:
                return {}
            time.sleep(0.2)
    got: dict[str, float] = {}
    while time.monotonic() < end and len(got) < len(params):
        for name, value in params.items():
            if name not in got:
                conn.mav.param_set_send(sysid, 1, name.encode(), float(value), mav.MAV_PARAM_TYPE_REAL32)
        m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
        if m is not None and m.param_id in params and abs(m.param_value - params[m.param_id]) < 1e-3:
            got[m.param_id] = float(m.param_value)
    conn.close()
    return got


def run_mission(
    folder: Path,
    n: int,
    tmp: Path,
    speedup: int = 10,
    episode: int = 0,
    kill_at: int = 0,
    timeout: float = 240.0,
    overrides: dict | None = None,
    kill_bridge_at: int = 0,
    sim_params: dict | None = None,
    watch_after_s: float = 0.0,
    stop_bridge_at: int = 0,
    area: str = "",
    policy: str = "lawnmower",
    **bridge,
) -> Run:
    """One mission on ``n`` cold SITL boats, to its end; with ``kill_at`` > 0 vehicle 1's agent is
    killed (SIGKILL) at that step, restarted once its boat holds, and the times recorded. With
    ``kill_bridge_at`` > 0 vehicle 1's bridge is killed at that step instead; once its boat
    holds, a target 300 m beyond the area's north edge goes to its autopilot behind the
    bridge's back (``rogue_target``, on SERIAL2) for 15 s, and the run stops there. ``sim_params``
    go to every SITL once its bridge is up (``set_sim_params``: wind, current); the watchers go
    on ``watch_after_s`` seconds after the last process exits (an RTL end on its way home).
    With ``stop_bridge_at`` > 0 vehicle 1's bridge is stopped (SIGTERM) at that step and, 2 s
    after it exits, started again. ``area``: a compiled chart area to search instead; ``policy``: the agents'."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen(
        [*CMD, "router", "--listen", endpoint], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    cfg = sitl_config(n, endpoint, episode, overrides, area, policy, **bridge)
    mc = cfg.mission_config()
    truth = episode_truth(cfg)
    geo = mission_geo(cfg.bridge, mc)
    run = Run(cfg, truth, geo)
    path = tmp / "swarm.json"
    path.write_text(cfg.to_json())
    procs: dict[str, subprocess.Popen] = {}
    files = []

    def spawn(name: str, args: list[str]) -> None:
        log = (tmp / f"{name}.log").open("a")
        files.append(log)
        procs[name] = subprocess.Popen(
            [*CMD, *args, "--config", str(path)], stdout=log, stderr=subprocess.STDOUT
        )

    mid = codec.mission_id(cfg.mission)

    def on_cmd(sample) -> None:
        try:
            msg = codec.decode(sample.payload.to_bytes(), mission=mid)
        except codec.DecodeError:
            return
        run.steps.setdefault(msg.vehicle, []).append((time.monotonic(), msg.step))
        run.declared[msg.vehicle] = set(msg.body["declared"].tolist())
        if run.found_step < 0 and run.targets <= set().union(*run.declared.values()):
            run.found_step = msg.step - 1  # the command of step k + 1 carries what step k declared
        if kill_at and msg.vehicle == 1 and msg.step >= kill_at and "at" not in run.kill:
            procs["agent1"].send_signal(signal.SIGKILL)
            run.kill.update(at=time.monotonic(), step=msg.step)
        if kill_bridge_at and msg.vehicle == 1 and msg.step >= kill_bridge_at and "at" not in run.kill:
            procs["bridge1"].send_signal(signal.SIGKILL)
            run.kill.update(at=time.monotonic(), step=msg.step)
        if stop_bridge_at and msg.vehicle == 1 and msg.step >= stop_bridge_at and "at" not in run.kill:
            procs["bridge1"].send_signal(signal.SIGTERM)
            run.kill.update(at=time.monotonic(), step=msg.step)

    def on_status(sample) -> None:
        try:
            msg = codec.decode(sample.payload.to_bytes(), mission=mid)
        except codec.DecodeError:
            return
        run.status.setdefault(msg.vehicle, []).append(msg.body)

    try:
        wait_listening(endpoint, router)
        for i, (inst, home) in enumerate(zip(free_instances(n), homes(cfg), strict=True)):
            run.sitls.append(Sitl.start(folder, inst, speedup, home, i + 1, tmp / f"sitl{i}"))
            run.homes.append(home)
        for s in run.sitls:
            run.watchers.append(Watcher(s.serial1))
            run.watchers[-1].start()
        with session(NetConfig(mode="client", connect=[endpoint])) as zs:
            subs = [
                zs.declare_subscriber(keys.vehicle_key(cfg.mission, "*", "cmd"), on_cmd),
                zs.declare_subscriber(keys.vehicle_key(cfg.mission, "*", "bridge"), on_status),
            ]
            run.started = time.monotonic()
            for i, s in enumerate(run.sitls):
                spawn(f"bridge{i}", ["bridge", "--vehicle", str(i), "--mavlink", s.serial0])
                spawn(f"agent{i}", ["agent", "--vehicle", str(i)])
                spawn(f"sonar{i}", ["sonar", "--vehicle", str(i)])  # the boat's sensor source
            for i, s_ in enumerate(run.sitls):  # once its bridge is on SERIAL0, SITL's clock runs
                if sim_params:
                    url = f"tcp:127.0.0.1:{5763 + 10 * s_.instance}"
                    run.sim_params.append(set_sim_params(url, i + 1, sim_params, timeout=30.0))
            deadline = run.started + timeout
            while time.monotonic() < deadline and any(p.poll() is None for p in procs.values()):
                if kill_bridge_at and "at" in run.kill:
                    held = run.watchers[1].first(run.kill["at"], MODES["HOLD"])
                    if held is not None:
                        run.kill.update(hold=held, rogue=time.monotonic())
                        lat, lon = geo.to_latlon(mc.width / 2, -30.0)
                        port = f"tcp:127.0.0.1:{5763 + 10 * run.sitls[1].instance}"
                        run.kill.update(
                            guided=rogue_target(port, 2, lat, lon, 15.0), rogue_end=time.monotonic()
                        )
                        break
                elif stop_bridge_at and "at" in run.kill and "restart" not in run.kill:
                    if procs["bridge1"].poll() is not None:
                        run.kill["stopped_code"] = procs["bridge1"].returncode
                        time.sleep(2.0)
                        spawn("bridge1", ["bridge", "--vehicle", "1", "--mavlink", run.sitls[1].serial0])
                        run.kill.update(restart=time.monotonic())
                elif "at" in run.kill and "restart" not in run.kill:
                    held = run.watchers[1].first(run.kill["at"], MODES["HOLD"])
                    if held is not None:
                        run.kill.update(hold=held)
                        procs["agent1"].wait()  # the killed one
                        spawn("agent1", ["agent", "--vehicle", "1"])
                        run.kill.update(restart=time.monotonic())
                time.sleep(0.1)
            run.ended = time.monotonic()
            time.sleep(watch_after_s)
            del subs
        run.codes = {name: p.poll() for name, p in procs.items()}
    finally:
        stop(list(procs.values()))
        stop([router])
        for f in files:
            f.close()
        for w in run.watchers:
            w.halt.set()
        for w in run.watchers:
            w.join(timeout=5)
        for s in run.sitls:
            s.kill()
        run.leftover = [pid for s in run.sitls for pid in (s.pid, s.keeper) if pid_alive(pid)]
        run.leftover += [p.pid for p in (*procs.values(), router) if p.poll() is None]
        run.logs = {f.stem: f.read_text() for f in tmp.glob("*.log")}
    return run
