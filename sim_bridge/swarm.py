"""``usv-swarm swarm``: a whole swarm on this machine, every part its own OS process.

Starts the world (a Zenoh router itself, or a peer of a separate Python router with
``--router``) and N agents on loopback, shows the world's progress, prints the outcome and the
paper-protocol metrics, and stops every process it started, whatever happens.
"""

from __future__ import annotations

import dataclasses
import json
import socket
import subprocess
import sys
import time
from pathlib import Path

from runtime.swarm_config import NetConfig, SwarmConfig


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "runtime.cli", *args]


def stop(procs: list[subprocess.Popen], grace: float = 3.0) -> None:
    """Terminate, then kill, every process still running."""
    for p in procs:
        if p.poll() is None:
            p.terminate()
    t0 = time.monotonic()
    for p in procs:
        try:
            p.wait(timeout=max(0.1, grace - (time.monotonic() - t0)))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def launch(cfg: SwarmConfig, router: bool, out: Path, progress: bool = True) -> dict:
    """Run the swarm to the end of its mission; return the world's result."""
    from tqdm import tqdm

    out.mkdir(parents=True, exist_ok=True)
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    base = dataclasses.replace(cfg, out=str(out))
    peer = NetConfig(mode="peer", connect=[endpoint], listen=["tcp/127.0.0.1:0"], lease_ms=cfg.net.lease_ms)
    world_net = peer if router else NetConfig(mode="router", listen=[endpoint], lease_ms=cfg.net.lease_ms)
    (out / "world.json").write_text(dataclasses.replace(base, net=world_net).to_json())
    (out / "agents.json").write_text(dataclasses.replace(base, net=peer).to_json())
    n = cfg.mission_config().n_vehicles
    procs: list[subprocess.Popen] = []
    logs = []
    try:
        if router:
            procs.append(
                subprocess.Popen(
                    _cmd("router", "--listen", endpoint), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
                )
            )
            time.sleep(0.5)
        world = subprocess.Popen(_cmd("world", "--config", str(out / "world.json")), stdout=subprocess.PIPE,
                                 stderr=subprocess.STDOUT, text=True, bufsize=1)  # fmt: skip
        procs.append(world)
        time.sleep(0.3)
        for i in range(n):
            log = (out / f"agent{i}.log").open("w")
            logs.append(log)
            procs.append(subprocess.Popen(_cmd("agent", "--vehicle", str(i), "--config", str(out / "agents.json")),
                                          stdout=log, stderr=subprocess.STDOUT))  # fmt: skip
        k_max = cfg.mission_config().k_max
        bar = tqdm(total=k_max, desc=f"swarm of {n}", unit="step", disable=not progress, leave=False)
        with (out / "world.log").open("w") as wlog:
            for line in world.stdout:
                wlog.write(line)
                if line.startswith("world: step "):
                    step = int(line.split()[2].rstrip(","))
                    bar.update(step - bar.n)
        world.wait()
        bar.close()
        result_file = out / "result.json"
        if not result_file.exists():
            raise RuntimeError(
                f"the world exited ({world.returncode}) without a result; see {out / 'world.log'}"
            )
        result = json.loads(result_file.read_text())
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and any(p.poll() is None for p in procs[-n:]):
            time.sleep(0.1)
        result["agent_exit_codes"] = [p.poll() for p in procs[-n:]]
        return result
    finally:
        stop(procs)
        for log in logs:
            log.close()
