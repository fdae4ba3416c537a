"""Ground-station benchmark: the station's CPU and the page's update latency at 20 vehicles.
Prints figures and the machine; never fails.

The station (``usv-swarm station``, its own process) and a headless chromium on its page face
a load generator that speaks the real protocol over real Zenoh: N vehicles on the scenario's
grid, each step a pose, a map delta of the vehicle's sensing disc (a keyframe every 25 steps),
a command with declared cells, liveliness tokens, agent status every 10 steps, and the world's
status, at ``--rate`` steps a second (a 20-agent swarm of real agents would need far more than
this machine's cores to reach that pace). Measured over ``--seconds`` after a warm-up:

* station CPU: user + system time of its process from /proc, as a share of one core;
* page frames a second (the WebSocket feed's rate as the page draws it);
* update latency, station -> page: from the station receiving a message to the page drawing
  the frame that holds it (the page's own record, ``window.station.latencies``);
* update latency, publish -> DOM: from the generator publishing the world status of step k to
  the page's step field showing k (polled over DevTools every few ms);
* link lost: from one vehicle's liveliness token going to its row reading ``lost`` (a killed
  process's token goes when Zenoh notices, at the latest after the lease; that part is not in
  this figure).

    python bench/station_bench.py [--vehicles 20] [--rate 10] [--seconds 20]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import machine

from runtime import codec, keys
from runtime.codec import MapKind
from runtime.net import session
from runtime.observe import disc_cells
from runtime.swarm_config import NetConfig, SwarmConfig
from sim_bridge.groundstation.cdp import Browser, find_chromium
from sim_bridge.swarm import free_port, stop, wait_listening


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Load:
    """N vehicles' traffic: every step's messages, from one session."""

    def __init__(self, s: zenoh.Session, cfg: SwarmConfig) -> None:
        self.cfg, self.mc = cfg, cfg.mission_config()
        self.mid, m, n = codec.mission_id(cfg.mission), cfg.mission, self.mc.n_vehicles
        block = zenoh.CongestionControl.BLOCK
        self.pubs = {
            t: [s.declare_publisher(keys.vehicle_key(m, i, t), congestion_control=block) for i in range(n)]
            for t in ("pose", "map", "map/delta", "cmd", "status")
        }
        self.world = s.declare_publisher(keys.world_status(m), congestion_control=block)
        self.tokens = [s.liveliness().declare_token(keys.alive(m, i)) for i in range(n)]
        self.tokens.append(s.liveliness().declare_token(keys.alive(m, "world")))
        self.rng = np.random.default_rng(0)
        self.counts = np.zeros((n, 2, self.mc.height, self.mc.width), dtype=np.int64)
        self.pos = np.stack([np.arange(n) * self.mc.width // n, np.zeros(n, dtype=np.int64)], 1)
        self.dy, self.dx = disc_cells(self.mc.obs.r_s)
        self.seq = 0

    def step(self, k: int) -> float:
        """Publish step ``k``; the wall time its world status went out."""
        mc, shape = self.mc, (self.mc.height, self.mc.width)
        for i in range(mc.n_vehicles):
            self.seq += 1
            x, y = (int(c) for c in self.pos[i])
            self.pubs["pose"][i].put(codec.encode_pose(self.mid, i, self.seq, k, x, y, 6, False))
            xs, ys = x + self.dx, y + self.dy
            ok = (xs >= 0) & (xs < mc.width) & (ys >= 0) & (ys < mc.height)
            cells = np.unique(ys[ok] * mc.width + xs[ok])
            z = self.rng.random(cells.size) < 0.05
            flat = self.counts[i].reshape(2, -1)
            flat[0, cells] += z
            flat[1, cells] += ~z
            if k % 25 == 1:
                self.pubs["map"][i].put(
                    codec.encode_map(self.mid, i, self.seq, k, MapKind.COUNTS, self.counts[i])
                )
            else:
                self.pubs["map/delta"][i].put(
                    codec.encode_delta(
                        self.mid, i, self.seq, k, MapKind.COUNTS, shape, k - 1, cells, flat[:, cells]
                    )
                )
            declared = np.flatnonzero(flat[0] >= 3)[:5]
            self.pubs["cmd"][i].put(codec.encode_cmd(self.mid, i, self.seq, k + 1, 6, False, declared))
            if k % 10 == 0:
                self.pubs["status"][i].put(
                    codec.encode_status(
                        self.mid, i, self.seq, k, {"vehicle": i, "step": k, "dropped": {}, "policy": "bench"}
                    )
                )
            self.pos[i, 1] = (y + 1) % mc.height
        sent = time.time()
        self.world.put(codec.encode_status(self.mid, 0, self.seq, k, {"state": "running", "step": k}))
        return sent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=20)
    ap.add_argument("--scenario", default="paper-c2")
    ap.add_argument("--rate", type=float, default=10.0, help="Steps a second.")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--warmup", type=float, default=5.0)
    a = ap.parse_args()
    if find_chromium() is None:
        sys.exit("station_bench: needs chromium (apt-get install chromium)")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = SwarmConfig(
        mission="bench",
        scenario=a.scenario,
        vehicles=a.vehicles,
        overrides={"fusion": "evidence"},
        net=NetConfig(mode="client", connect=[endpoint]),
    )
    mc = cfg.mission_config()
    print(f"machine: {machine()}")
    print(
        f"load: {a.vehicles} vehicles on {mc.width}x{mc.height} ({a.scenario}), {a.rate:g} steps/s, "
        f"disc r_s={mc.obs.r_s}; {a.warmup:g} s warm-up, {a.seconds:g} s measured"
    )
    with tempfile.TemporaryDirectory() as tmp, session(NetConfig(mode="router", listen=[endpoint])) as s:
        path = Path(tmp) / "swarm.json"
        path.write_text(cfg.to_json())
        addr = f"127.0.0.1:{free_port()}"
        station = subprocess.Popen(
            [sys.executable, "-m", "usv_swarm", "station", "--config", str(path), "--http", addr],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            wait_listening(f"tcp/{addr}", station)
            load = Load(s, cfg)
            with Browser(f"http://{addr}/") as b:
                period, k, t0 = 1.0 / a.rate, 0, time.monotonic()
                cpu0 = frames0 = lat0 = None
                dom: list[float] = []
                sent: dict[int, float] = {}
                shown_step = 0
                while time.monotonic() - t0 < a.warmup + a.seconds:
                    k += 1
                    due = t0 + k * period
                    sent[k] = load.step(k)
                    measuring = time.monotonic() - t0 >= a.warmup
                    if measuring and cpu0 is None:
                        cpu0, wall0, k0 = cpu_seconds(station.pid), time.monotonic(), k
                        frames0 = b.evaluate("window.station.frames")
                        lat0 = b.evaluate("window.station.latencies.length")
                    # until the next step is due: each time the page's step field moves on, the
                    # age of the step it now shows
                    while time.monotonic() < due:
                        now_shown = b.evaluate("Number(document.getElementById('step').dataset.step) || 0")
                        if now_shown > shown_step:
                            if measuring and now_shown in sent:
                                dom.append(time.time() - sent[now_shown])
                            shown_step = now_shown
                        time.sleep(0.003)
                wall = time.monotonic() - wall0
                cpu = cpu_seconds(station.pid) - cpu0
                frames = b.evaluate("window.station.frames") - frames0
                lat = np.array(b.evaluate(f"window.station.latencies.slice({lat0})")) * 1e3
                shown = b.evaluate("window.station.last.vehicles.filter(v => v.link === 'alive').length")
                # a vehicle leaves: its token undeclared, until its row says lost
                gone = time.monotonic()
                load.tokens[0].undeclare()
                lost = b.wait_for(
                    "document.querySelector('tr.vehicle .link').textContent === 'lost'", 10, every=0.005
                )
                lost_ms = (time.monotonic() - gone) * 1e3 if lost else float("nan")
        finally:
            stop([station])
    dom_ms = np.array(dom) * 1e3
    print(
        f"station: CPU {100 * cpu / wall:.1f} % of one core ({cpu:.2f} s over {wall:.1f} s); "
        f"page shows {shown} vehicles alive"
    )
    print(
        f"load achieved: {(k - k0) / wall:.2f} steps/s ({(k - k0) * a.vehicles / wall:.0f} vehicle-steps/s)"
    )
    print(f"page: {frames / wall:.2f} frames/s")
    print(
        f"latency station->page: p50 {np.percentile(lat, 50):.0f} ms, p95 {np.percentile(lat, 95):.0f} ms, "
        f"max {lat.max():.0f} ms ({lat.size} frames)"
    )
    print(f"link lost: token undeclared -> page shows 'lost' in {lost_ms:.0f} ms (one vehicle, once)")
    print(
        f"latency publish->DOM: p50 {np.percentile(dom_ms, 50):.0f} ms, p95 {np.percentile(dom_ms, 95):.0f} ms "
        f"({dom_ms.size} updates of the step field)"
    )


if __name__ == "__main__":
    main()
