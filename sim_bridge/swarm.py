"""``usv-swarm swarm``: a whole swarm on this machine, every part its own OS process.

Starts the world (a Zenoh router itself, or a peer of a separate Python router with
``--router``), N agents and, with ``station``, the live ground-station view on loopback; prints
the endpoint an outside Zenoh client connects to, shows the world's progress, prints the outcome and the paper-protocol metrics, and stops every
process it started, whatever happens: an exception, SIGINT (Ctrl-C) or SIGTERM stops the
children before the launcher exits; the children run in a process group of their own (a
Ctrl-C at the terminal reaches the launcher only, which stops them in order), and ask Linux for
SIGTERM should the launcher die without stopping them (``runtime/__init__.py``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from runtime.swarm_config import NetConfig, SwarmConfig


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_listening(endpoint: str, proc: subprocess.Popen, timeout: float = 20.0) -> None:
    """Return once something accepts TCP connections at ``endpoint`` (``tcp/HOST:PORT`` or
    ``tls/HOST:PORT``), or once ``proc``, the process that should listen there, has exited."""
    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    deadline = time.monotonic() + timeout
    while proc.poll() is None:
        try:
            with socket.create_connection((host, int(port)), timeout=0.2):
                return
        except OSError:
            if time.monotonic() > deadline:
                raise RuntimeError(f"nothing listens at {endpoint} after {timeout:.0f} s") from None
            time.sleep(0.05)


def _cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "usv_swarm", *args]


def _spawn(args: list[str], **kw: object) -> subprocess.Popen:
    """A child of the swarm: its own process group, and told who its launcher is. Linux sends
    the parent-death signal when the *thread* that started the child ends, so a swarm is
    started from a thread that outlives it (the main thread, as everywhere here)."""
    env = {**os.environ, "USV_SWARM_PARENT": str(os.getpid())}
    return subprocess.Popen(args, env=env, process_group=0, **kw)


@contextmanager
def stopped_by_sigterm() -> Iterator[None]:
    """SIGTERM raises SystemExit in the main thread while inside, so ``with`` blocks (the
    swarm's) clean up as on Ctrl-C; elsewhere, or in another thread, it changes nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, _frame: object) -> None:
        raise SystemExit(128 + signum)

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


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


def validate(cfg: SwarmConfig) -> None:
    """Build the world and one agent in this process, before any is started: a bad policy or
    model, or more vehicles than the scenario's area places, is one clear ValueError here, not
    an agent's or the world's log line after the start-up wait."""
    from runtime.agent import Agent
    from sim_bridge.world import World

    World(cfg)
    Agent(cfg, 0)


# what a run writes in its folder: an earlier run's files (more agents' logs, a result) must not
# stay beside a new run's
RUN_FILES = ("agent*.log", "world.log", "result.json", "episode.json", "episode.png")


class LocalSwarm:
    """The world, N agents and optionally a router as child processes; a context manager that
    stops them all on exit."""

    def __init__(
        self,
        cfg: SwarmConfig,
        out: Path,
        router: bool = False,
        secure: bool = False,
        station: str | None = None,
        keys: Path | None = None,
    ) -> None:
        out.mkdir(parents=True, exist_ok=True)
        for pattern in RUN_FILES:
            for old in out.glob(pattern):
                old.unlink()
        self.cfg, self.out, self.n = cfg, out, cfg.mission_config().n_vehicles
        base = dataclasses.replace(cfg, out=str(out))
        lease = cfg.net.lease_ms
        if secure:
            # mTLS everywhere, through a router that enforces the access rules (runtime/pki.py)
            from runtime.pki import make_keys, tls_paths

            if keys is None:
                keys = out / "keys"
                make_keys(keys, self.n)
                self.keys_note = f"a test PKI made in {keys}"
            else:
                names = [
                    "ca",
                    "router",
                    "world",
                    *(["station"] if station else []),
                    *(f"usv-{i}" for i in range(self.n)),
                ]
                missing = [
                    f"{n}.{ext}"
                    for n in names
                    for ext in ("pem", "key")
                    if not (keys / f"{n}.{ext}").is_file()
                ]
                if missing:
                    raise ValueError(
                        f"{keys} lacks {', '.join(missing)} (make them: usv-swarm keys --out {keys} --vehicles {self.n})"
                    )
                self.keys_note = f"the keys in {keys}"
            self.endpoint = f"tls/127.0.0.1:{free_port()}"
            peer = NetConfig(mode="client", connect=[self.endpoint], lease_ms=lease, **tls_paths(keys))
            world_net = peer
            router = True
        else:
            self.endpoint = f"tcp/127.0.0.1:{free_port()}"
            peer = NetConfig(mode="peer", connect=[self.endpoint], listen=["tcp/127.0.0.1:0"], lease_ms=lease)
            world_net = peer if router else NetConfig(mode="router", listen=[self.endpoint], lease_ms=lease)
        self.world_cfg, self.agent_cfg = out / "world.json", out / "agents.json"
        self.world_cfg.write_text(dataclasses.replace(base, net=world_net).to_json())
        self.agent_cfg.write_text(dataclasses.replace(base, net=peer).to_json())
        self.router, self.station = router, station
        self.procs: list[subprocess.Popen] = []
        self.agents: list[subprocess.Popen | None] = [None] * self.n
        self.logs: list = []

    def __enter__(self) -> LocalSwarm:
        try:
            # the agents start only once the router (or the world, as the router) listens: they
            # connect at start-up, and the port must not be free for anyone else meanwhile
            if self.router:
                self.procs.append(
                    _spawn(
                        _cmd("router", "--listen", self.endpoint, "--config", str(self.agent_cfg)),
                        stdout=subprocess.DEVNULL,
                        stderr=subprocess.DEVNULL,
                    )
                )
                wait_listening(self.endpoint, self.procs[-1])
            self.world = _spawn(
                _cmd("world", "--config", str(self.world_cfg)),
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
                bufsize=1,
            )
            self.procs.append(self.world)
            if self.router:
                time.sleep(0.3)
            else:
                wait_listening(self.endpoint, self.world)
            if self.station:
                self.start_station()
            for i in range(self.n):
                self.start_agent(i)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def start_agent(self, i: int, tag: str = "") -> subprocess.Popen:
        log = (self.out / f"agent{i}{tag}.log").open("w")
        self.logs.append(log)
        p = _spawn(
            _cmd("agent", "--vehicle", str(i), "--config", str(self.agent_cfg)),
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        self.procs.append(p)
        self.agents[i] = p
        return p

    def start_station(self) -> subprocess.Popen:
        """The ground station (``usv-swarm station``) on HTTP address ``station``, up and serving."""
        log = (self.out / "station.log").open("w")
        self.logs.append(log)
        p = subprocess.Popen(
            _cmd("station", "--config", str(self.agent_cfg), "--http", self.station),
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        self.procs.append(p)
        wait_listening(f"tcp/{self.station}", p)
        if p.poll() is not None:
            raise RuntimeError(f"the station did not start; see {self.out / 'station.log'}")
        return p

    def follow(self, on_step=None) -> dict:
        """Read the world's output to its end; return its result (agents given 5 s to finish)."""
        with (self.out / "world.log").open("w") as wlog:
            for line in self.world.stdout:
                wlog.write(line)
                wlog.flush()
                if line.startswith("world: "):
                    self._check_agents()
                if line.startswith("world: step ") and on_step is not None:
                    on_step(int(line.split()[2].rstrip(",")))
        self.world.wait()
        result_file = self.out / "result.json"
        if not result_file.exists():
            raise RuntimeError(
                f"the world exited ({self.world.returncode}) without a result; see {self.out / 'world.log'}"
            )
        result = json.loads(result_file.read_text())
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and any(p is not None and p.poll() is None for p in self.agents):
            time.sleep(0.1)
        result["agent_exit_codes"] = [p.poll() if p is not None else None for p in self.agents]
        return result

    def _check_agents(self) -> None:
        """An agent that refused to start (bad model, bad config) ends the run with its message."""
        for i, p in enumerate(self.agents):
            if p is not None and p.poll() == 2:
                lines = (self.out / f"agent{i}.log").read_text().strip().splitlines()
                raise RuntimeError(f"agent {i} could not start: {lines[-1] if lines else 'no output'}")

    def __exit__(self, *exc: object) -> None:
        # an agent still running here has its threads' stacks written to its log first (SIGUSR1,
        # runtime/commands.py), so a hang says where it is
        running = [p for p in self.agents if p is not None and p.poll() is None]
        for p in running:
            p.send_signal(signal.SIGUSR1)
        if running:
            time.sleep(0.3)
        stop(self.procs)
        for log in self.logs:
            log.close()


def launch(
    cfg: SwarmConfig,
    router: bool,
    out: Path,
    progress: bool = True,
    secure: bool = False,
    station: str | None = None,
    linger: float = 0.0,
    keys: Path | None = None,
    report: Callable[[dict], None] | None = None,
) -> dict:
    """Run the swarm to the end of its mission; return the world's result. With ``station``
    (HOST:PORT) the ground station serves the live view there, and stays ``linger`` seconds
    after the end."""
    from tqdm import tqdm

    validate(cfg)
    with stopped_by_sigterm(), LocalSwarm(cfg, out, router, secure, station, keys) as sw:
        if progress:
            mode = f"; secure, with {sw.keys_note}" if secure else ""
            print(
                f"swarm: mission {cfg.mission}, {sw.n} vehicles; Zenoh clients connect to {sw.endpoint}{mode}",
                flush=True,
            )
        if station:
            print(f"station: http://{station}/ (the live view; its log {out / 'station.log'})", flush=True)
        bar = tqdm(
            total=cfg.mission_config().k_max,
            desc=f"swarm of {sw.n}",
            unit="step",
            disable=not progress,
            leave=False,
        )
        result = sw.follow(lambda k: bar.update(k - bar.n))
        bar.close()
        if report is not None:  # the outcome now, not after the station's linger
            report(result)
        if station and linger > 0:
            print(
                f"station: the view stays at http://{station}/ for {linger:.0f} s (Ctrl-C ends it)",
                flush=True,
            )
            with contextlib.suppress(KeyboardInterrupt):
                time.sleep(linger)
        return result
