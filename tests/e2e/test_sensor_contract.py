"""The sensor contract (docs/protocol.md, "Sensors") from outside the package: a scripted sonar
process that knows only that page (``contract_sonar.py``: the standard library and Zenoh) feeds
a real agent beside a real bridge flying an autopilot double, and the mission ends by the field
rule with exactly the cells that sonar holds contacts in declared -- not the simulator's
targets, which nobody runs here."""

import ast
import json
import subprocess
import sys
from pathlib import Path

from runtime import codec, keys
from runtime.net import session
from runtime.swarm_config import BridgeConfig, NetConfig, SwarmConfig
from sim_bridge.homes import episode_truth
from sim_bridge.swarm import stop
from tests.e2e.test_bridge import CMD, router, start  # noqa: F401 (router: the fixture)
from tests.sim_bridge.test_mavlink import LAT, LON

SCRIPT = Path(__file__).with_name("contract_sonar.py")


def test_the_scripted_sonar_speaks_only_the_documented_contract():
    tree = ast.parse(SCRIPT.read_text())
    imported = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert imported <= {"json", "queue", "struct", "sys", "time", "zlib", "zenoh"}, imported


def test_an_outside_sensor_process_drives_the_search_to_its_end(tmp_path, router):  # noqa: F811
    cfg = SwarmConfig(
        mission="sonar",
        scenario="small",
        policy="lawnmower",
        vehicles=1,
        lockstep=False,
        world_timeout=30.0,
        overrides={
            "width": 12,
            "height": 12,
            "n_targets": 2,
            "n_obstacles": 0,
            "fusion": "evidence",
            "k_max": 300,
        },
        net=NetConfig(mode="client", connect=[router], lease_ms=1000),
        bridge=BridgeConfig(origin_lat=LAT, origin_lon=LON, agent_silence_s=2.0, time_limit_s=150.0),
    )
    path = tmp_path / "swarm.json"
    path.write_text(cfg.to_json())
    sim_targets = {(int(x), int(y)) for x, y in episode_truth(cfg).targets}
    contacts = sorted({(2, 3), (9, 8), (10, 2)} - sim_targets)[:2]  # the outside sonar's own truth
    mc = cfg.mission_config()
    _, _, doubles, ports = start(cfg, tmp_path, 1)
    logs = {n: (tmp_path / f"{n}.log").open("w") for n in ("bridge", "agent", "sonar")}
    sonar_args = [
        sys.executable,
        str(SCRIPT),
        router,
        cfg.mission,
        "0",
        str(mc.obs.r_s),
        str(mc.obs.r_o),
        ";".join(f"{x},{y}" for x, y in contacts),
    ]
    declared: list[set[int]] = []
    mid = codec.mission_id(cfg.mission)

    def on_cmd(sample) -> None:
        declared.append(set(codec.decode(sample.payload.to_bytes(), mission=mid).body["declared"].tolist()))

    procs = []
    try:
        with session(cfg.net, name="station") as s:
            sub = s.declare_subscriber(keys.vehicle_key(cfg.mission, 0, "cmd"), on_cmd)
            procs = [
                subprocess.Popen(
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
                    stdout=logs["bridge"],
                    stderr=subprocess.STDOUT,
                ),
                subprocess.Popen(
                    [*CMD, "agent", "--vehicle", "0", "--config", str(path)],
                    stdout=logs["agent"],
                    stderr=subprocess.STDOUT,
                ),
                subprocess.Popen(sonar_args, stdout=logs["sonar"], stderr=subprocess.STDOUT),
            ]
            codes = [p.wait(timeout=200) for p in procs]
            del sub
    finally:
        stop(procs)
        doubles[0].stop.set()
        for f in logs.values():
            f.close()
    out = {n: (tmp_path / f"{n}.log").read_text() for n in logs}
    assert codes == [0, 0, 0], out
    assert "mission over (field rule)" in out["bridge"], out["bridge"][-2000:]
    scans = [line for line in out["sonar"].splitlines() if line.startswith("scan ")]
    assert len(scans) >= 5, out["sonar"]
    station = json.loads(out["bridge"].rsplit("station map after ", 1)[1].split(": ", 1)[1])
    want = {y * mc.width + x for x, y in contacts}
    assert set(station["declared"]) == want and station["complete"], station
    assert declared and declared[-1] == want  # the agent's own map, from the same scans
