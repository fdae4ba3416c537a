import json
import subprocess
import sys

import numpy as np
import pytest

from runtime.mission import scenario
from trainer.compare import PAPER_SCENARIOS, compare, format_rows, paired, scenario_names
from trainer.evaluate import run


def _outcomes(episodes, times, success, collided, field_times=None):
    n = len(times)
    return {
        "episode": np.asarray(episodes),
        "search_time": np.asarray(times),
        "success": np.asarray(success),
        "collided": np.asarray(collided),
        "field_time": np.asarray(field_times if field_times is not None else times),
        "field_success": np.zeros(n, bool),
    }


def test_paired_difference_and_its_standard_error_by_hand():
    a = _outcomes([7, 8, 9, 10], [100, 200, 300, 500], [1, 1, 1, 0], [0, 0, 0, 1])
    b = _outcomes([7, 8, 9, 10], [110, 200, 320, 470], [1, 1, 0, 0], [0, 0, 0, 0])
    r = paired(a, b, "paper")
    d = np.array([-10.0, 0.0, -20.0, 30.0])
    assert r["diff"] == pytest.approx(d.mean())
    assert r["se"] == pytest.approx(d.std(ddof=1) / 2.0)
    assert r["policy_mean"] == 275.0 and r["against_mean"] == 275.0
    assert r["policy_accuracy"] == 0.75 and r["against_accuracy"] == 0.5
    assert r["policy_collisions"] == 0.25 and r["against_collisions"] == 0.0
    assert r["same_end"] == 0.25 and r["episodes"] == 4 and r["first_episode"] == 7
    # the field protocol compares the field times
    f = paired(
        _outcomes([0, 1], [1, 1], [1, 1], [0, 0], [400, 500]),
        _outcomes([0, 1], [1, 1], [1, 1], [0, 0], [450, 450]),
        "field",
    )
    assert f["diff"] == 0.0 and f["policy_mean"] == 450.0
    with pytest.raises(ValueError, match="same episodes"):
        paired(a, _outcomes([0, 1, 2, 3], [1, 1, 1, 1], [1] * 4, [0] * 4), "paper")


def test_scenario_names():
    assert scenario_names("paper") == list(PAPER_SCENARIOS) and len(PAPER_SCENARIOS) == 9
    assert scenario_names("small, paper-c2") == ["small", "paper-c2"]
    with pytest.raises(ValueError):
        scenario_names(" , ")


def test_a_policy_against_itself_differs_by_nothing():
    rows = compare(["small"], "coverage", "coverage", range(3, 7), workers=1, progress=False)
    (r,) = rows
    assert r["diff"] == 0.0 and r["se"] == 0.0 and r["same_end"] == 1.0
    assert r["first_episode"] == 3 and r["episodes"] == 4
    assert "small" in format_rows(rows, "coverage", "coverage")
    with pytest.raises(ValueError, match="--against-model"):
        compare(
            ["small"], "coverage", "lawnmower", range(2), against_model="models/ddqn.onnx", progress=False
        )


def test_both_sides_run_under_the_models_fusion_mode():
    (r,) = compare(["small"], "lawnmower", "ddqn", range(2), workers=1, progress=False)
    assert r["policy_fusion"] == r["against_fusion"] == "evidence"  # the shipped model's mode
    assert r["against_model"].endswith(".onnx") and "model" not in r
    (g,) = compare(["small"], "lawnmower", "coverage", range(2), workers=1, progress=False)
    assert g["policy_fusion"] == g["against_fusion"] == scenario("small").fusion


def test_episodes_from_e_are_the_same_episodes_as_in_a_run_from_zero():
    cfg = scenario("small")
    tail = run(cfg, "lawnmower", range(4, 7), progress=False)
    whole = run(cfg, "lawnmower", range(7), progress=False)
    for k in ("episode", "search_time", "success", "collided"):
        assert np.array_equal(tail[k], whole[k][4:]), k


def test_compare_cli_writes_rows_and_the_plot(tmp_path):
    js, png = tmp_path / "c.json", tmp_path / "c.png"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "usv_swarm",
            "compare",
            "--policy",
            "revisit",
            "--scenario",
            "small",
            "--episodes",
            "4",
            "--first-episode",
            "20",
            "--workers",
            "1",
            "--json",
            str(js),
            "--plot",
            str(png),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    (row,) = json.loads(js.read_text())
    assert row["policy"] == "revisit" and row["against"] == "lawnmower"
    assert row["first_episode"] == 20 and row["episodes"] == 4
    assert row["diff"] == pytest.approx(row["policy_mean"] - row["against_mean"])
    assert "episodes 20..23" in r.stdout
    assert png.stat().st_size > 1000
    bad = subprocess.run(
        [sys.executable, "-m", "usv_swarm", "compare", "--policy", "revisit", "--scenario", "nowhere"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode != 0 and "Traceback" not in bad.stderr
