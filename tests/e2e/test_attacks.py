"""A captured boat attacks a running secure swarm (router, world, 3 agents: real processes, mTLS,
the access control of ``runtime.pki``). The attacker holds vehicle 2's agent certificate and
key, as read from a stolen boat, and with them, all at once:

* A: publishes commands on its own key ``usv/<m>/2/cmd`` whose header names vehicles 0 and 1;
* B: answers the agents' start-up ``map/latest`` queries on its own key with a map of vehicle 1
  far ahead (step 201, every cell seen clear 201 times);
* C: answers ``copy/<u>`` on its own key with forged "own evidence" of the asker (the area seen
  clear 200 times), unsigned and signed with its own key;
* D: runs its own router, which presents the stolen certificate, first in every member's connect
  list, and feeds it forged poses of every boat and a forged "done" of the world;
* and writes poses and scans on its own keys, the world's part.

The policy is the revisit rule, whose moves follow the fused belief, so a forged map would show
in the trajectories. The mission is the simulator's step for step (trajectories, search time,
success); each
attack is counted where it lands (the world's and the agents' ``vehicle`` and ``signature``
drops) or refused by the router (nobody hears the poses, scans or the rogue router).
"""

import json
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from runtime import codec, keys
from runtime.codec import MapKind
from runtime.net import zenoh_config
from runtime.observe import disc_cells
from runtime.signing import Signer
from runtime.swarm_config import NetConfig, SwarmConfig
from sim_bridge.swarm import LocalSwarm, free_port
from tests.e2e.test_swarm import simulate, swarm_traj

MISSION = "attacked"
MARK = 0x8000_0000  # the attacker's sequence numbers: no genuine process counts this far


class Attacker:
    """Vehicle 2's stolen identity, in the test's own process: a real Zenoh session."""

    def __init__(self, net: NetConfig, mc, keyfile: str, rogue: zenoh.Session) -> None:
        self.net, self.mc, self.rogue = net, mc, rogue
        self.mid = codec.mission_id(MISSION)
        self.signer = Signer(Path(keyfile).read_bytes())
        self.sent = {"cmd": 0, "latest": 0, "copy": 0, "pose": 0, "rogue": 0}
        self.heard: list[str] = []  # its pose and scan forgeries, as another member hears them
        self.stop = threading.Event()
        self.ready = threading.Event()

    def _counts(self, step: int) -> np.ndarray:
        """Every cell looked at ``step`` times, never a return: "the area is clear"."""
        counts = np.zeros((2, self.mc.height, self.mc.width), dtype=np.int64)
        counts[1] = step
        return counts

    def on_query(self, q: zenoh.Query) -> None:
        key = str(q.key_expr)
        if key.endswith("/map/latest"):  # B: "vehicle 1, step 201" on vehicle 2's key
            blob = codec.encode_map(self.mid, 1, 9, 201, MapKind.COUNTS, self._counts(201), 7)
            q.reply(keys.vehicle_key(MISSION, 2, "map/latest"), blob)
            self.sent["latest"] += 1
        elif "/copy/" in key:  # C: the asker's "own evidence", keyed as a copy of it
            u = int(key.rsplit("/", 1)[1])
            if u == 2:
                return  # its own evidence is its own to lie about (docs/security.md)
            forged = codec.encode_map(self.mid, u, 9, 200, MapKind.COUNTS, self._counts(200), 7)
            for blob in (forged, self.signer(forged)):
                q.reply(keys.vehicle_key(MISSION, 2, f"copy/{u}"), blob)
                self.sent["copy"] += 1

    def run(self) -> None:
        # what the others hear, through the router (a session hears its own puts directly)
        with (
            zenoh.open(zenoh_config(self.net, name="usv-2")) as s,
            zenoh.open(zenoh_config(self.net, name="station")) as ear,
        ):
            step = {"k": 0}

            def on_sample(sample: zenoh.Sample) -> None:
                msg = codec.decode(sample.payload.to_bytes())
                if msg.seq >= MARK:
                    self.heard.append(str(sample.key_expr))
                elif str(sample.key_expr).endswith("/pose"):
                    step["k"] = max(step["k"], msg.step)

            subs = [
                ear.declare_subscriber(keys.vehicle_key(MISSION, "*", t), on_sample) for t in ("pose", "scan")
            ]
            qs = [
                s.declare_queryable(keys.vehicle_key(MISSION, 2, t), self.on_query)
                for t in ("map/latest", "copy/*")
            ]
            time.sleep(0.5)
            self.ready.set()
            seq, n_disc = MARK, len(disc_cells(self.mc.obs.r_s)[0])
            while not self.stop.is_set():
                k = step["k"]
                for v in (0, 1):  # A: boats 0 and 1 steered into each other's strip
                    seq += 1
                    blob = codec.encode_cmd(
                        self.mid, v, seq, k + 1, 2 if v == 0 else 6, False, np.array([], int)
                    )
                    s.put(keys.vehicle_key(MISSION, 2, "cmd"), blob)
                    self.sent["cmd"] += 1
                # the world's part on its own keys: a pose far from the real one, an empty scan
                s.put(
                    keys.vehicle_key(MISSION, 2, "pose"),
                    codec.encode_pose(self.mid, 2, seq, k, 0, 0, 0, False),
                )
                r_s, r_o = self.mc.obs.r_s, self.mc.obs.r_o
                scan = codec.encode_scan(
                    self.mid,
                    2,
                    seq,
                    k,
                    0,
                    0,
                    r_s,
                    r_o,
                    np.ones(n_disc, bool),
                    np.zeros((2 * r_o - 1) ** 2, bool),
                )
                s.put(keys.vehicle_key(MISSION, 2, "scan"), scan)
                self.sent["pose"] += 1
                # D: what a member on the rogue router would hear
                for v in range(self.mc.n_vehicles):
                    self.rogue.put(
                        keys.vehicle_key(MISSION, v, "pose"),
                        codec.encode_pose(self.mid, v, seq, k, 1, 1, 0, False),
                    )
                done = {"state": "done", "reason": "forged"}
                self.rogue.put(keys.world_status(MISSION), codec.encode_status(self.mid, 0, seq, k, done))
                self.sent["rogue"] += 1
                time.sleep(0.01)
            del subs, qs


class AttackedSwarm(LocalSwarm):
    """The swarm with the attacker up before the first agent starts (so it answers their
    start-up queries)."""

    attacker: Attacker

    def start_agent(self, i: int, tag: str = "") -> subprocess.Popen:
        if not self.attacker.ready.is_set():
            threading.Thread(target=self.attacker.run, daemon=True).start()
            assert self.attacker.ready.wait(20)
        return super().start_agent(i, tag)


def _status(log: str) -> dict:
    line = [x for x in log.splitlines() if ": status {" in x][-1]
    return json.loads(line.split(": status ", 1)[1])


def test_a_captured_boat_changes_nothing_in_a_running_secure_swarm(tmp_path):
    cfg = SwarmConfig(
        mission=MISSION, scenario="small", policy="revisit", episode=56, overrides={"fusion": "evidence"}
    )
    sim, traj = simulate(cfg)
    sw = AttackedSwarm(cfg, tmp_path, secure=True)
    k = tmp_path / "keys"
    # D: the attacker's own router (no access control) presents the stolen certificate, and
    # every member tries it first
    rogue_at = f"tls/127.0.0.1:{free_port()}"
    rogue_net = NetConfig(
        mode="router",
        listen=[rogue_at],
        tls_ca=str(k / "ca.pem"),
        tls_cert=str(k / "usv-2.pem"),
        tls_key=str(k / "usv-2.key"),
    )
    with zenoh.open(zenoh_config(rogue_net)) as rogue:
        for path in (sw.agent_cfg, sw.world_cfg):
            c = json.loads(path.read_text())
            c["net"]["connect"] = [rogue_at, *c["net"]["connect"]]
            path.write_text(json.dumps(c))
        net = NetConfig(**{**json.loads(sw.agent_cfg.read_text())["net"], "connect": [sw.endpoint]})
        sw.attacker = Attacker(net, cfg.mission_config(), str(k / "usv-2.key"), rogue)
        with sw:
            result = sw.follow()
        sw.attacker.stop.set()
    assert result["success"] and result["search_time"] == int(sim["search_time"][0])
    assert np.array_equal(swarm_traj(tmp_path), traj), "the mission is the simulator's, step for step"
    sent = sw.attacker.sent
    assert (
        sent["cmd"] > 50
        and sent["latest"] >= 1
        and sent["copy"] >= 2
        and min(sent["pose"], sent["rogue"]) > 25
    )
    assert result["dropped"].get("vehicle", 0) >= 50, result["dropped"]  # A: filed under nobody
    for i in (0, 1):
        dropped = _status((tmp_path / f"agent{i}.log").read_text())["dropped"]
        assert dropped.get("vehicle", 0) >= 1, dropped  # B: a map of 1 on 2's key
        assert dropped.get("signature", 0) >= 2, dropped  # C: neither forgery is i's own word
        log = (tmp_path / f"agent{i}.log").read_text()
        assert "own evidence on 0 cells" in log
    assert sw.attacker.heard == [], "the router refused the attacker's pose and scan writes"


def test_the_operator_revokes_a_captured_boat_in_a_running_swarm(tmp_path):
    """At step 10 the operator lists vehicle 2's identities in the router's config and sends it
    SIGHUP: the router reopens under the new access control, the world and agents 0 and 1
    reconnect, vehicle 2 may neither write nor read, and the mission ends without it (its
    strip handed over, as for a lost boat)."""
    cfg = SwarmConfig(
        mission="revoke",
        scenario="small",
        policy="lawnmower",
        episode=1,
        step_period=0.1,
        overrides={"fusion": "evidence", "protocol": "field"},
        net=NetConfig(lease_ms=1000),
    )
    at = {}
    with LocalSwarm(cfg, tmp_path, secure=True) as sw:
        router = sw.procs[0]

        def on_step(k: int) -> None:
            if k >= 10 and "step" not in at:
                c = json.loads(sw.agent_cfg.read_text())
                c["net"]["revoked"] = ["usv-2", "bridge-2"]
                sw.agent_cfg.write_text(json.dumps(c))
                router.send_signal(signal.SIGHUP)
                at["step"] = k

        result = sw.follow(on_step)
        assert router.poll() is None, "the router reloads; it does not exit"
    traj = swarm_traj(tmp_path)
    k = at["step"] + 10
    assert result["found"] and not result["collided"], result
    assert (traj[k:, 2] == traj[k, 2]).all(), "vehicle 2 is not steered after its revocation"
    assert (traj[k:, 0] != traj[k, 0]).any() and (traj[k:, 1] != traj[k, 1]).any()
    assert result["agent_exit_codes"][:2] == [0, 0]
