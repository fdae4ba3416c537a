"""Start-up under load: start a 5-vehicle swarm many times while outside clients query every
agent's ``map/latest`` and ``copy/<u>``, and count the agents that crashed. Prints figures and
the machine; never fails.

An agent counts as crashed when it exits with anything but 0, or its log holds a fatal-signal
stack (``Fatal Python error``, faulthandler). Each start runs a short mission (``--k-max``
steps of the small scenario with 5 boats) to its end.

    python bench/startup.py [--starts 100] [--k-max 20] [--clients 2] [--pause 0.05]
"""

from __future__ import annotations

import argparse
import collections
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import machine

from runtime.swarm_config import SwarmConfig
from sim_bridge.probe import start_querying
from sim_bridge.swarm import LocalSwarm


def one_start(i: int, k_max: int, clients: int, pause: float, folder: Path) -> dict:
    cfg = SwarmConfig(
        mission=f"boot{i}",
        scenario="small",
        vehicles=5,
        policy="lawnmower",
        episode=i,
        overrides={"fusion": "evidence", "k_max": k_max},
    )
    out = folder / f"run{i}"
    t0 = time.monotonic()
    with LocalSwarm(cfg, out) as sw:
        tally, stop = start_querying(sw.endpoint, cfg, clients=clients, pause=pause)
        try:
            result = sw.follow()
        finally:
            stop.set()
    codes = result["agent_exit_codes"]
    fatal = [j for j in range(5) if "Fatal Python error" in (out / f"agent{j}.log").read_text()]
    crashed = sorted({j for j, c in enumerate(codes) if c != 0} | set(fatal))
    return {
        "codes": codes,
        "crashed": crashed,
        "fatal": fatal,
        "ok": tally.ok,
        "bad": len(tally.bad),
        "errors": tally.errors,
        "seconds": time.monotonic() - t0,
        "out": str(out),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--starts", type=int, default=100)
    ap.add_argument("--k-max", type=int, default=20, help="steps of each mission")
    ap.add_argument("--clients", type=int, default=2, help="querying clients")
    ap.add_argument("--pause", type=float, default=0.05, help="seconds between a client's query rounds")
    args = ap.parse_args()
    from tqdm import tqdm

    runs, codes = [], collections.Counter()
    with tempfile.TemporaryDirectory() as tmp:
        for i in tqdm(range(args.starts), desc="swarm starts", unit="start"):
            r = one_start(i, args.k_max, args.clients, args.pause, Path(tmp))
            runs.append(r)
            codes.update(c for c in r["codes"])
            if r["crashed"]:
                log = Path(r["out"]) / f"agent{r['crashed'][0]}.log"
                tqdm.write(f"start {i}: agents {r['crashed']} crashed (exit codes {r['codes']}); {log}:")
                tqdm.write(log.read_text()[-3000:])
    crashes = sum(len(r["crashed"]) for r in runs)
    secs = sorted(r["seconds"] for r in runs)
    print(f"machine: {machine()}")
    print(
        f"{args.starts} starts of a 5-vehicle swarm (small scenario, lawnmower, evidence, k_max {args.k_max}, "
        f"episodes 0..{args.starts - 1}), {args.clients} querying clients, {args.pause} s between rounds"
    )
    print(
        f"agents crashed: {crashes} of {5 * args.starts} in {sum(1 for r in runs if r['crashed'])} starts; "
        f"fatal-signal stacks: {sum(len(r['fatal']) for r in runs)}; agent exit codes {dict(codes)}"
    )
    print(
        f"query replies: {sum(r['ok'] for r in runs)} decoded, {sum(r['bad'] for r in runs)} undecodable, "
        f"{sum(r['errors'] for r in runs)} error replies"
    )
    print(
        f"seconds per start (launch to last agent out): median {secs[len(secs) // 2]:.1f}, max {secs[-1]:.1f}"
    )


if __name__ == "__main__":
    main()
