"""The swarm on real ArduPilot Rover SITL boats: figures per boat count. Prints them and the
machine; never fails a build.

For each boat count, one mission of the small scenario (episode ``--episode``) on cold-started
SITL motorboats (tests/e2e/sitl_harness.py: start.sh, router, bridges, agents, SERIAL1 watchers),
and the in-process lock-step simulator on the same episode (same scenario, boat count, lawnmower,
field protocol). With ``--kill`` one more 3-boat mission kills vehicle 1's agent at step 10 and
restarts it once its boat holds.

* arm time: the bridge's own count from its start to GUIDED and armed held (status ``armed_s``);
* found step: the first step whose commands' declared cells hold every target; field step: the
  step at which the bridges' field rule ended the mission (the largest over the boats);
* wall: from the first command to the last bridge's exit;
* s/cell: per boat, (time of its last command - its first) / (its last step - its first);
* kill-to-HOLD: SIGKILL of the agent to the first HOLD heartbeat on the boat's SERIAL1;
  restart-to-moving: the restarted process's spawn to the first SERIAL1 position faster than
  1 m/s; restart-to-step: to its first command;
* cross-track error: per boat, the distance of every position the autopilot reported in GUIDED
  (SERIAL1) from the straight line through the two targets it held last (its previous and its
  present one; on a straight leg, the leg; a turn counts too): mean, 95th percentile and
  largest, metres; targets outside the area: those the
  autopilot held in GUIDED during the search that are not a cell centre inside it (0 expected);
* with ``--end-mode RTL``: each boat's distance from its home (its SITL's start) at the end of
  ``--watch-after`` seconds after the mission; with ``--mode mission``: the end reason.

``--wind`` sets SITL's SIM_WIND_SPD (m/s, steady, ``--wind-dir`` degrees, where it blows from)
and ``--current`` its water current, SIM_TIDE_SPEED (m/s, ``--current-dir``), on every boat once
its bridge is up.

    USV_SITL_DIR=../shared/sitl python bench/sitl_bench.py [--boats 3,1] [--speedup 10] [--kill] [--lead-cells 1]
    python bench/sitl_bench.py --boats 3 --wind 5 --end-mode RTL --watch-after 40
    python bench/sitl_bench.py --boats 1 --mode mission --max-missed 1e-9   # the whole plan flown
    python bench/sitl_bench.py --boats 3 --speedup 1 --time-limit 60
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from machine import machine

from runtime.policies import make_policy
from sim_bridge.batch import BatchCore
from sim_bridge.rollout import run_batch
from tests.e2e.sitl_harness import MODES, run_mission, sitl_dir


def lockstep(run) -> dict:
    """The in-process lock-step simulator on the run's episode."""
    mc = run.cfg.mission_config().replace(protocol="field")
    res = run_batch(BatchCore(mc, 1), make_policy("lawnmower"), [run.cfg.episode])
    return {"found": int(res["search_time"][0]), "field": int(res["field_time"][0])}


def figures(run) -> dict:
    n = run.cfg.mission_config().n_vehicles
    arm = [run.status[i][-1].get("armed_s", float("nan")) for i in range(n)]
    per_cell = []
    for i in range(n):
        (t0, k0), (t1, k1) = run.steps[i][0], run.steps[i][-1]
        per_cell.append((t1 - t0) / max(k1 - k0, 1))
    first = min(s[0][0] for s in run.steps.values())
    out = {
        "arm_s": arm,
        "found": run.found_step,
        "field": max(run.status[i][-1]["step"] for i in range(n)),
        "wall_s": run.ended - first,
        "s_per_cell": per_cell,
        "codes_ok": all(c == 0 for c in run.codes.values()),
    }
    out["xte_m"], out["outside"] = [], 0
    mc, geo = run.cfg.mission_config(), run.geo
    for i in range(n):
        xte, ws = [], run.watchers[i]
        with ws.lock:
            targets = [(t, *geo.to_grid(la, lo)) for t, la, lo in ws.targets]
            positions = [(t, *geo.to_grid(la, lo)) for t, la, lo, _ in ws.positions]
        start = run.steps[i][0][0] + 0.5  # before its first command the target is where it armed
        targets = [
            (t, x, y) for t, x, y in targets if start < t < run.ended and ws.mode_at(t) == MODES["GUIDED"]
        ]
        for _, x, y in targets:
            inside = 0 <= round(x) < mc.width and 0 <= round(y) < mc.height
            out["outside"] += not (inside and abs(x - round(x)) < 0.05 and abs(y - round(y)) < 0.05)
        legs = [targets[k] for k in range(len(targets)) if k == 0 or targets[k][1:] != targets[k - 1][1:]]
        for t, x, y in positions:
            held = [leg for leg in legs if leg[0] <= t]
            if len(held) < 2 or ws.mode_at(t) != MODES["GUIDED"] or t > run.ended:
                continue
            a, b, p = np.array(held[-2][1:]), np.array(held[-1][1:]), np.array([x, y])
            d = (b - a) / max(float(np.linalg.norm(b - a)), 1e-9)
            xte.append(abs(float(d[0] * (p - a)[1] - d[1] * (p - a)[0])) * geo.cell_m)  # off the line
        out["xte_m"].append(xte)
    out["home_m"] = []
    for i, home in enumerate(run.homes):
        with run.watchers[i].lock:
            last = run.watchers[i].positions[-1] if run.watchers[i].positions else None
        if last is not None:
            x0, y0 = geo.to_grid(home[0], home[1])
            x1, y1 = geo.to_grid(last[1], last[2])
            out["home_m"].append(float(np.hypot(x1 - x0, y1 - y0)) * geo.cell_m)
    out["ended"] = [run.status[i][-1].get("ended") for i in range(n)]
    k = run.kill
    if "restart" in k:
        out["kill_to_hold_s"] = k["hold"] - k["at"]
        moving = run.watchers[1].moving_after(k["restart"])
        out["restart_to_moving_s"] = moving - k["restart"] if moving else float("nan")
        after = [t for t, s in run.steps[1] if t > k["restart"]]
        out["restart_to_step_s"] = after[0] - k["restart"] if after else float("nan")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--boats", default="3,1")
    ap.add_argument("--speedup", type=int, default=10)
    ap.add_argument("--episode", type=int, default=0)
    ap.add_argument("--kill", action="store_true")
    ap.add_argument(
        "--lead-cells", type=int, default=1, help="bridge.lead_cells (0: steer for the cell itself)"
    )
    ap.add_argument("--wind", type=float, default=0.0, help="SITL's SIM_WIND_SPD, m/s")
    ap.add_argument("--wind-dir", type=float, default=90.0, help="SIM_WIND_DIR, degrees (from)")
    ap.add_argument("--current", type=float, default=0.0, help="SITL's SIM_TIDE_SPEED (water current), m/s")
    ap.add_argument("--current-dir", type=float, default=0.0, help="SIM_TIDE_DIR, degrees")
    ap.add_argument("--end-mode", choices=["HOLD", "RTL"], default="HOLD")
    ap.add_argument("--mode", choices=["guided", "mission"], default="guided")
    ap.add_argument("--watch-after", type=float, default=0.0, help="watch the boats this long after the end")
    ap.add_argument("--time-limit", type=float, default=240.0, help="bridge.time_limit_s")
    ap.add_argument(
        "--max-missed",
        type=float,
        default=0.01,
        help="the completion test's max_missed (1e-9: fly the whole plan)",
    )
    a = ap.parse_args()
    folder = sitl_dir()
    if folder is None:
        print("no SITL bundle ($USV_SITL_DIR or <repo>/../shared/sitl); nothing to measure")
        return
    print(
        f"machine: {machine()}; SITL speedup {a.speedup}; small scenario, episode {a.episode}; "
        f"lead_cells {a.lead_cells}; wind {a.wind} m/s from {a.wind_dir} deg; current {a.current} m/s "
        f"towards {a.current_dir} deg; end mode {a.end_mode}; "
        f"bridge mode {a.mode}"
    )
    sea = {
        **({"SIM_WIND_SPD": a.wind, "SIM_WIND_DIR": a.wind_dir} if a.wind else {}),
        **({"SIM_TIDE_SPEED": a.current, "SIM_TIDE_DIR": a.current_dir} if a.current else {}),
    }
    bridge = {
        "lead_cells": a.lead_cells,
        "end_mode": a.end_mode,
        "mode": a.mode,
        "time_limit_s": a.time_limit,
        "failsafe_s": max(5.0, 3.0 * a.speedup),
    }
    jobs = [(int(n), 0) for n in a.boats.split(",")] + ([(3, 10)] if a.kill else [])
    for n, kill in jobs:
        with tempfile.TemporaryDirectory() as tmp:
            run = run_mission(
                folder,
                n,
                Path(tmp),
                a.speedup,
                a.episode,
                kill_at=kill,
                sim_params=sea or None,
                watch_after_s=a.watch_after,
                timeout=a.time_limit + 120.0,
                overrides={"max_missed": a.max_missed},
                **bridge,
            )
            f, ref = figures(run), lockstep(run)
        arm = ", ".join(f"{v:.1f}" for v in f["arm_s"])
        cell = ", ".join(f"{v:.2f}" for v in f["s_per_cell"])
        print(
            f"{n} boat(s){' (kill and restart)' if kill else ''}: arm {arm} s; found at step {f['found']} "
            f"(lock-step {ref['found']}), field rule at step {f['field']} (lock-step {ref['field']}); "
            f"wall {f['wall_s']:.1f} s; s/cell {cell} (mean {np.mean(f['s_per_cell']):.2f}); "
            f"all exited 0: {f['codes_ok']}",
            flush=True,
        )
        xte = "; ".join(
            f"{np.mean(x):.2f} / {np.percentile(x, 95):.2f} / {np.max(x):.2f}" if x else "none"
            for x in f["xte_m"]
        )
        print(
            f"  cross-track error per boat, mean / p95 / max m: {xte}; targets outside the area: "
            f"{f['outside']}; ended: {f['ended']}; SITL read back {run.sim_params}",
            flush=True,
        )
        if a.end_mode == "RTL" or a.watch_after:
            home = ", ".join(f"{d:.1f}" for d in f["home_m"])
            print(f"  {a.watch_after:.0f} s after the end, metres from home per boat: {home}", flush=True)
        if kill:
            print(
                f"  kill-to-HOLD {f['kill_to_hold_s']:.2f} s, restart-to-moving {f['restart_to_moving_s']:.2f} s, "
                f"restart-to-step {f['restart_to_step_s']:.2f} s",
                flush=True,
            )


if __name__ == "__main__":
    main()
