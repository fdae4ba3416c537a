import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sim_bridge.swarm import free_port
from usv_swarm.cli import EXIT_CODES, main


def run(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "usv_swarm", *args], capture_output=True, text=True, cwd=cwd, timeout=120
    )


def test_sim_writes_outcome_and_png(tmp_path):
    png, js = tmp_path / "ep.png", tmp_path / "ep.json"
    r = run("sim", "--scenario", "small", "--episode", "2", "--png", str(png), "--json", str(js))
    assert r.returncode in (0, 3), r.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out = json.loads(js.read_text())
    assert r.returncode == (0 if out["success"] else 3)  # a failed mission exits 3, as swarm does
    assert out["model"] is None
    assert out["scenario"] == "small" and out["episode"] == 2
    assert 1 <= out["search_time"] <= 300
    # same seed, same episode
    run("sim", "--scenario", "small", "--episode", "2", "--png", str(png), "--json", str(tmp_path / "b.json"))
    assert json.loads((tmp_path / "b.json").read_text()) == out


@pytest.mark.parametrize("protocol", ["paper", "field"])
def test_sims_words_json_and_exit_status_say_one_thing(tmp_path, protocol):
    """The printed verdict, the JSON's ``mission_success`` and the exit status agree, in the
    words of the protocol that ran (the field's never speaks of ground-truth finding)."""
    for episode in range(3):
        js = tmp_path / f"{episode}.json"
        r = run(
            "sim",
            "--scenario",
            "small",
            "--policy",
            "random",
            "--protocol",
            protocol,
            "--episode",
            str(episode),
            "--png",
            str(tmp_path / "p.png"),
            "--json",
            str(js),
        )
        out, line = json.loads(js.read_text()), r.stdout.splitlines()[0]
        ok = out["success"] if protocol == "paper" else out["field_success"]
        assert out["mission_success"] == ok and r.returncode == (0 if ok else 3), (r.returncode, line)
        assert (": success;" in line) == ok and (": failure;" in line) != ok, line
        assert f"{protocol} protocol" in line
        assert ("the swarm" in line) == (protocol == "field") and ("found in" in line) == (
            protocol == "paper"
        )


def test_sim_plays_the_shipped_model_in_its_own_layout_and_fusion(tmp_path):
    js = tmp_path / "d.json"
    r = run(
        "sim",
        "--scenario",
        "paper-c2",
        "--policy",
        "ddqn",
        "--png",
        str(tmp_path / "d.png"),
        "--json",
        str(js),
    )
    assert r.returncode in (0, 3), r.stderr
    out = json.loads(js.read_text())
    assert out["fusion"] == "evidence" and out["policy"] == "ddqn" and 1 <= out["search_time"] <= 500
    # which model ran: its path and a hash of the file, in the output and the JSON
    assert Path(out["model"]).name == "ddqn.onnx" and len(out["model_sha256"]) == 16
    assert f"(model {out['model']})" in r.stdout


def test_bad_input_is_one_clear_line_and_nonzero():
    for args in (
        ["sim", "--scenario", "atlantis"],
        ["sim", "--policy", "teleport"],
        ["sim", "--episode", "-1"],
        ["sim", "--policy", "lawnmower", "--model", "models/ddqn.onnx"],
        ["sim", "--policy", "ddqn", "--model", "no/such.onnx"],
        ["train", "--scenario", "small", "--steps", "10", "--out", "unused", "--gamma", "1.5"],
    ):
        r = run(*args)
        assert r.returncode == 2, (args, r.stderr)
        errors = [line for line in r.stderr.splitlines() if line.startswith("Error")]
        assert len(errors) == 1, r.stderr
        assert "Traceback" not in r.stderr


def test_a_missing_model_named_by_the_environment_says_so(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "usv_swarm", "sim", "--policy", "ddqn", "--png", str(tmp_path / "p.png")],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "USV_SWARM_MODEL": str(tmp_path / "gone.onnx")},
    )
    line = _one_error(r, 2)
    assert "gone.onnx" in line and "$USV_SWARM_MODEL" in line, line


def test_scenarios_lists_every_paper_scenario():
    r = run("scenarios")
    assert r.returncode == 0
    for name in ["paper-t1", "paper-t6", "paper-c2", "paper-c4", "small"]:
        assert name in r.stdout


def _one_error(r, code: int) -> str:
    """The single error line of a command that must exit ``code`` with no usage banner."""
    assert r.returncode == code, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and "Usage:" not in r.stderr, r.stderr
    (line,) = [x for x in r.stderr.splitlines() if x.strip() and "%|" not in x]
    assert line.startswith("Error: "), r.stderr
    return line


def test_a_bad_config_or_model_is_exit_2_without_a_usage_banner(tmp_path):
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"vehicles": "five"}))
    assert "vehicles: expected a valid integer" in _one_error(run("world", "--config", str(cfg)), 2)
    cfg.write_text(
        json.dumps({"policy": "ddqn", "model": "models/ddqn-local.onnx", "overrides": {"fusion": "evidence"}})
    )
    assert "fusion 'consensus' in the model" in _one_error(
        run("agent", "--vehicle", "0", "--config", str(cfg)), 2
    )


def test_zenoh_failures_are_one_line_and_exit_1(tmp_path):
    port = free_port()
    cfg = tmp_path / "client.json"
    cfg.write_text(json.dumps({"net": {"mode": "client", "connect": [f"tcp/127.0.0.1:{port}"]}}))
    for cmd in ("agent", "world"):
        args = [cmd, "--config", str(cfg)] + (["--vehicle", "0"] if cmd == "agent" else [])
        line = _one_error(run(*args), 1)
        assert f"zenoh client session could not open (connect tcp/127.0.0.1:{port})" in line, line
    assert "bogus" in _one_error(run("router", "--listen", "bogus/127.0.0.1:1"), 1)
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        taken = busy.getsockname()[1]
        assert "Address already in use" in _one_error(run("router", "--listen", f"tcp/127.0.0.1:{taken}"), 1)


def test_world_with_no_agents_runs_nothing_and_keeps_the_last_result(tmp_path):
    out = tmp_path / "swarm"
    out.mkdir()
    (out / "result.json").write_text('{"earlier": true}')
    cfg = tmp_path / "w.json"
    cfg.write_text(
        json.dumps(
            {
                "start_timeout": 1.0,
                "out": str(out),
                "net": {"mode": "router", "listen": [f"tcp/127.0.0.1:{free_port()}"]},
            }
        )
    )
    r = run("world", "--config", str(cfg))
    assert r.returncode == 1, r.stdout + r.stderr
    assert "no agent" in r.stdout and "step 0" not in r.stdout
    assert json.loads((out / "result.json").read_text()) == {"earlier": True}


def test_swarm_refuses_before_starting_anything(tmp_path):
    out = tmp_path / "s"
    t0 = time.monotonic()
    assert "cannot place 60 vehicles" in _one_error(
        run("swarm", "--vehicles", "60", "--scenario", "small", "--out", str(out)), 2
    )
    assert "model file not found" in _one_error(
        run("swarm", "--policy", "ddqn", "--model", str(tmp_path / "none.onnx"), "--out", str(out)), 2
    )
    assert time.monotonic() - t0 < 60 and not (out / "world.log").exists()  # no process was started


def test_every_option_has_help_and_policy_is_a_choice():
    import click

    missing = []
    for name, cmd in main.commands.items():
        for p in cmd.params:
            if isinstance(p, click.Option) and not p.help:
                missing.append(f"{name} {p.opts[0]}")
            if p.name == "policy":
                assert isinstance(p.type, click.Choice) and "ddqn" in p.type.choices, name
    assert not missing, missing
    r = run("--help")
    assert "Exit status: 0" in r.stdout and EXIT_CODES.split()[2] in r.stdout


def test_json_dash_is_stdout_and_the_summary_goes_to_stderr(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "usv_swarm", "sim", "--policy", "lawnmower", "--png", "p.png", "--json", "-"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
    )
    assert r.returncode in (0, 3), r.stderr
    assert json.loads(r.stdout)["policy"] == "lawnmower" and "episode 0" in r.stderr
    assert not (tmp_path / "-").exists()


@pytest.mark.parametrize("bad", ["-1", "two"])
def test_a_bad_onnx_thread_count_is_refused(bad, monkeypatch):
    from runtime.policies.onnx import ORT_THREADS_ENV, ort_threads

    monkeypatch.setenv(ORT_THREADS_ENV, bad)
    with pytest.raises(ValueError, match=ORT_THREADS_ENV):
        ort_threads()
    monkeypatch.setenv(ORT_THREADS_ENV, "0")
    assert ort_threads() == 0


def test_homes_prints_one_home_per_boat_and_has_help(tmp_path):
    assert run("homes", "--help").returncode == 0
    cfg = tmp_path / "swarm.json"
    cfg.write_text(json.dumps({"scenario": "small", "vehicles": 4}))
    r = run("homes", "--config", str(cfg))
    lines = r.stdout.splitlines()
    assert r.returncode == 0 and [line.split(":")[0] for line in lines] == [f"vehicle {v}" for v in range(4)]
    assert len({line.split("=")[1] for line in lines}) == 4  # four boats, four homes
    assert _one_error(run("homes", "--config", str(tmp_path / "none.json")), 2).startswith("Error")


def test_a_bridge_with_no_autopilot_yet_retries_then_fails_as_a_runtime_error(tmp_path):
    """Nothing listens on the autopilot's port: the bridge says so once, asks again until
    ``ready_timeout_s`` and exits 1 (a runtime failure, not bad input) with one error line and
    none of pymavlink's own retry chatter; a connection string it cannot open is bad input (2)."""
    cfg = tmp_path / "swarm.json"
    cfg.write_text(
        json.dumps(
            {
                "scenario": "small",
                "bridge": {"ready_timeout_s": 2, "retry_s": 0.5},
                "net": {"mode": "client", "connect": ["tcp/127.0.0.1:1"]},
            }
        )
    )
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    r = run("bridge", "--vehicle", "0", "--mavlink", f"tcp:127.0.0.1:{port}", "--config", str(cfg))
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert r.returncode == 1 and "Traceback" not in r.stderr and "sleeping" not in r.stdout + r.stderr, (
        r.stderr
    )
    assert lines[-1].startswith("Error: no autopilot answers") and len(lines) <= 2, r.stderr
    assert all("no autopilot at" in x for x in lines[:-1]), r.stderr  # said once, while it waits
    _one_error(run("bridge", "--vehicle", "0", "--mavlink", "bogus:thing", "--config", str(cfg)), 2)


def test_the_readmes_per_process_commands_run_a_mission_from_usv_swarm_config(tmp_path):
    """``usv-swarm config`` writes the config; router, world and one agent per vehicle, each
    started as the README says, finish the mission and exit 0."""
    port = free_port()
    cfg = tmp_path / "swarm.json"
    r = run(
        "config",
        "--scenario",
        "small",
        "--vehicles",
        "2",
        "--mission",
        "readme",
        "--connect",
        f"tcp/127.0.0.1:{port}",
        "--out",
        str(cfg),
    )
    assert r.returncode == 0 and cfg.is_file(), r.stderr
    data = json.loads(cfg.read_text())
    data["out"] = str(tmp_path / "out")
    cfg.write_text(json.dumps(data))
    cmd = [sys.executable, "-m", "usv_swarm"]
    router = subprocess.Popen(
        [*cmd, "router", "--listen", f"tcp/127.0.0.1:{port}"], stdout=subprocess.PIPE, text=True
    )
    procs = [router]
    try:
        assert "router listening" in router.stdout.readline()
        world = subprocess.Popen([*cmd, "world", "--config", str(cfg)], stdout=subprocess.DEVNULL)
        procs += [world] + [
            subprocess.Popen(
                [*cmd, "agent", "--vehicle", str(i), "--config", str(cfg)], stdout=subprocess.DEVNULL
            )
            for i in range(2)
        ]
        codes = [p.wait(timeout=240) for p in procs[1:]]
    finally:
        for p in procs:
            p.terminate()
            p.wait(timeout=10)
    result = json.loads((tmp_path / "out" / "result.json").read_text())
    assert codes[1:] == [0, 0] and codes[0] == (0 if result["field_success"] else 3), (codes, result)


def test_every_subcommand_is_listed_where_its_module_keeps_it():
    import importlib

    from usv_swarm.cli import SUBCOMMANDS

    for module, names in SUBCOMMANDS.items():
        assert tuple(c.name for c in importlib.import_module(module).COMMANDS) == names
    assert main.list_commands(None) == [n for names in SUBCOMMANDS.values() for n in names]
    assert main.get_command(None, "no-such-command") is None
