"""Multi-host: the world (a router) and each agent in its own network namespace, joined by veth
links; cutting one link stops that vehicle's map reaching the others and its liveliness expires.
Needs root and iproute2 (as CI has); skipped elsewhere."""

import json
import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

from runtime.swarm_config import NetConfig, SwarmConfig

pytestmark = pytest.mark.skipif(
    os.geteuid() != 0 or shutil.which("ip") is None, reason="needs root and iproute2"
)


def sh(*args: str) -> None:
    subprocess.run(args, check=True, capture_output=True)


@pytest.fixture
def hosts():
    tag = f"{os.getpid() % 10000}"
    world, agents = f"usvw{tag}", [f"usva{tag}{i}" for i in range(3)]
    made = []
    try:
        for ns in (world, *agents):
            sh("ip", "netns", "add", ns)
            made.append(ns)
            sh("ip", "-n", ns, "link", "set", "lo", "up")
        for i, ns in enumerate(agents):
            w_if, a_if = f"w{tag}{i}", f"a{tag}{i}"
            sh("ip", "link", "add", w_if, "netns", world, "type", "veth", "peer", "name", a_if, "netns", ns)
            sh("ip", "-n", world, "addr", "add", f"10.231.{i}.1/24", "dev", w_if)
            sh("ip", "-n", ns, "addr", "add", f"10.231.{i}.2/24", "dev", a_if)
            sh("ip", "-n", world, "link", "set", w_if, "up")
            sh("ip", "-n", ns, "link", "set", a_if, "up")
        yield world, agents, tag
    finally:
        for ns in made:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def test_cut_link_stops_fusion_and_expires_liveliness(hosts, tmp_path):
    world_ns, agent_ns, tag = hosts
    base = SwarmConfig(
        mission="netns",
        scenario="small",
        policy="lawnmower",
        step_period=0.05,
        step_timeout=1.0,
        world_timeout=4.0,
        world_give_up=4.0,
        out=str(tmp_path),
        overrides={"fusion": "evidence", "protocol": "field", "k_max": 60},
    )
    wcfg = tmp_path / "world.json"
    wcfg.write_text(
        json.dumps(
            {
                **json.loads(base.to_json()),
                "net": {"mode": "router", "listen": ["tcp/0.0.0.0:7447"], "lease_ms": 1000},
            }
        )
    )
    procs = []
    cmd = [sys.executable, "-m", "usv_swarm"]
    try:
        world = subprocess.Popen(
            ["ip", "netns", "exec", world_ns, *cmd, "world", "--config", str(wcfg)],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
        )
        procs.append(world)
        time.sleep(0.5)
        logs = []
        for i, ns in enumerate(agent_ns):
            acfg = tmp_path / f"agent{i}.json"
            net = NetConfig(mode="client", connect=[f"tcp/10.231.{i}.1:7447"], lease_ms=1000)
            acfg.write_text(json.dumps({**json.loads(base.to_json()), "net": net.__dict__}))
            log = (tmp_path / f"agent{i}.log").open("w")
            logs.append(log)
            procs.append(
                subprocess.Popen(
                    ["ip", "netns", "exec", ns, *cmd, "agent", "--vehicle", str(i), "--config", str(acfg)],
                    stdout=log,
                    stderr=subprocess.STDOUT,
                )
            )
        cut = None
        for line in world.stdout:
            if line.startswith("world: step 20") and cut is None:
                sh("ip", "-n", world_ns, "link", "set", f"w{tag}0", "down")  # vehicle 0's radio goes
                cut = 20
        world.wait(timeout=60)
        for p in procs[1:]:
            p.wait(timeout=30)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
        for log in logs:
            log.close()
    result = json.loads((tmp_path / "result.json").read_text())
    assert cut is not None and result["steps"] >= cut + 15, result
    for i in (1, 2):
        text = (tmp_path / f"agent{i}.log").read_text()
        status = json.loads(text.split("status ", 1)[1].splitlines()[0])
        peer0 = status["peers"]["0"]
        assert peer0["alive"] is False, status  # its liveliness token expired with the link
        assert cut - 3 <= peer0["map_step"] <= cut + 3, status  # its maps arrived until the cut, then stopped
        assert status["fused"]["0"] <= cut + 3, status
        assert status["step"] >= cut + 15
    traj = np.array(json.loads((tmp_path / "episode.json").read_text())["trajectories"])
    assert (traj[cut + 8 :, 0] == traj[cut + 8, 0]).all()  # vehicle 0 holds once it is silent
    assert procs[1].returncode == 3  # cut off from the world, agent 0 held and gave up
