"""The fault suite: real processes, real Zenoh sessions on loopback, and the faults a field
swarm meets. Each test keeps its mission small so the suite stays within a few minutes."""

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from runtime import codec, keys
from runtime.codec import DecodeError, MapKind
from runtime.mission import episode_seed
from runtime.net import session
from runtime.observe import disc_cells
from runtime.swarm_config import NetConfig, SwarmConfig
from sim_bridge.batch import BatchCore
from sim_bridge.probe import Tally, query_until
from sim_bridge.swarm import LocalSwarm
from tests.e2e.test_swarm import simulate, swarm_traj


def _logs(out, n):
    return [(out / f"agent{i}.log").read_text() for i in range(n)]


def _beside(cfg, out, target, *args, threads=1):
    """The mission, with ``threads`` threads running ``target(endpoint, cfg, stop, *args)``
    beside it until it ends; the world's result."""
    stop = threading.Event()
    with LocalSwarm(cfg, out) as sw:
        ts = [
            threading.Thread(target=target, args=(sw.endpoint, cfg, stop, *args), daemon=True)
            for _ in range(threads)
        ]
        for t in ts:
            t.start()
        try:
            return sw.follow()
        finally:
            stop.set()
            for t in ts:
                t.join(timeout=10)


def _is_the_simulators(cfg, out, result):
    """Nothing changed the mission: it is the batched simulator's, step for step."""
    sim, traj = simulate(cfg)
    assert result["search_time"] == int(sim["search_time"][0])
    assert np.array_equal(swarm_traj(out), traj)
    assert result["agent_exit_codes"] == [0] * cfg.mission_config().n_vehicles, result


def test_query_hammer_during_the_mission_crashes_no_agent(tmp_path):
    # two clients query every agent's queryables back to back while the mission runs: the
    # replies are encoded on Zenoh's threads while the main loops encode their own maps
    cfg = SwarmConfig(
        mission="q1", scenario="small", policy="lawnmower", episode=3, overrides={"fusion": "evidence"}
    )
    tally = Tally()
    result = _beside(cfg, tmp_path, query_until, tally, threads=2)
    # the load lasts the whole mission whatever the machine's speed: replies decoded from its
    # first quarter and its last quarter, not a count of replies (a slower machine runs fewer
    # query rounds per step)
    k = result["search_time"]
    assert tally.bad == [] and tally.ok >= 30, tally
    assert min(tally.steps) <= k // 4 and max(tally.steps) >= k - k // 4, (k, sorted(tally.steps))
    for log in _logs(tmp_path, 3):
        assert "Fatal Python error" not in log
    _is_the_simulators(cfg, tmp_path, result)  # answering queries changed nothing


def test_a_killed_vehicles_declared_target_is_still_found(tmp_path):
    # paper-c2 episode 8, lawnmower: vehicle 0 declares a true target (cell 1338) from step 20
    # on; it is SIGKILLed at its first such command from step 54. Its peers hold its counts
    # but, out of range, had not fused them; unless a lost vehicle's evidence keeps counting,
    # nobody declares that cell again before k_max (the strip's heir sees it 10/4 and leaves it
    # undecided: not found at 500 without that rule, found at 179 with it)
    cfg = SwarmConfig(
        mission="d1",
        scenario="paper-c2",
        policy="lawnmower",
        episode=8,
        overrides={"fusion": "evidence"},
        net=NetConfig(lease_ms=1000),
    )
    mid, mc = codec.mission_id(cfg.mission), cfg.mission_config()
    core = BatchCore(mc, 1)
    core.reset([episode_seed(mc.name, cfg.episode)], index=[0])
    truth = {int(y) * mc.width + int(x) for x, y in core.targets[0]}
    killed = {}
    with LocalSwarm(cfg, tmp_path) as sw:

        def on_cmd(sample):
            msg = codec.decode(sample.payload.to_bytes(), mid)
            if msg.step >= 54 and truth & set(msg.body["declared"].tolist()) and "step" not in killed:
                sw.agents[0].kill()
                killed.update(step=msg.step, cells=msg.body["declared"].tolist())

        with session(NetConfig(mode="client", connect=[sw.endpoint])) as s:
            sub = s.declare_subscriber(keys.vehicle_key(cfg.mission, 0, "cmd"), on_cmd)
            result = sw.follow()
            del sub
    assert killed, "vehicle 0 never declared a target"
    assert result["found"] and not result["collided"], (killed, result)
    assert result["search_time"] > killed["step"]  # found with vehicle 0 gone
    assert result["agent_exit_codes"][0] == -9 and result["agent_exit_codes"][1:] == [0] * 4


def _drops(out, n):
    """Every agent's drop counters, summed, from their exit lines."""
    total = {}
    for log in _logs(out, n):
        m = re.search(r"dropped (\{.*\})", log)
        assert m, "an agent reported no drops"
        for k, v in eval(m.group(1)).items():
            total[k] = total.get(k, 0) + v
    return total


def _forge(endpoint, cfg, stop):
    """Messages with wild steps, copied genuine-looking in every other field, from step 5 on:
    poses and scans of every vehicle at step 2^32-1 and k_max, keyframes at 2^32-1 and keyframes
    one step ahead of the world with counts of 65535."""
    mc = cfg.mission_config()
    mid, m, n = codec.mission_id(cfg.mission), cfg.mission, mc.n_vehicles
    world = {"step": -1}

    def on_status(sample):
        with contextlib.suppress(DecodeError):
            world["step"] = codec.decode(sample.payload.to_bytes(), mid).step

    full = np.full((2, mc.height, mc.width), 65535)
    z = np.zeros(len(disc_cells(mc.obs.r_s)[0]), dtype=bool)
    o = np.zeros((2 * mc.obs.r_o - 1) ** 2, dtype=bool)
    with session(NetConfig(mode="peer", connect=[endpoint])) as s:
        sub = s.declare_subscriber(keys.world_status(m), on_status)
        pubs = {
            (v, t): s.declare_publisher(keys.vehicle_key(m, v, t))
            for v in range(n)
            for t in ("pose", "scan", "map")
        }
        while not stop.is_set():
            k = world["step"]
            if k >= 5:
                for v in range(n):
                    for wild in (2**32 - 1, mc.k_max):
                        pubs[v, "pose"].put(codec.encode_pose(mid, v, 1, wild, 1, 1, 0, False))
                        pubs[v, "scan"].put(
                            codec.encode_scan(mid, v, 1, wild, 1, 1, mc.obs.r_s, mc.obs.r_o, z, o)
                        )
                    pubs[v, "map"].put(codec.encode_map(mid, v, 1, 2**32 - 1, MapKind.COUNTS, full))
                    pubs[v, "map"].put(codec.encode_map(mid, v, 1, k + 1, MapKind.COUNTS, full))
            time.sleep(0.01)
        del sub


def _garbage(endpoint, cfg, stop):
    mission = cfg.mission
    rng = np.random.default_rng(0)
    mid = codec.mission_id(mission)
    other = codec.mission_id("someone-else")
    counts = np.zeros((2, 32, 32), dtype=np.int64)
    bad = [
        codec.encode_map(other, 1, 1, 5, MapKind.COUNTS, counts + 50),  # another mission
        b"USVM" + bytes([7]) + codec.encode_map(mid, 1, 1, 5, MapKind.COUNTS, counts)[5:],  # bad version
        codec.encode_map(mid, 1, 1, 5, MapKind.COUNTS, np.zeros((2, 16, 32))),  # wrong shape
        codec.encode_map(mid, 1, 1, 5, MapKind.LOGODDS_F32, np.full((32, 32), np.inf)),  # non-finite
        codec.encode_map(mid, 1, 1, 5, MapKind.COUNTS, counts + 9)[:-7],  # truncated
        codec.encode_pose(mid, 9, 1, 5, 3, 3, 0, False),  # no such vehicle
    ]
    with session(NetConfig(mode="peer", connect=[endpoint])) as s:
        pubs = [
            s.declare_publisher(keys.vehicle_key(mission, v, t))
            for v in (0, 1)
            for t in ("map", "map/delta", "pose")
        ]
        while not stop.is_set():
            for p in pubs:
                p.put(bytes(rng.integers(0, 256, size=int(rng.integers(0, 200)), dtype=np.uint8)))
                p.put(bad[int(rng.integers(len(bad)))])
            time.sleep(0.01)


def test_garbage_publisher_is_dropped_counted_and_never_fused(tmp_path):
    cfg = SwarmConfig(
        mission="g1",
        scenario="small",
        policy="lawnmower",
        episode=4,
        step_period=0.02,
        overrides={"fusion": "evidence"},
    )
    result = _beside(cfg, tmp_path, _garbage)
    _is_the_simulators(cfg, tmp_path, result)  # nothing of it was fused
    dropped = _drops(tmp_path, 3)
    for reason in ("mission", "version", "shape", "payload"):
        assert dropped.get(reason, 0) > 0, dropped


def test_forged_wild_steps_are_dropped_counted_and_freeze_no_one(tmp_path):
    # episode 3 runs 35 steps: 30 of them under forgery, whatever the machine's speed
    cfg = SwarmConfig(
        mission="f1",
        scenario="small",
        policy="lawnmower",
        episode=3,
        step_period=0.02,
        overrides={"fusion": "evidence"},
    )
    result = _beside(cfg, tmp_path, _forge)
    _is_the_simulators(cfg, tmp_path, result)  # no vehicle froze, nothing forged was fused
    dropped = _drops(tmp_path, 3)
    assert dropped.get("step", 0) > 100 and dropped.get("counts", 0) > 10, dropped


def test_stopped_agents_rejoin_and_the_world_does_not_wait_for_them(tmp_path):
    # 64 x 64, three boats, episode 7: 206 steps undisturbed, 31 s at 0.15 s a step. At step
    # 10 agent 1 is stopped (SIGSTOP) for 6 s, agent 2 for 15 s: both outlive the 3 s lease (the
    # tokens vanish, the sessions drop) and agent 2 its world_timeout of 10 s too. Each must
    # catch up with the world's current step (its missed scans are gone for good) and move
    # again; the world waits for neither while they are stalled
    cfg = SwarmConfig(
        mission="s1",
        scenario="small",
        policy="lawnmower",
        episode=7,
        step_period=0.15,
        overrides={"fusion": "evidence", "width": 64, "height": 64, "k_max": 400},
    )
    sim, _ = simulate(cfg)
    undisturbed = int(sim["steps"][0]) * cfg.step_period
    at, events, timers = {"k": -1}, {}, []
    with LocalSwarm(cfg, tmp_path) as sw:

        def resume(v):
            os.kill(sw.agents[v].pid, signal.SIGCONT)
            events[f"resumed{v}"] = at["k"]

        def on_step(k):
            at["k"] = k
            at.setdefault("t0", time.monotonic())  # the mission's start: step 0
            if k >= 10 and "stopped" not in events:
                events["stopped"], events["t0"] = k, time.monotonic()
                for v, pause in ((1, 6.0), (2, 15.0)):
                    os.kill(sw.agents[v].pid, signal.SIGSTOP)
                    timers.append(threading.Timer(pause, resume, args=(v,)))
                    timers[-1].start()

        try:
            result = sw.follow(on_step)
        finally:
            for t in timers:
                t.cancel()
            for v in (1, 2):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(sw.agents[v].pid, signal.SIGCONT)
        took = time.monotonic() - at["t0"]
    assert "resumed1" in events and "resumed2" in events, events
    assert result["agent_exit_codes"] == [0, 0, 0] and not result["collided"], result
    assert took < 2 * undisturbed, (took, undisturbed, result["steps"])
    traj = swarm_traj(tmp_path)
    logs = _logs(tmp_path, 3)
    for v in (1, 2):
        k = events[f"resumed{v}"] + 10  # the world runs a few steps ahead of its log lines
        assert k + 10 < len(traj), (events, len(traj))
        assert (traj[k:, v] != traj[k, v]).any(), f"vehicle {v} never moved again after step {k}"
        status = json.loads(logs[v].split("status ", 1)[1].splitlines()[0])
        assert status["clock_jumps"] >= 1 and status["missed_scans"] > 10, status
        assert status["step"] == result["steps"] or "mission over" in logs[v]
    # whether agent 2 saw its silence pass world_timeout depends on how soon after SIGCONT the
    # world's messages reach it; when it did, it held and came back instead of exiting
    assert "holding" not in logs[2] or "the world is back; rejoining" in logs[2]


def test_agents_hold_while_the_world_is_stopped_and_rejoin_when_it_returns(tmp_path):
    # the world stops (SIGSTOP) for 6 s at step 10 (of 42), longer than the agents'
    # world_timeout of 3 s and the 3 s lease: every agent says it holds, none exits, and the
    # mission goes on to find both targets
    cfg = SwarmConfig(
        mission="s2",
        scenario="small",
        policy="lawnmower",
        episode=2,
        step_period=0.05,
        world_timeout=3.0,
        overrides={"fusion": "evidence", "width": 64, "height": 64, "k_max": 400},
    )
    events = {}
    with LocalSwarm(cfg, tmp_path) as sw:

        def on_step(k):
            if k >= 10 and "stopped" not in events:
                events["stopped"] = k
                threading.Timer(6.0, os.kill, args=(sw.world.pid, signal.SIGCONT)).start()
                os.kill(sw.world.pid, signal.SIGSTOP)

        result = sw.follow(on_step)
    assert events and result["agent_exit_codes"] == [0, 0, 0], result
    assert result["found"] and not result["collided"], result
    for log in _logs(tmp_path, 3):
        assert "no word from the world for 3 s; holding" in log and "the world is back; rejoining" in log


def _state(pid):
    """(state letter, parent pid) of a process, or None once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return fields[0], int(fields[1])


def _running(pid):
    st = _state(pid)
    return st is not None and st[0] != "Z"


def _children(pid):
    """Pids of the live (not zombie) processes whose parent is ``pid``."""
    return [
        int(d)
        for d in os.listdir("/proc")
        if d.isdigit() and _running(d) and (_state(d) or ("", 0))[1] == pid
    ]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGKILL])
def test_a_signal_to_the_launcher_leaves_no_process(tmp_path, sig):
    # a long mission (paper-c2, 3 boats): the launcher is signalled once the world and every
    # agent run; SIGTERM and SIGINT stop them in order, SIGKILL through the children's
    # parent-death signal
    args = [
        sys.executable,
        "-m",
        "usv_swarm",
        "swarm",
        "--scenario",
        "paper-c2",
        "--vehicles",
        "3",
        "--seed",
        "24",
        "--out",
        str(tmp_path),
    ]
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        line = p.stdout.readline()
        assert re.match(
            r"swarm: mission m24, 3 vehicles; Zenoh clients connect to tcp/127\.0\.0\.1:\d+$", line
        ), line
        deadline = time.monotonic() + 60
        while len(kids := _children(p.pid)) < 4 and time.monotonic() < deadline:
            time.sleep(0.2)
        assert len(kids) == 4, kids
        while "agent" not in (tmp_path / "agent2.log").read_text() and time.monotonic() < deadline:
            time.sleep(0.2)
        p.send_signal(sig)
        p.wait(timeout=30)
        deadline = time.monotonic() + 10
        while any(_running(k) for k in kids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not [k for k in kids if _running(k)]
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
