"""End-to-end: real processes, real Zenoh sessions on loopback."""

import dataclasses
import json
import os
import re
import signal
import time

import numpy as np
import pytest

from runtime.mission import episode_seed
from runtime.policies import make_policy
from runtime.policies.lawnmower import strip_ranks
from runtime.swarm_config import NetConfig, SwarmConfig
from sim_bridge.batch import BatchCore
from sim_bridge.rollout import run_batch
from sim_bridge.swarm import LocalSwarm, launch
from trainer.evaluate import for_policy


def simulate(cfg: SwarmConfig):
    mc, kwargs = for_policy(cfg.mission_config(), cfg.policy, cfg.model, True)
    core = BatchCore(mc, 1)
    res = run_batch(core, make_policy(cfg.policy, **kwargs), [cfg.episode])
    return res, core.traj[0, : core.steps[0] + 1]


def swarm_traj(out):
    return np.array(json.loads((out / "episode.json").read_text())["trajectories"])


@pytest.mark.parametrize(
    "policy,episode,protocol",
    [
        ("lawnmower", 1, "paper"),
        ("coverage", 2, "paper"),
        ("lawnmower", 5, "field"),
        ("ddqn", 0, "paper"),
        ("revisit", 56, "paper"),  # pass-back revisits (81 vehicle-steps with a suspect), 76 steps
    ],
)
def test_lockstep_swarm_reproduces_the_simulator_exactly(tmp_path, policy, episode, protocol):
    cfg = SwarmConfig(
        mission=f"t{episode}",
        scenario="small",
        policy=policy,
        episode=episode,
        overrides={"fusion": "evidence", "protocol": protocol},
    )
    assert_lockstep(cfg, tmp_path)


def assert_lockstep(cfg: SwarmConfig, out) -> dict:
    """Run ``cfg`` as a swarm of processes and as one simulated episode: the same outcome."""
    result = launch(cfg, router=False, out=out, progress=False)
    sim, traj = simulate(cfg)
    assert result["steps"] == int(sim["steps"][0])
    assert result["search_time"] == int(sim["search_time"][0])
    assert result["found"] == bool(sim["found"][0]) and result["exact"] == bool(sim["exact"][0])
    assert result["field_time"] == int(sim["field_time"][0])
    assert result["field_success"] == bool(sim["field_success"][0])
    assert np.array_equal(swarm_traj(out), traj)
    assert result["agent_exit_codes"] == [0, 0, 0]
    assert (out / "episode.png").stat().st_size > 1000
    return result


def test_lockstep_agents_hold_and_fly_the_options_of_an_exported_option_model(tmp_path):
    from tests.trainer.option_models import gain_checkpoint
    from trainer.export import export

    gain_checkpoint(tmp_path / "o.pt")
    export(tmp_path / "o.pt", tmp_path / "o.onnx")
    cfg = SwarmConfig(
        mission="opt",
        scenario="small",
        policy="ddqn",
        model=str(tmp_path / "o.onnx"),
        episode=5,
        overrides={"fusion": "evidence", "protocol": "field"},
    )
    result = assert_lockstep(cfg, tmp_path / "run")
    assert result["field_success"]


def test_swarm_with_a_separate_router_completes(tmp_path):
    cfg = SwarmConfig(
        mission="r1",
        scenario="small",
        vehicles=4,
        policy="lawnmower",
        episode=3,
        overrides={"fusion": "evidence"},
    )
    result = launch(cfg, router=True, out=tmp_path, progress=False)
    assert result["success"]
    sim, _ = simulate(cfg)
    assert result["search_time"] == int(sim["search_time"][0])


def _kill_agent_2(cfg, out, at, restart_at=None):
    """Run the swarm; SIGKILL agent 2 at step ``at`` and, if asked, start it again later. The
    world's result, and the steps at which both happened."""
    events = {}
    with LocalSwarm(cfg, out) as sw:

        def on_step(k):
            if k >= at and "killed" not in events:
                os.kill(sw.agents[2].pid, signal.SIGKILL)
                events["killed"] = k
            if restart_at is not None and k >= restart_at and "restarted" not in events:
                sw.start_agent(2, tag="-restart")
                events["restarted"] = k

        return sw.follow(on_step), events


def test_kill_minus_nine_and_restart(tmp_path):
    # episode 24: the lawnmower needs 269 steps, so the mission is still on when the restarted
    # agent is up (episode 0 ends at step 91, and under load the restart came after the end)
    cfg = SwarmConfig(
        mission="k1",
        scenario="paper-c2",
        policy="lawnmower",
        episode=24,
        step_period=0.03,
        overrides={"fusion": "evidence"},
        net=NetConfig(lease_ms=1000),
    )
    result, events = _kill_agent_2(cfg, tmp_path, at=40, restart_at=80)
    assert events["killed"] and events["restarted"]
    # the others carried the mission on to its end without it (whether the targets are found in
    # time depends on how long the vehicle was gone; a strip lost for good is handed over, the
    # test below)
    assert not result["collided"] and (result["found"] or result["steps"] == 500), result
    log = (tmp_path / "agent2-restart.log").read_text()
    m = re.search(r"recovered (\d+) map\(s\) from the swarm, own evidence on (\d+) cells", log)
    assert m and int(m.group(1)) >= 1, log
    # its own observations before the kill came back from the others' copies
    assert int(m.group(2)) > 100, log
    codes = result["agent_exit_codes"]
    assert codes[2] == 0 and all(c == 0 for i, c in enumerate(codes) if i != 2)
    traj = swarm_traj(tmp_path)
    k0, k1 = events["killed"], events["restarted"]
    # the killed vehicle held its position while its agent was gone, and moved again once back
    assert (traj[k0 + 20 : k1 - 5, 2] == traj[k0 + 20, 2]).all()  # 20: the world can run ahead of its log
    assert (traj[-1, 2] != traj[k1, 2]).any()


def test_a_killed_agents_strip_is_handed_over_and_the_mission_finishes(tmp_path):
    # 60 x 40, three boats, strips [0, 20), [20, 40), [40, 60); episode 2 puts both targets in
    # the middle strip at (28, 19) and (34, 19), out of reach of the other two strips' lanes and
    # pass backs (x <= 26 and x >= 38). Its boat (vehicle 2, the middle one by start x) loses its
    # agent at once: only a hand-over can find them.
    cfg = SwarmConfig(
        mission="h2",
        scenario="small",
        policy="lawnmower",
        episode=2,
        step_period=0.02,
        overrides={"fusion": "evidence", "width": 60, "height": 40, "n_obstacles": 0, "k_max": 400},
        net=NetConfig(lease_ms=1000),
    )
    mc = cfg.mission_config()
    core = BatchCore(mc, 1)
    core.reset([episode_seed(mc.name, 2)], index=[0])
    assert strip_ranks(core.pos[0, :, 0])[2] == 1
    assert sorted(map(tuple, core.targets[0].tolist())) == [(28, 19), (34, 19)]
    result, events = _kill_agent_2(cfg, tmp_path, at=1)
    assert result["found"] and not result["collided"], result
    traj = swarm_traj(tmp_path)
    k0 = events["killed"]
    # the lost boat stayed where it was (a margin of 20 steps: the world may run ahead of its log)
    assert (traj[k0 + 20 :, 2] == traj[k0 + 20, 2]).all()
    # the neighbours (vehicle 1 in strip 0, vehicle 0 in strip 2) each sweep the near half after
    # their own strips; vehicle 0's lane in the right half, 7 from (28, 19), found both
    late = traj[result["search_time"] // 2 :]
    assert late[:, 0, 0].min() in range(29, 38) and late[:, 1, 0].max() < 40
    assert result["agent_exit_codes"][0] == 0 and result["agent_exit_codes"][1] == 0


def test_agents_hold_and_exit_when_the_world_disappears(tmp_path):
    cfg = SwarmConfig(
        mission="w1",
        scenario="paper-c2",
        policy="lawnmower",
        step_period=0.03,
        world_timeout=2.0,
        world_give_up=5.0,
        overrides={"fusion": "evidence"},
        net=NetConfig(lease_ms=1000),
    )
    with LocalSwarm(cfg, tmp_path) as sw:
        for line in sw.world.stdout:
            if line.startswith("world: step 20"):
                break
        sw.world.kill()
        t0 = time.monotonic()
        time.sleep(3.5)
        holding = [p.poll() is None for p in sw.agents]  # past world_timeout, they hold
        codes = [p.wait(timeout=20) for p in sw.agents]
        waited = time.monotonic() - t0
    assert holding == [True] * 5 and codes == [3] * 5
    assert 4.5 < waited < 15
    log = (tmp_path / "agent0.log").read_text()
    assert "no word from the world for 2 s; holding" in log and "for 5 s; exiting" in log


def test_agents_wait_while_the_world_waits_for_a_late_agent(tmp_path):
    # one agent never comes up: the world waits start_timeout for it, longer than the others'
    # world_timeout; the world's liveliness keeps them waiting, and the mission starts without it.
    # start_timeout leaves room for four agents to come up on a loaded 2-core machine: at 5 s one
    # CI run counted 3/5 (an agent still importing when the world stopped waiting)
    cfg = SwarmConfig(
        mission="w2",
        scenario="paper-c2",
        policy="lawnmower",
        step_period=0.03,
        world_timeout=2.0,
        start_timeout=15.0,
        overrides={"fusion": "evidence"},
        net=NetConfig(lease_ms=1000),
    )
    with LocalSwarm(cfg, tmp_path) as sw:
        sw.agents[1].kill()
        for line in sw.world.stdout:
            if "agents alive" in line:
                break
        assert line.startswith("world: 4/5 agents alive")
        for line in sw.world.stdout:
            if line.startswith("world: step 20"):
                break
        assert all(sw.agents[i].poll() is None for i in (0, 2, 3, 4))
    log = (tmp_path / "agent0.log").read_text()
    # a world whose session opens over world_timeout after the agent's (a loaded machine) is
    # held for until its token shows, before any step; once it shows, its wait for the late
    # agent is no silence (a hold then would end only at the mission's first step)
    assert "exiting" not in log
    if "no word from the world" in log:
        assert log.count("no word from the world") == 1 and "the world is back; rejoining at step -1" in log


def test_bad_config_is_one_clear_error(tmp_path):
    import subprocess
    import sys

    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"mission": "x", "speed_of_light": 3}))
    r = subprocess.run(
        [sys.executable, "-m", "usv_swarm", "agent", "--vehicle", "0", "--config", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "speed_of_light: unknown key" in r.stderr and "Traceback" not in r.stderr
    bad.write_text("{not json")
    r = subprocess.run(
        [sys.executable, "-m", "usv_swarm", "world", "--config", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "not valid JSON" in r.stderr
    ok = tmp_path / "ok.json"
    ok.write_text(dataclasses.replace(SwarmConfig(), scenario="atlantis").to_json())
    r = subprocess.run(
        [sys.executable, "-m", "usv_swarm", "agent", "--vehicle", "0", "--config", str(ok)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "unknown scenario" in r.stderr


def test_swarm_refuses_a_model_that_does_not_match(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    model = Path(__file__).parents[2] / "models" / "ddqn-local.onnx"  # trained under consensus fusion
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "usv_swarm",
            "swarm",
            "--policy",
            "ddqn",
            "--model",
            str(model),
            "--fusion",
            "evidence",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    # refused before any process starts (sim_bridge.swarm.validate): exit 2, no world log
    assert r.returncode == 2 and "fusion 'consensus' in the model, 'evidence' here" in r.stderr
    assert not (tmp_path / "world.log").exists()


def test_a_new_run_removes_the_files_of_an_earlier_one(tmp_path):
    from sim_bridge.swarm import LocalSwarm

    for stale in ("agent7.log", "result.json", "world.log"):
        (tmp_path / stale).write_text("earlier")
    (tmp_path / "notes.txt").write_text("mine")
    LocalSwarm(SwarmConfig(scenario="small"), tmp_path)  # not entered: no process starts
    assert sorted(p.name for p in tmp_path.iterdir()) == ["agents.json", "notes.txt", "world.json"]
