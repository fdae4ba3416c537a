"""A swarm that loses a boat: real processes over Zenoh, one agent SIGKILLed for good.

For each episode it runs the local swarm (world + one agent process per vehicle, lock-step),
kills the agent of the vehicle whose strip is the middle one at step ``--kill-at`` (its boat
holds its position from then on), and records whether the others still found every target
(paper protocol) and when. Prints a table and the machine; ``--json`` writes the per-episode
results.

    python bench/lost_boat.py --scenario paper-c2 --episodes 10 --kill-at 20 [--json out/lost.json]
"""

from __future__ import annotations

import json
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

import click
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import machine

from runtime.mission import episode_seed
from runtime.policies.lawnmower import strip_ranks
from runtime.swarm_config import NetConfig, SwarmConfig
from sim_bridge.batch import BatchCore
from sim_bridge.swarm import LocalSwarm


def middle_vehicle(cfg: SwarmConfig) -> int:
    """The vehicle that plans the middle strip."""
    mc = cfg.mission_config()
    core = BatchCore(mc, 1)
    core.reset([episode_seed(mc.name, cfg.episode)], index=[0])
    ranks = strip_ranks(core.pos[0, :, 0])
    return int(np.flatnonzero(ranks == len(ranks) // 2)[0])


def one(cfg: SwarmConfig, kill_at: int, out: Path) -> dict:
    victim = middle_vehicle(cfg)
    events: dict[str, int] = {}
    t0 = time.monotonic()
    with LocalSwarm(cfg, out) as sw:

        def on_step(k: int) -> None:
            if k >= kill_at and "killed" not in events:
                os.kill(sw.agents[victim].pid, signal.SIGKILL)
                events["killed"] = k

        result = sw.follow(on_step)
    return {
        "episode": cfg.episode,
        "victim": victim,
        "killed_at": events.get("killed", -1),
        "found": bool(result["found"]),
        "search_time": int(result["search_time"]),
        "collided": bool(result["collided"]),
        "wall_s": round(time.monotonic() - t0, 1),
    }


@click.command()
@click.option("--scenario", default="paper-c2", show_default=True, help="Named scenario.")
@click.option("--policy", default="lawnmower", show_default=True, help="Agent policy.")
@click.option("--episodes", default=10, show_default=True, type=click.IntRange(1), help="Episodes 0..N-1.")
@click.option("--kill-at", default=20, show_default=True, type=click.IntRange(1), help="Step of the kill.")
@click.option(
    "--json", "json_out", type=click.Path(dir_okay=False, path_type=Path), help="Per-episode results."
)
def main(scenario: str, policy: str, episodes: int, kill_at: int, json_out: Path | None) -> None:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for e in range(episodes):
            cfg = SwarmConfig(
                mission=f"lost{e}",
                scenario=scenario,
                policy=policy,
                episode=e,
                step_period=0.01,
                overrides={"fusion": "evidence"},
                net=NetConfig(lease_ms=1000),
            )
            rows.append(one(cfg, kill_at, Path(tmp) / f"e{e}"))
            r = rows[-1]
            print(
                f"episode {e}: vehicle {r['victim']} killed at step {r['killed_at']}, "
                f"{'found' if r['found'] else 'not found'} at {r['search_time']} ({r['wall_s']} s)",
                flush=True,
            )
    found = np.array([r["found"] for r in rows])
    times = np.array([r["search_time"] for r in rows])
    print(
        f"{scenario} / {policy}, one boat of the middle strip lost at step {kill_at}, episodes 0..{episodes - 1}: "
        f"found {found.sum()} of {episodes}, mean search time {times.mean():.1f} (k_max counted for the rest), "
        f"collisions {sum(r['collided'] for r in rows)}"
    )
    print("machine:", json.dumps(machine()))
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps({"rows": rows, "machine": machine()}, indent=1))


if __name__ == "__main__":
    main()
