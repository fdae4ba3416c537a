"""The ``train`` and ``export`` subcommands, run as a user runs them."""

import csv
import dataclasses
import json
import subprocess
import sys

import torch


def usv_swarm(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "usv_swarm", *args], capture_output=True, text=True, timeout=300
    )


def test_train_resume_and_export_from_the_command_line(tmp_path):
    out = tmp_path / "run"
    opts = ("--scenario", "small", "--eval-every", "0", "--num-envs", "4", "--threads", "1")
    common = (*opts, "--out", str(out))
    r = usv_swarm("train", "--steps", "600", *common)
    assert r.returncode == 0, r.stderr
    final = out / "final.pt"
    assert f"checkpoint: {final}" in r.stdout
    assert (out / "training_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    first = torch.load(final, weights_only=False)
    assert tuple(first["config"]["scenarios"]) == ("small",) and first["state"]["step"] >= 600
    assert first["state"]["grad_steps"] > 0  # learning started within the run
    rows = len(list(csv.DictReader((out / "log.csv").open())))

    # resume continues the same run to the new total and appends to its log; the replay buffer
    # starts empty, so 600 more steps let it refill past learning_start (256) and learn again
    r = usv_swarm("train", "--steps", "1200", "--resume", str(final), *common)
    assert r.returncode == 0, r.stderr
    resumed = torch.load(final, weights_only=False)
    assert resumed["state"]["step"] >= 1200 and resumed["state"]["grad_steps"] > first["state"]["grad_steps"]
    assert resumed["config"]["total_steps"] == 1200
    log = list(csv.DictReader((out / "log.csv").open()))
    assert len(log) > rows and int(log[-1]["step"]) == resumed["state"]["step"]

    onnx = tmp_path / "m.onnx"
    r = usv_swarm("export", str(final), str(onnx))
    assert r.returncode == 0, r.stderr
    meta = json.loads(onnx.with_suffix(".json").read_text())
    assert meta["scenarios"] == "small" and int(meta["obs_size"]) > 0 and onnx.stat().st_size > 0


def test_an_unknown_training_scenario_is_one_clear_error(tmp_path):
    r = usv_swarm("train", "--scenario", "small,atlantis", "--steps", "10", "--out", str(tmp_path / "x"))
    assert r.returncode == 2, r.stderr
    assert "unknown scenario 'atlantis'" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x").exists()  # refused before anything is written


def test_train_options_is_made_from_its_config_and_runs(tmp_path):
    from trainer.options_config import OptionTrainConfig
    from trainer.train_commands import field_help

    helps = field_help(OptionTrainConfig)
    r = usv_swarm("train-options", "--help")
    assert r.returncode == 0
    text = " ".join(r.stdout.split())
    for name in (f.name for f in dataclasses.fields(OptionTrainConfig)):
        assert "--" + name.replace("_", "-") in r.stdout and helps[name][:30] in text
    out = tmp_path / "run"
    args = ("--scenarios", "small", "--num-envs", "2", "--learning-starts", "100", "--batch-size", "32")
    r = usv_swarm("train-options", *args, "--total-decisions", "300", "--eval-every", "0", "--out", str(out))
    assert r.returncode == 0, r.stderr
    ck = torch.load(out / "last.pt", weights_only=False)
    assert ck["config"]["num_envs"] == 2 and tuple(ck["config"]["scenarios"]) == ("small",)
    assert ck["state"]["decisions"] >= 300 and ck["state"]["grad_steps"] > 0
    bad = usv_swarm("train-options", "--gamma", "0", "--out", str(out))
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0 and "gamma" in bad.stderr
