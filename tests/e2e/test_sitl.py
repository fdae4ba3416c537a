"""The bridge on real ArduPilot Rover SITL (motorboat frame): three cold-started boats at speedup
10 search the small scenario to the end by themselves; one run kills and restarts an agent.

Everything as docs/sitl.md runs it (tests/e2e/sitl_harness.py): ``start.sh`` per boat, a router,
``usv-swarm bridge`` and ``usv-swarm agent`` per boat; what the autopilots themselves report is
read on their SERIAL1. Skipped only where the SITL folder (``$USV_SITL_DIR`` or
``<repo>/../shared/sitl``) is absent.
"""

from pathlib import Path

import pytest

from sim_bridge.chart import area_file
from tests.e2e.sitl_harness import MODES, agent_status, run_mission, sitl_dir

FOLDER = sitl_dir()
pytestmark = pytest.mark.skipif(
    FOLDER is None,
    reason="no ArduPilot SITL bundle at $USV_SITL_DIR or <repo>/../shared/sitl (start.sh, bin/ardurover)",
)


def check_common(run, skip: dict[int, tuple[float, float]] | None = None) -> None:
    """``skip``: per vehicle, a time window whose GUIDED targets are the autopilot's own (a
    restarted bridge arms in GUIDED, and the autopilot then holds where it is); that bridge's
    station map holds only the scans since it started, and is not held to the targets."""
    mc = run.cfg.mission_config()
    n, w, h = mc.n_vehicles, mc.width, mc.height
    logs = "\n".join(f"--- {k}\n{v[-1500:]}" for k, v in sorted(run.logs.items()))
    # the mission ended by itself: every bridge and agent exited 0, nobody was stopped
    assert run.codes and all(c == 0 for c in run.codes.values()), f"{run.codes}\n{logs}"
    assert not run.leftover, f"processes left running: {run.leftover}"
    for i in range(n):
        assert "mission over (field rule)" in run.logs[f"bridge{i}"], logs
        # the bridge waited for a fix and held GUIDED and armed before the search
        assert "GUIDED and armed held after" in run.logs[f"bridge{i}"], logs
        ws = run.watchers[i]
        assert any(m == MODES["GUIDED"] and armed for _, m, armed in ws.modes)
        assert ws.modes[-1][1] == MODES["HOLD"], "the boat is left holding"
        # the targets the autopilot itself held in GUIDED once the search began: cell centres
        # of the area, never a point outside (before the first, it holds where it was armed)
        first = run.steps[i][0][0] + 0.5
        t0, t1 = (skip or {}).get(i, (0.0, 0.0))
        guided = [
            (lat, lon)
            for t, lat, lon in ws.targets
            if t > first and ws.mode_at(t) == MODES["GUIDED"] and not t0 <= t <= t1
        ]
        assert len(guided) > 10
        for lat, lon in guided:
            x, y = run.geo.to_grid(lat, lon)
            assert abs(x - round(x)) < 0.05 and abs(y - round(y)) < 0.05, (x, y)
            assert 0 <= round(x) < w and 0 <= round(y) < h, (x, y)
            assert mc.water[round(y), round(x)], (x, y)  # on a chart: water, never land
        last = run.status[i][-1]
        # every byte the firmware sent was a frame or its console text
        assert last["malformed"] == 0, last
        assert last["fix"] and last["armed"] and last["mode"] == "HOLD" and last["ended"] == "field rule"
    # every boat started in its own cell, from its real position (SITL's home per instance)
    starts = {tuple(run.status[i][0]["cell"]) for i in range(n)}
    assert len(starts) == n
    assert run.found_step >= 0, f"declared {run.declared}, targets {run.targets}"
    # the completion test ended it, on the station map every bridge keeps from the scans: the
    # stated confidence reached, and exactly the true targets declared
    ends = [run.status[i][-1]["completion"] for i in range(n)]
    assert any(
        e["complete"] and e["p_false"] <= mc.max_false and e["p_missed"] <= mc.max_missed for e in ends
    )
    assert all(set(e["declared"]) == run.targets for i, e in enumerate(ends) if i not in (skip or {})), (
        ends,
        run.targets,
    )


def test_three_cold_sitl_boats_search_to_the_end(tmp_path):
    # R_c 12 cells: with the scenario's 9 these lawnmower strips never bring two boats in range
    run = run_mission(FOLDER, 3, tmp_path, overrides={"obs": {"r_c": 12}})
    check_common(run)
    # every boat counts its own steps, and still each agent heard every other (nothing dropped
    # as "step") and fused the map of each boat that sailed within R_c for a while
    st = [agent_status(run.logs[f"agent{i}"]) for i in range(3)]
    met = [(i, j) for i in range(3) for j in range(3) if i < j and run.seconds_within(i, j, 11.0) >= 2.0]
    assert met, "no two boats came within R_c"
    for i, j in met:
        assert st[i]["fusions"][str(j)] > 0 and st[j]["fusions"][str(i)] > 0, (i, j, st)
    assert all("step" not in s["dropped"] for s in st), st
    # no boat stopped at every cell: the next waypoint went out before the boat reached the last
    # one, so the boats kept moving between the steps of a straight leg
    for i, ws in enumerate(run.watchers):
        t0, t1 = run.steps[i][0][0], run.steps[i][-1][0]
        moving = [v for t, *_, v in ws.positions if t0 < t < t1]
        assert sum(v > 1.0 for v in moving) > 0.8 * len(moving)


def test_a_killed_agent_holds_its_boat_and_the_restarted_one_resumes(tmp_path):
    silence = 3.0
    run = run_mission(FOLDER, 3, tmp_path, kill_at=10, agent_silence_s=silence)
    check_common(run)
    k = run.kill
    assert "hold" in k and "restart" in k, k
    # HOLD within the silence time of the agent's last command (plus the rest of the cell it was on)
    assert k["hold"] - k["at"] <= silence + 2.0, k
    # the restarted agent resumed the search: its boat moved again and its steps went on
    assert run.watchers[1].moving_after(k["restart"]) is not None
    after = [s for t, s in run.steps[1] if t > k["restart"]]
    assert after and after[-1] > k["step"] + 5


def test_the_autopilot_keeps_its_fence_and_holds_when_the_bridge_dies(tmp_path):
    """The bridge's safety lives on the autopilot: kill -9 of a bridge stops its boat within the
    failsafe's time, and a target far outside the area sent behind the bridge's back (another
    port of the autopilot) is stopped at the autopilot's fence."""
    speedup, failsafe_s, buffer_m = 10, 30.0, 10.0
    run = run_mission(
        FOLDER,
        2,
        tmp_path,
        speedup=speedup,
        kill_bridge_at=6,
        failsafe_s=failsafe_s,
        fence_buffer_m=buffer_m,
        timeout=150.0,
    )
    logs = "\n".join(f"--- {k}\n{v[-1500:]}" for k, v in sorted(run.logs.items()))
    for i in range(2):  # each bridge read its fence and failsafe back before arming
        assert "fence (4 vertices, HOLD on breach) and failsafe (HOLD after 30 s" in run.logs[f"bridge{i}"], (
            logs
        )
    k = run.kill
    assert "hold" in k and "rogue_end" in k, (k, logs)
    # the autopilot's own failsafe: HOLD within its timeout (in wall seconds at this speedup),
    # plus the heartbeats' period and the watcher's
    assert k["hold"] - k["at"] <= failsafe_s / speedup + 1.5, k
    assert k["guided"] is not None, "the autopilot never took GUIDED from the second port"
    mc, geo, ws = run.cfg.mission_config(), run.geo, run.watchers[1]
    with ws.lock:
        after = [(t, *geo.to_grid(lat, lon), v) for t, lat, lon, v in ws.positions if t > k["guided"]]
    assert after and max(v for *_, v in after) > 1.0, "the boat never went for the target"
    # never beyond the fence (the area's edge, half a cell out, plus the buffer), within 3 m
    out_m = max(max(-0.5 - y, -0.5 - x, x - mc.width + 0.5, y - mc.height + 0.5) for _, x, y, _ in after)
    assert out_m * geo.cell_m <= buffer_m + 3.0, out_m
    # and it stopped there: the last two seconds at a standstill
    assert all(v < 0.5 for t, *_, v in after if t > k["rogue_end"] - 2.0), after[-10:]


def test_a_stopped_bridge_says_its_boat_left_and_a_restarted_one_resumes_where_it_is(tmp_path):
    """SIGTERM to vehicle 1's bridge at step 10: it leaves its boat holding, says on the wire
    that the boat has left (its agent leaves the swarm, so the others take its strip over) and
    exits 0; started again, the bridge takes the mission up at its agent's step, not at step 1,
    the agent rejoins, and the mission ends by the field rule."""
    run = run_mission(FOLDER, 3, tmp_path, stop_bridge_at=10, overrides={"obs": {"r_c": 12}})
    k, logs = run.kill, run.logs
    # from the stop to the restarted bridge's first step of its own, the autopilot's own targets
    flown = [t for t, step in run.steps[1] if t > k.get("restart", 0.0) and step > k.get("step", 0) + 1]
    check_common(run, skip={1: (k.get("at", 0.0), (flown[0] if flown else run.ended) + 0.5)})
    assert k.get("stopped_code") == 0 and "restart" in k, k
    assert (
        "mission over (stopped)" in logs["bridge1"] and "its boat left (its bridge stopped)" in logs["agent1"]
    )
    assert "its boat is back" in logs["agent1"].split("its boat left (its bridge stopped)", 1)[1]
    resumed = [line for line in logs["bridge1"].splitlines() if "resuming the mission at step" in line]
    assert resumed and int(resumed[0].split("at step ")[1].split(",")[0]) >= k["step"] - 1, resumed
    assert any(st.get("state") == "left" for st in run.status[1]), "its status never said the boat left"
    # the restarted bridge flew on: its steps went on past the stop
    after = [s for t, s in run.steps[1] if t > k["restart"]]
    assert after and after[-1] > k["step"] + 5, (k, after[-5:])


def test_three_sitl_boats_search_the_bundled_bay_chart_to_the_end(tmp_path):
    """examples/bay.geojson (2 km x 1.5 km, 20 m cells, an island and a pier) on three cold SITL
    boats: every target the autopilots held lies on the chart's water, and the field rule ends it
    with exactly the true targets declared."""
    bay = Path(__file__).resolve().parents[2] / "examples" / "bay.geojson"
    area = area_file(bay, tmp_path)
    run = run_mission(
        FOLDER, 3, tmp_path, area=area, timeout=900.0, time_limit_s=840.0, overrides={"protocol": "field"}
    )
    check_common(run)
