import json
import subprocess
import sys


def run(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "runtime.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=120
    )


def test_sim_writes_outcome_and_png(tmp_path):
    png, js = tmp_path / "ep.png", tmp_path / "ep.json"
    r = run("sim", "--scenario", "small", "--episode", "2", "--png", str(png), "--json", str(js))
    assert r.returncode == 0, r.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out = json.loads(js.read_text())
    assert out["scenario"] == "small" and out["episode"] == 2
    assert 1 <= out["search_time"] <= 300
    # same seed, same episode
    run("sim", "--scenario", "small", "--episode", "2", "--png", str(png), "--json", str(tmp_path / "b.json"))
    assert json.loads((tmp_path / "b.json").read_text()) == out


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
    assert r.returncode == 0, r.stderr
    out = json.loads(js.read_text())
    assert out["fusion"] == "evidence" and out["policy"] == "ddqn" and 1 <= out["search_time"] <= 500


def test_bad_input_is_one_clear_line_and_nonzero():
    for args in (
        ["sim", "--scenario", "atlantis"],
        ["sim", "--policy", "teleport"],
        ["sim", "--episode", "-1"],
        ["sim", "--policy", "lawnmower", "--model", "models/ddqn.onnx"],
        ["sim", "--policy", "ddqn", "--model", "no/such.onnx"],
        ["train", "--scenario", "small", "--steps", "10", "--out", "unused", "--prior-bonus", "0.5"],
    ):
        r = run(*args)
        assert r.returncode != 0
        errors = [line for line in r.stderr.splitlines() if line.startswith("Error")]
        assert len(errors) == 1, r.stderr
        assert "Traceback" not in r.stderr


def test_scenarios_lists_every_paper_scenario():
    r = run("scenarios")
    assert r.returncode == 0
    for name in ["paper-t1", "paper-t6", "paper-c2", "paper-c4", "small"]:
        assert name in r.stdout
