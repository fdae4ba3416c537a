"""End to end with MAVLink: N agents + N bridges (real processes) + N cold-started autopilot
doubles (real MAVLink over UDP) + a Zenoh router, searching with simulated sonar until the
bridges end the mission by the field rule; a dropped link and a silent agent on the way."""

import dataclasses
import subprocess
import sys
import threading
import time

import pytest

from runtime import codec, keys
from runtime.net import session
from runtime.pki import make_keys, tls_paths
from runtime.swarm_config import BridgeConfig, NetConfig, SwarmConfig
from sim_bridge.homes import episode_truth
from sim_bridge.mavlink.geo import Geo
from sim_bridge.swarm import free_port, stop, wait_listening
from tests.e2e.sitl_harness import agent_status
from tests.sim_bridge.autopilot_double import MODES, AutopilotDouble
from tests.sim_bridge.test_mavlink import LAT, LON, free_udp_port

CMD = [sys.executable, "-m", "usv_swarm"]


def start(cfg: SwarmConfig, tmp, n):
    """Router, doubles at the episode's start cells, bridges and (optionally) agents."""
    truth = episode_truth(cfg)
    geo = Geo(cfg.bridge.origin_lat, cfg.bridge.origin_lon, cfg.bridge.cell_m)
    doubles, ports = [], []
    for i in range(n):
        port = free_udp_port()
        d = AutopilotDouble(
            port,
            sysid=i + 1,
            lat=geo.to_latlon(*truth.starts[i])[0],
            lon=geo.to_latlon(*truth.starts[i])[1],
            ekf_delay=2.0,
        )
        d.start()
        doubles.append(d)
        ports.append(port)
    return truth, geo, doubles, ports


@pytest.fixture
def router():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    p = subprocess.Popen(
        [*CMD, "router", "--listen", endpoint], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    wait_listening(endpoint, p)
    yield endpoint
    stop([p])


@pytest.mark.parametrize("secure", [False, True])
def test_agents_bridges_and_autopilots_finish_a_search(tmp_path, secure):
    """Secure: mTLS and the access control of ``runtime.pki``; each bridge is ``bridge-<i>``,
    each agent ``usv-<i>``, and a bridge's own mission end reaches everyone."""
    n = 2
    net = NetConfig(mode="client", lease_ms=1000)
    if secure:
        make_keys(tmp_path / "keys", n)
        k = tmp_path / "keys"
        net = NetConfig(mode="client", lease_ms=1000, **tls_paths(k))
    router = f"{'tls' if secure else 'tcp'}/127.0.0.1:{free_port()}"
    net = dataclasses.replace(net, connect=[router])
    cfg = SwarmConfig(
        mission="mav",
        scenario="small",
        policy="lawnmower",
        lockstep=False,
        world_timeout=30.0,
        episode=3,
        overrides={
            "width": 20,
            "height": 20,
            "n_vehicles": n,
            "n_targets": 2,
            "n_obstacles": 0,
            "fusion": "evidence",
            "k_max": 120,
        },
        net=net,
        bridge=BridgeConfig(origin_lat=LAT, origin_lon=LON, agent_silence_s=1.5, link_timeout_s=1.5),
    )
    path = tmp_path / "swarm.json"
    path.write_text(cfg.to_json())
    rp = subprocess.Popen(
        [*CMD, "router", "--listen", router, "--config", str(path)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    wait_listening(router, rp)
    truth, geo, doubles, ports = start(cfg, tmp_path, n)
    target_cells = {int(y) * 20 + int(x) for x, y in truth.targets}
    declared: dict[int, set] = {}
    found = threading.Event()
    paused: list[int] = []
    mid = codec.mission_id(cfg.mission)

    def on_cmd(sample):
        try:
            m = codec.decode(sample.payload.to_bytes(), mission=mid)
        except codec.DecodeError:
            return
        declared[m.vehicle] = set(m.body["declared"].tolist())
        if m.vehicle == 0 and m.step >= 3 and not paused:
            paused.append(m.step)
            doubles[0].pause(2.5)  # vehicle 0's radio link drops for 2.5 s, mid-search
        if target_cells <= set().union(*declared.values()):
            found.set()

    procs, logs = [rp], []
    try:
        for i in range(n):
            for role, args in (
                ("bridge", ["bridge", "--vehicle", str(i), "--mavlink", f"udpout:127.0.0.1:{ports[i]}"]),
                ("sonar", ["sonar", "--vehicle", str(i)]),
                ("agent", ["agent", "--vehicle", str(i)]),
            ):
                log = (tmp_path / f"{role}{i}.log").open("w")
                logs.append(log)
                procs.append(
                    subprocess.Popen(
                        [*CMD, *args, "--config", str(path)], stdout=log, stderr=subprocess.STDOUT
                    )
                )
        with session(net, name="station") as s:
            sub = s.declare_subscriber(keys.vehicle_key(cfg.mission, "*", "cmd"), on_cmd)
            links: list[str] = []
            states: list[dict] = []

            def on_status(smp):
                states.append(codec.decode(smp.payload.to_bytes()).body)
                links.append(states[-1]["link"])

            bsub = s.declare_subscriber(keys.vehicle_key(cfg.mission, 0, "bridge"), on_status)
            # nobody says "done": the bridges end the mission by the field rule on the swarm's scans
            codes = [p.wait(timeout=240) for p in procs[1:]]
            del sub, bsub
    finally:
        stop(procs)
        for log in logs:
            log.close()
        for d in doubles:
            d.stop.set()
    assert codes == [0] * (3 * n)
    # in the simulator this episode is found in 33 steps; real time adds boat motion, other sonar draws
    assert found.is_set(), f"declared {declared}, targets {target_cells}"
    assert {"mode", "armed", "fix", "last_error"} <= set(states[-1])
    last = states[-1]
    assert last["ended"] == "field rule" and last["mode"] == "HOLD" and last["fix"], last
    assert any(st["mode"] == "GUIDED" and st["armed"] for st in states)
    for d in doubles:
        assert d.mode == MODES["HOLD"]  # every boat is left holding
        assert d.armed and MODES["GUIDED"] in d.modes_seen
        assert len(d.targets) >= 3 and all(mask == 3576 for *_, mask in d.targets)
        for lat, lon, _ in d.targets:  # the geofence: never a point outside the area
            x, y = geo.to_grid(lat, lon)
            assert -0.01 <= x <= 19.01 and -0.01 <= y <= 19.01
    # the link was lost, published as such, and came back (the bridge kept retrying)
    assert paused and "lost" in links and "ok" in links[links.index("lost") :], links
    last = (tmp_path / "bridge0.log").read_text().splitlines()[-1]
    assert "'link_lost': 1" in last, last
    # each boat counts its own steps (they part at the link drop), and still every agent heard
    # the other (nothing dropped as "step") and fused its map step after step
    for i in range(n):
        st = agent_status((tmp_path / f"agent{i}.log").read_text())
        j = str(1 - i)
        assert "step" not in st["dropped"] and st["fusions"][j] >= 5, st
        assert st["fused"][j] > paused[0], st


def test_silent_agent_makes_the_bridge_hold(tmp_path, router):
    cfg = SwarmConfig(
        mission="hold",
        scenario="small",
        policy="lawnmower",
        vehicles=1,
        net=NetConfig(mode="client", connect=[router], lease_ms=1000),
        bridge=BridgeConfig(origin_lat=LAT, origin_lon=LON, agent_silence_s=1.0),
    )
    path = tmp_path / "swarm.json"
    path.write_text(cfg.to_json())
    _, _, doubles, ports = start(cfg, tmp_path, 1)
    p = subprocess.Popen(
        [
            *CMD,
            "bridge",
            "--vehicle",
            "0",
            "--mavlink",
            f"udpout:127.0.0.1:{ports[0]}",
            "--config",
            str(path),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        deadline = time.monotonic() + 30
        holding = False
        while time.monotonic() < deadline and not holding:
            time.sleep(0.2)
            holding = MODES["GUIDED"] in doubles[0].modes_seen and doubles[0].mode == MODES["HOLD"]
        assert MODES["GUIDED"] in doubles[0].modes_seen and doubles[0].mode == MODES["HOLD"]
        assert doubles[0].modes_seen[-1] == MODES["HOLD"]
    finally:
        stop([p])
        doubles[0].stop.set()


def test_mission_mode_uploads_the_whole_plan_and_flies_it_in_auto(tmp_path, router):
    cfg = SwarmConfig(
        mission="auto",
        scenario="small",
        policy="lawnmower",
        vehicles=1,
        lockstep=False,
        world_timeout=30.0,
        overrides={
            "width": 12,
            "height": 12,
            "n_targets": 1,
            "n_obstacles": 0,
            "fusion": "evidence",
            "k_max": 300,
        },
        net=NetConfig(mode="client", connect=[router], lease_ms=1000),
        bridge=BridgeConfig(origin_lat=LAT, origin_lon=LON, mode="mission", retry_s=0.5),
    )
    path = tmp_path / "swarm.json"
    path.write_text(cfg.to_json())
    _, geo, doubles, ports = start(cfg, tmp_path, 1)
    d = doubles[0]
    args = [
        ["bridge", "--vehicle", "0", "--mavlink", f"udpout:127.0.0.1:{ports[0]}"],
        ["agent", "--vehicle", "0"],
        ["sonar", "--vehicle", "0"],
    ]
    logs = [(tmp_path / f"{a[0]}.log").open("w") for a in args]
    procs = [
        subprocess.Popen([*CMD, *a, "--config", str(path)], stdout=f, stderr=subprocess.STDOUT)
        for a, f in zip(args, logs, strict=True)
    ]
    try:
        codes = [p.wait(timeout=120) for p in procs]
    finally:
        stop(procs)
        d.stop.set()
        for f in logs:
            f.close()
    out = (tmp_path / "bridge.log").read_text()
    assert codes == [0, 0, 0], out
    assert "mission over (field rule)" in out or "mission over (plan flown)" in out, out
    # home and every waypoint of both passes: more than one lane, every one a cell centre inside
    assert d.expected == len(d.items) >= 5 and d.reached == list(range(1, d.expected))
    for k in range(1, d.expected):
        x, y = geo.to_grid(*d.items[k])
        assert abs(x - round(x)) < 0.01 and 0 <= round(x) < 12 and 0 <= round(y) < 12
    assert len({round(geo.to_grid(*d.items[k])[0]) for k in range(1, d.expected)}) >= 2
    assert d.mode == MODES["HOLD"]
