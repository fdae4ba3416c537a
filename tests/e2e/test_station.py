"""The live ground-station view: a real headless chromium on the page of a real station during a
real swarm run (world, agents and station as processes over Zenoh), and the station's place in
secure mode (it reads, and may do nothing else)."""

import contextlib
import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
import urllib.request

import numpy as np
import pytest
import zenoh

from runtime import codec, keys
from runtime.codec import MapKind
from runtime.swarm_config import BridgeConfig, NetConfig, SwarmConfig
from sim_bridge.groundstation.cdp import Browser, find_chromium
from sim_bridge.swarm import LocalSwarm, free_port, stop, wait_listening
from tests.e2e.test_bridge import CMD, router, start  # noqa: F401 (the fixture)
from tests.e2e.test_security import MISSION, _open, secure_router  # noqa: F401 (the fixture)
from tests.sim_bridge.test_mavlink import LAT, LON

needs_chromium = pytest.mark.skipif(
    find_chromium() is None,
    reason="no chromium: `make test` installs Debian's chromium when it runs as root "
    "(apt-get install chromium); without it the browser test cannot run",
)
ROW = "document.querySelector('tr.vehicle[data-vehicle=\"{}\"] .link').textContent"
STEP = "Number(document.getElementById('step').dataset.step)"


def non_blank(png: bytes, box: dict) -> tuple[int, float]:
    """Distinct colours and pixel spread of the screenshot inside ``box`` (the map canvas)."""
    from PIL import Image

    img = Image.open(io.BytesIO(png)).convert("RGB")
    x, y, w, h = (round(box[k]) for k in ("x", "y", "width", "height"))
    a = np.asarray(img.crop((x, y, x + w, y + h)), dtype=np.float64)
    return len(np.unique(a.reshape(-1, 3), axis=0)), float(a.std())


@needs_chromium
def test_the_page_follows_a_live_swarm_and_shows_a_killed_agent_lost(tmp_path):
    lease_s = 1.5
    cfg = SwarmConfig(
        mission="st1",
        scenario="small",
        policy="lawnmower",
        episode=1,
        step_period=0.15,
        overrides={"fusion": "evidence", "protocol": "field", "k_max": 250},
        net=NetConfig(lease_ms=int(lease_s * 1000)),
    )
    addr = f"127.0.0.1:{free_port()}"
    result: dict = {}
    with LocalSwarm(cfg, tmp_path, station=addr) as sw:
        follower = threading.Thread(target=lambda: result.update(sw.follow()), daemon=True)
        follower.start()
        with Browser(f"http://{addr}/") as b:
            # every vehicle in the table, each with its position, its token held
            assert b.wait_for(
                "document.querySelectorAll('tr.vehicle .link.alive').length === 3 && "
                "[...document.querySelectorAll('tr.vehicle')].every(r => r.cells[1].textContent.startsWith('('))",
                30,
            ), b.evaluate("document.body.innerText")
            assert sorted(
                b.evaluate("[...document.querySelectorAll('tr.vehicle')].map(r => r.dataset.vehicle)")
            ) == ["0", "1", "2"]
            assert b.wait_for(f"{STEP} >= 5", 30)
            s1, f1 = b.evaluate(STEP), b.evaluate("window.station.frames")
            time.sleep(1.5)
            s2, f2 = b.evaluate(STEP), b.evaluate("window.station.frames")
            assert s2 > s1, (s1, s2)
            assert f2 - f1 >= 2, (f1, f2)  # the page redraws 4 times a second by default
            assert b.evaluate("Number(document.getElementById('searched').textContent.split(' ')[0])") > 0
            box = b.evaluate(
                "JSON.parse(JSON.stringify(document.getElementById('map').getBoundingClientRect()))"
            )
            colours, spread = non_blank(b.screenshot(), box)
            assert colours > 20 and spread > 10, (colours, spread)

            os.kill(sw.agents[2].pid, signal.SIGKILL)
            killed = time.monotonic()
            lost = b.wait_for(f"{ROW.format(2)} === 'lost'", lease_s + 5, every=0.05)
            took = time.monotonic() - killed
            assert lost, b.evaluate("document.body.innerText")
            # Zenoh drops the token within the lease; the page shows it at its next update
            assert took <= lease_s + 1.0, took
            assert [b.evaluate(ROW.format(v)) for v in (0, 1)] == ["alive", "alive"]

            follower.join(timeout=120)
            assert not follower.is_alive() and result, f"the mission did not end: {result}"
            assert b.wait_for("document.getElementById('outcome').dataset.state === 'done'", 10)
            truth = json.loads((tmp_path / "episode.json").read_text())["targets"]
            assert sorted(b.evaluate("window.station.last.targets")) == sorted(truth)
            shown = b.evaluate("window.station.last.progress")
            assert shown["step"] == result["steps"] and shown["outcome"]["found"] == result["found"]
            said = b.evaluate("document.getElementById('outcome').textContent")  # the field's words
            assert said.startswith(f"done at step {result['field_time']}") or not result["complete"], said
            assert said.endswith(": success" if result["field_success"] else ": failure"), said
            assert b.evaluate("document.getElementById('world').textContent") == "mission complete"


def test_the_state_endpoint_and_the_page_work_with_no_outside_resources(tmp_path):
    cfg = SwarmConfig(mission="st2", scenario="small")
    path = tmp_path / "swarm.json"
    path.write_text(cfg.to_json())
    addr = f"127.0.0.1:{free_port()}"
    p = subprocess.Popen(
        [sys.executable, "-m", "usv_swarm", "station", "--config", str(path), "--http", addr],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        wait_listening(f"tcp/{addr}", p)
        state = json.loads(urllib.request.urlopen(f"http://{addr}/api/state", timeout=5).read())
        assert state["mission"] == "st2" and state["n"] == 3 and len(state["vehicles"]) == 3
        assert all(v["link"] == "unknown" for v in state["vehicles"])
        page = urllib.request.urlopen(f"http://{addr}/", timeout=5).read().decode()
        # every script and style sheet from the station itself
        assert "http://" not in page and "https://" not in page and "/static/station.js" in page
        script = urllib.request.urlopen(f"http://{addr}/static/station.js", timeout=5).read().decode()
        assert "new WebSocket" in script and "http" not in script.replace("https:", "")
    finally:
        stop([p])
    assert p.returncode == 0, p.stdout.read()


def test_a_bridged_boat_shows_its_fix_and_its_autopilot_mode(tmp_path, router):  # noqa: F811
    # one bridge to an autopilot double and no agent: the boat goes GUIDED, then HOLD when its
    # agent stays silent; the station shows both and the boat's own position
    cfg = SwarmConfig(
        mission="stb",
        scenario="small",
        policy="lawnmower",
        net=NetConfig(mode="client", connect=[router], lease_ms=1000),
        bridge=BridgeConfig(origin_lat=LAT, origin_lon=LON, agent_silence_s=1.0),
    )
    path = tmp_path / "swarm.json"
    path.write_text(cfg.to_json())
    truth, _, doubles, ports = start(cfg, tmp_path, 1)
    addr = f"127.0.0.1:{free_port()}"
    procs = [
        subprocess.Popen(
            [*CMD, "station", "--config", str(path), "--http", addr],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.STDOUT,
        )
    ]
    try:
        wait_listening(f"tcp/{addr}", procs[0])
        procs.append(
            subprocess.Popen(
                [
                    *CMD,
                    "bridge",
                    "--vehicle",
                    "0",
                    "--mavlink",
                    f"udpout:127.0.0.1:{ports[0]}",
                    "--config",
                    str(path),
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.STDOUT,
            )
        )
        modes: list = []
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline and "HOLD" not in modes[-1:]:
            time.sleep(0.3)
            boat = json.loads(urllib.request.urlopen(f"http://{addr}/api/state", timeout=5).read())[
                "vehicles"
            ][0]
            if boat["bridge"] is not None:
                modes.append(boat["bridge"]["mode"])
    finally:
        stop(procs)
        doubles[0].stop.set()
    assert "GUIDED" in modes and modes[-1] == "HOLD", modes
    assert (boat["x"], boat["y"]) == tuple(int(c) for c in truth.starts[0])
    assert boat["latlon"] == pytest.approx([doubles[0].lat, doubles[0].lon], abs=1e-5)
    assert boat["bridge"]["link"] == "ok" and boat["bridge"]["holding"]


def test_a_station_started_mid_mission_asks_the_agents_for_their_maps(tmp_path):
    # keyframes so rare that none comes while the station runs: only its query can bring the maps
    cfg = SwarmConfig(
        mission="st5",
        scenario="small",
        policy="lawnmower",
        episode=1,
        step_period=0.1,
        keyframe_every=1000,
        overrides={"fusion": "evidence", "protocol": "field"},
    )
    addr = f"127.0.0.1:{free_port()}"
    reached = threading.Event()
    with LocalSwarm(cfg, tmp_path) as sw:

        def follow() -> None:
            with contextlib.suppress(RuntimeError):  # the swarm is stopped mid-mission
                sw.follow(lambda k: k >= 20 and reached.set())

        threading.Thread(target=follow, daemon=True).start()
        assert reached.wait(60), "the world never reached step 20"
        sw.station = addr
        sw.start_station()

        def view() -> dict:
            return json.loads(urllib.request.urlopen(f"http://{addr}/api/state", timeout=5).read())

        first = [v["map_step"] for v in view()["vehicles"]]  # what the query brought, right away
        deadline, now = time.monotonic() + 10, first
        while time.monotonic() < deadline and min(now) <= max(first) + 5:
            time.sleep(0.2)
            state = view()
            now = [v["map_step"] for v in state["vehicles"]]
    assert min(first) >= 20, first
    # and the deltas after it apply on top of it (no keyframe came meanwhile); a delta with no
    # map under it (heard before the reply, or after a reply a step behind its own deltas) is
    # dropped as a gap, and the station asks that vehicle again
    dropped = state["station"]["dropped"]
    assert min(now) > max(first) + 5, (first, now, dropped)
    assert set(dropped) <= {"gap"}, dropped
    assert state["progress"]["step"] >= min(now) and state["progress"]["searched"] > 0.1


def test_in_secure_mode_the_station_hears_the_whole_mission(tmp_path):
    cfg = SwarmConfig(
        mission="st4", scenario="small", policy="lawnmower", episode=2, overrides={"fusion": "evidence"}
    )
    addr = f"127.0.0.1:{free_port()}"
    with LocalSwarm(cfg, tmp_path, secure=True, station=addr) as sw:
        result = sw.follow()
        deadline, view = time.monotonic() + 10, {}
        while time.monotonic() < deadline and view.get("world", {}).get("state") != "done":
            view = json.loads(urllib.request.urlopen(f"http://{addr}/api/state", timeout=5).read())
            time.sleep(0.2)
    assert result["success"] and view["world"]["state"] == "done", view.get("world")
    # every vehicle's map as of the last step: a delta that finds no map under it (a keyframe
    # not heard) is dropped as a gap and mended by asking that vehicle; nothing else is dropped
    assert view["progress"]["step"] == result["steps"] and set(view["station"]["dropped"]) <= {"gap"}
    assert [v["map_step"] for v in view["vehicles"]] == [result["steps"]] * 3, view["station"]
    assert all(v["track"] for v in view["vehicles"])
    assert (tmp_path / "keys" / "station.pem").exists()


def test_the_station_may_read_and_nothing_else(secure_router):  # noqa: F811 (the fixture)
    _, net = secure_router
    mid = codec.mission_id(MISSION)
    got: dict[str, list[str]] = {"station": [], "world": []}
    lock = threading.Lock()

    def hearer(who: str):
        def on(sample: zenoh.Sample) -> None:
            with lock:
                got[who].append(str(sample.key_expr))

        return on

    honest = codec.encode_map(mid, 1, 1, 3, MapKind.COUNTS, np.ones((2, 32, 32), dtype=np.int64))
    with _open(net, "station") as station, _open(net, "usv-1") as vehicle, _open(net, "world") as world:
        subs = [
            s.declare_subscriber(f"usv/{MISSION}/**", hearer(w))
            for w, s in (("station", station), ("world", world))
        ]
        time.sleep(1.0)
        vehicle.put(keys.vehicle_key(MISSION, 1, "map"), honest)  # the station hears the swarm
        for key in (
            keys.vehicle_key(MISSION, 0, "pose"),
            keys.vehicle_key(MISSION, 0, "cmd"),
            keys.world_status(MISSION),
            f"usv/{MISSION}/station/status",
        ):
            station.put(key, b"forged")  # ... and may say nothing
        token = station.liveliness().declare_token(keys.alive(MISSION, 0))
        time.sleep(1.0)
        alive = [str(r.ok.key_expr) for r in world.liveliness().get(keys.alive(MISSION), timeout=1.0) if r.ok]
        del subs, token
    assert keys.vehicle_key(MISSION, 1, "map") in got["station"]
    assert got["world"] == [keys.vehicle_key(MISSION, 1, "map")], got  # nothing from the station
    assert keys.alive(MISSION, 0) not in alive


def test_bad_station_input_is_one_clear_line_and_nonzero(tmp_path):
    import socket

    path = tmp_path / "swarm.json"
    path.write_text(SwarmConfig(mission="st3").to_json())
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        busy = f"127.0.0.1:{taken.getsockname()[1]}"
        for args in (
            ["station", "--config", str(path), "--http", "nonsense"],
            ["station", "--config", str(tmp_path / "missing.json")],
            ["station", "--config", str(path), "--http", busy],
            ["swarm", "--station", "8080", "--out", str(tmp_path / "out")],
        ):
            r = subprocess.run([*CMD, *args], capture_output=True, text=True, timeout=60)
            errors = [line for line in r.stderr.splitlines() if line.startswith("Error")]
            assert r.returncode != 0 and len(errors) == 1 and "Traceback" not in r.stderr, (args, r.stderr)
            assert ("in use" in errors[0]) == (args[-1] == busy), errors
