"""``usv-swarm station``: join the swarm read-only and serve the live view over HTTP.

The station opens a Zenoh session under its own identity (``station``: in secure mode its own
certificate, and the router lets it subscribe and query, nothing else), subscribes to every
vehicle's pose, map, map deltas, command, status and bridge status, the world's status and the
liveliness tokens, asks the agents for their latest keyframes at start-up (so a station started
late does not wait for the next one) and again, at most once a second, for a vehicle whose delta
found no map under it, and serves:

* ``/``: the page (``static/``: HTML, one script, one style sheet; nothing from outside);
* ``/ws``: a WebSocket on which it pushes the whole view as JSON ``rate`` times a second;
* ``/api/state``: the same view, once, for scripts.

It listens on loopback by default: the view shows where every boat is.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import signal
import threading
from pathlib import Path

import zenoh
from aiohttp import WSMsgType, web

from runtime import keys
from runtime.net import query, session
from runtime.swarm_config import SwarmConfig
from sim_bridge.groundstation.state import StationState

STATIC = Path(__file__).parent / "static"
TOPICS = ("pose", "map", "map/delta", "cmd", "status", "bridge")
"""What the station hears of each vehicle (scans are the world's private word to each agent)."""


def parse_http(addr: str, option: str = "--http") -> tuple[str, int]:
    """``HOST:PORT`` -> (host, port); a clear error naming ``option`` otherwise."""
    host, sep, port = addr.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) < 65536:
        raise ValueError(f"{option} must be HOST:PORT, e.g. 127.0.0.1:8080, got {addr!r}")
    return host.strip("[]"), int(port)


def make_app(state: StationState, rate: float) -> web.Application:
    """The web application: page, static files, state and the live WebSocket feed."""
    clients: set[web.WebSocketResponse] = set()

    async def index(_: web.Request) -> web.FileResponse:
        return web.FileResponse(STATIC / "index.html")

    async def api_state(_: web.Request) -> web.Response:
        return web.json_response(state.snapshot())

    async def feed(request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=10.0)
        await ws.prepare(request)
        clients.add(ws)
        try:
            await ws.send_str(json.dumps(state.snapshot()))
            async for msg in ws:  # the page sends nothing; this waits for it to go
                if msg.type == WSMsgType.ERROR:
                    break
        finally:
            clients.discard(ws)
        return ws

    async def broadcast(app: web.Application):
        async def loop() -> None:
            period = 1.0 / rate
            while True:
                started = asyncio.get_running_loop().time()
                if clients:
                    text = json.dumps(state.snapshot())
                    for ws in list(clients):
                        with contextlib.suppress(ConnectionError, RuntimeError):
                            await ws.send_str(text)
                elapsed = asyncio.get_running_loop().time() - started
                await asyncio.sleep(max(0.0, period - elapsed))

        task = asyncio.create_task(loop())
        yield
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        for ws in list(clients):
            await ws.close()

    app = web.Application()
    app.router.add_get("/", index)
    app.router.add_get("/api/state", api_state)
    app.router.add_get("/ws", feed)
    app.router.add_static("/static/", STATIC)
    app.cleanup_ctx.append(broadcast)
    return app


def join(s: zenoh.Session, state: StationState) -> list:
    """Subscribe ``state`` to the mission on session ``s``; the declarations to keep alive."""
    m = state.cfg.mission

    def on_sample(sample: zenoh.Sample) -> None:
        state.handle(str(sample.key_expr), sample.payload.to_bytes())

    def on_alive(sample: zenoh.Sample) -> None:
        state.liveliness(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

    held = [s.declare_subscriber(keys.vehicle_key(m, "*", t), on_sample) for t in TOPICS]
    held.append(s.declare_subscriber(keys.world_status(m), on_sample))
    held.append(s.liveliness().declare_subscriber(keys.alive(m), history=True, handler=on_alive))
    ask_maps(s, state, "*")
    return held


def ask_maps(s: zenoh.Session, state: StationState, vehicle: int | str) -> None:
    """The latest keyframe of ``vehicle`` (``*``: of every agent), from its queryable, asked
    again while some vehicle has not answered (runtime.net.query)."""
    want = state.cfg.mission_config().n_vehicles if vehicle == "*" else 1
    replies = query(
        s,
        keys.vehicle_key(state.cfg.mission, vehicle, "map/latest"),
        enough=lambda got: len({str(r.ok.key_expr) for r in got}) >= want,
    )
    for reply in replies:
        state.handle(str(reply.ok.key_expr), reply.ok.payload.to_bytes())


def refresh(s: zenoh.Session, state: StationState, stop: threading.Event, every: float = 1.0) -> None:
    """Until ``stop``: ask again for the keyframes of the vehicles whose map was lost track of,
    as soon as one is, and then not again for ``every`` seconds (a vehicle that does not answer
    is not asked in a tight loop)."""
    while not stop.is_set():
        stale = state.take_stale(wait=every)
        for v in stale:
            ask_maps(s, state, v)
        if stale:
            stop.wait(every)


async def _serve(state: StationState, host: str, port: int, rate: float) -> None:
    runner = web.AppRunner(make_app(state, rate), handle_signals=False, access_log=None)
    await runner.setup()
    try:
        site = web.TCPSite(runner, host, port)
        await site.start()
        bound = runner.addresses[0][1] if runner.addresses else port
        shown = f"[{host}]" if ":" in host else host
        print(f"station: http://{shown}:{bound}/ (mission {state.cfg.mission})", flush=True)
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        await stop.wait()
    finally:
        await runner.cleanup()


def main(cfg: SwarmConfig, host: str = "127.0.0.1", port: int = 8080, rate: float = 4.0) -> int:
    """Run the station until SIGINT or SIGTERM; the process exit status."""
    if rate <= 0:
        raise ValueError("the update rate must be positive")
    state = StationState(cfg)
    # a member, never a router: the agents' endpoints (or a router config's own), listening on none
    net = cfg.net
    if net.mode == "router":
        net = dataclasses.replace(net, mode="client", connect=net.connect or net.listen)
    with session(net, listen=[], name="station") as s:
        held = join(s, state)
        stop = threading.Event()
        asker = threading.Thread(target=refresh, args=(s, state, stop), daemon=True)
        asker.start()
        try:
            asyncio.run(_serve(state, host, port, rate))
        finally:
            stop.set()
            asker.join(timeout=3)
        del held
    return 0
