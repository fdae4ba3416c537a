import json
import subprocess
import sys

import numpy as np
import pytest

from runtime.mission import scenario
from trainer.evaluate import SUMMARY_KEYS, run, summarize
from trainer.reproduce import evaluate_table, markdown


def test_metric_arithmetic_on_hand_made_outcomes():
    cfg = scenario("paper-c2")
    res = {
        "search_time": np.array([100, 200, 500, 300]),
        "success": np.array([True, True, False, False]),
        "exact": np.array([True, False, False, False]),
        "collided": np.array([False, False, False, True]),
        "field_time": np.array([400, 500, 500, 500]),
        "field_success": np.array([True, False, False, False]),
        "bound": np.array([50, 100, 100, 150]),
    }
    s = summarize(res, cfg, "x")
    assert s["search_time_mean"] == 275.0
    assert s["search_time_median"] == 250.0
    assert s["search_time_p90"] == pytest.approx(440.0)  # numpy's linear interpolation
    assert s["accuracy"] == 0.5 and s["exact_rate"] == 0.25 and s["collision_rate"] == 0.25
    assert s["sweep_bound_mean"] == 100.0
    assert s["time_over_bound_mean"] == pytest.approx((2 + 2 + 5 + 2) / 4)
    f = summarize(res, scenario("paper-c2", protocol="field"), "x")
    assert f["search_time_mean"] == 475.0 and f["accuracy"] == 0.25
    assert set(SUMMARY_KEYS) <= set(s)


def test_same_seeds_same_results_whatever_the_workers():
    cfg = scenario("small")
    a = run(cfg, "coverage", range(6), workers=1, progress=False)
    b = run(cfg, "coverage", range(6), workers=2, batch=2, progress=False)
    for k in a:
        assert np.array_equal(a[k], b[k]), k


def test_same_seeds_same_table():
    rows1, _ = evaluate_table(2, ["random", "lawnmower"], 2, "consensus", "paper", workers=1)
    rows2, _ = evaluate_table(2, ["random", "lawnmower"], 2, "consensus", "paper", workers=2)
    assert rows1 == rows2
    md = markdown(2, rows1, ["random", "lawnmower"])
    assert "131 (100.0%)" in md and md.count("\n| 5 |") == 3


def test_eval_cli_json_and_plots(tmp_path):
    js = tmp_path / "e.json"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "usv_swarm",
            "eval",
            "--scenario",
            "small",
            "--policy",
            "lawnmower",
            "--episodes",
            "6",
            "--first-episode",
            "3",
            "--workers",
            "1",
            "--json",
            str(js),
            "--plots",
            str(tmp_path / "p"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    out = json.loads(js.read_text())
    assert set(SUMMARY_KEYS) <= set(out) and out["episodes"] == 6 and out["first_episode"] == 3
    assert "(3..8)" in r.stdout
    # the failures counted, every episode's row, the model (none for a planner), and the exit
    # status of a run with failures: 3, as a failed swarm mission
    rows = out["per_episode"]
    assert [row["episode"] for row in rows] == list(range(3, 9))
    assert out["failures"] == sum(not row["success"] for row in rows) and out["model"] is None
    assert np.mean([row["search_time"] for row in rows]) == pytest.approx(out["search_time_mean"])
    assert r.returncode == (3 if out["failures"] else 0), r.stderr
    assert (tmp_path / "p" / "uncertainty.png").stat().st_size > 1000
    assert (tmp_path / "p" / "episode0.png").stat().st_size > 1000
    bad = subprocess.run(
        [sys.executable, "-m", "usv_swarm", "eval", "--policy", "nope"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and "'nope' is not one of" in bad.stderr and "Traceback" not in bad.stderr


def test_reproduce_runs_what_it_labels_or_refuses_before_any_episode():
    from trainer.reproduce import table_policies

    # the shipped model was trained under evidence fusion: at the table's consensus it is refused
    with pytest.raises(
        ValueError,
        match="trained with evidence fusion and this table runs consensus: run it with --fusion evidence",
    ):
        table_policies(2, ["lawnmower", "ddqn"], "consensus", "paper")
    cfg, kwargs = table_policies(2, ["lawnmower", "ddqn"], "evidence", "paper")["ddqn"]
    assert cfg.fusion == "evidence" and kwargs["fusion"] == "evidence"
    cfg, _ = table_policies(2, ["ddqn"], "consensus", "paper", "models/ddqn-local.onnx")["ddqn"]
    assert cfg.fusion == "consensus"
    with pytest.raises(ValueError, match="unknown policy"):
        table_policies(2, ["teleport"], "consensus", "paper")
    rows, _ = evaluate_table(2, ["ddqn"], 1, "consensus", "paper", workers=1, model="models/ddqn-local.onnx")
    assert {r["fusion"] for r in rows} == {"consensus"} and rows[0]["model"] == "models/ddqn-local.onnx"
