"""Secure mode: mutual TLS with per-vehicle certificates and the router's access control."""

import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import zenoh

from runtime import codec, keys
from runtime.codec import MapKind
from runtime.net import zenoh_config
from runtime.pki import make_keys
from runtime.swarm_config import NetConfig, SwarmConfig
from sim_bridge.swarm import free_port, launch, stop
from tests.e2e.test_swarm import simulate, swarm_traj

MISSION = "sec"


def test_secure_swarm_completes_the_same_mission(tmp_path):
    cfg = SwarmConfig(
        mission="sec1", scenario="small", policy="lawnmower", episode=1, overrides={"fusion": "evidence"}
    )
    result = launch(cfg, router=False, out=tmp_path, progress=False, secure=True)
    sim, traj = simulate(cfg)
    assert result["success"] and result["search_time"] == int(sim["search_time"][0])
    assert np.array_equal(swarm_traj(tmp_path), traj)
    assert not list(tmp_path.glob("*.key")) and (tmp_path / "keys" / "usv-0.key").stat().st_mode & 0o077 == 0


@pytest.fixture(scope="module")
def secure_router(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("pki")
    make_keys(tmp / "keys", 3)
    make_keys(tmp / "rogue", 3)  # a second, unrelated CA: the attacker's
    endpoint = f"tls/127.0.0.1:{free_port()}"
    k = tmp / "keys"
    net = NetConfig(
        mode="client",
        connect=[endpoint],
        tls_ca=str(k / "ca.pem"),
        tls_cert=str(k / "{name}.pem"),
        tls_key=str(k / "{name}.key"),
        lease_ms=1000,
    )
    cfg = SwarmConfig(mission=MISSION, scenario="small", net=net)
    path = tmp / "swarm.json"
    path.write_text(cfg.to_json())
    p = subprocess.Popen(
        [sys.executable, "-m", "usv_swarm", "router", "--listen", endpoint, "--config", str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert "mTLS, access control" in p.stdout.readline()
    yield tmp, net
    stop([p])


def _open(net: NetConfig, name: str) -> zenoh.Session:
    conf = zenoh_config(net, name=name)
    conf.insert_json5("connect/timeout_ms", "2000")
    return zenoh.open(conf)


def test_a_client_without_a_certificate_cannot_connect(secure_router):
    tmp, net = secure_router
    no_cert = NetConfig(mode="client", connect=net.connect, tls_ca=net.tls_ca)
    conf = zenoh_config(no_cert)  # the CA, but nothing to show for itself
    conf.insert_json5("connect/timeout_ms", "2000")
    with pytest.raises(zenoh.ZError):
        zenoh.open(conf)
    rogue = NetConfig(
        mode="client",
        connect=net.connect,
        tls_ca=net.tls_ca,
        tls_cert=str(tmp / "rogue" / "{name}.pem"),
        tls_key=str(tmp / "rogue" / "{name}.key"),
    )
    with pytest.raises(zenoh.ZError):  # a certificate, but from another CA
        _open(rogue, "usv-0")


def test_a_client_without_the_ca_cannot_read(secure_router):
    tmp, net = secure_router
    blind = NetConfig(
        mode="client",
        connect=net.connect,
        tls_ca=str(tmp / "rogue" / "ca.pem"),
        tls_cert=net.tls_cert,
        tls_key=net.tls_key,
    )
    with pytest.raises(zenoh.ZError):  # cannot verify the router, so never gets a byte
        _open(blind, "usv-0")


def test_a_vehicle_cannot_publish_under_another_vehicles_key(secure_router):
    _, net = secure_router
    mid = codec.mission_id(MISSION)
    got: list[tuple[str, bytes]] = []
    lock = threading.Lock()

    def on(sample: zenoh.Sample) -> None:
        with lock:
            got.append((str(sample.key_expr), sample.payload.to_bytes()))

    honest = codec.encode_map(mid, 1, 1, 3, MapKind.COUNTS, np.ones((2, 32, 32), dtype=np.int64))
    forged = codec.encode_map(mid, 2, 1, 3, MapKind.COUNTS, np.full((2, 32, 32), 99, dtype=np.int64))
    with _open(net, "usv-2") as victim, _open(net, "usv-1") as attacker, _open(net, "world") as world:
        subs = [s.declare_subscriber(f"usv/{MISSION}/**", on) for s in (victim, world)]
        time.sleep(1.0)
        attacker.put(keys.vehicle_key(MISSION, 1, "map"), honest)  # its own prefix: allowed
        attacker.put(keys.vehicle_key(MISSION, 2, "map"), forged)  # the victim's: refused
        attacker.put(
            keys.vehicle_key(MISSION, 0, "pose"), codec.encode_pose(mid, 0, 1, 3, 5, 5, 0, False)
        )  # world's
        world.put(keys.vehicle_key(MISSION, 0, "pose"), codec.encode_pose(mid, 0, 2, 3, 6, 6, 0, False))
        time.sleep(1.0)
        del subs
    keys_seen = [k for k, _ in got]
    # the victim and the world both got the honest one
    assert keys_seen.count(keys.vehicle_key(MISSION, 1, "map")) == 2
    assert keys.vehicle_key(MISSION, 2, "map") not in keys_seen  # the forgery reached no one
    poses = [codec.decode(b).body for k, b in got if k.endswith("/pose")]
    assert poses and all(p["x"] == 6 for p in poses)  # only the world's pose
    assert all(b != forged for _, b in got)


def test_a_members_certificate_cannot_pass_for_the_router(tmp_path):
    """A boat is captured and its certificate read: a router that presents it (with the real
    CA) gets no member to connect; the same router with the router's certificate does."""
    make_keys(tmp_path / "keys", 2)
    k = tmp_path / "keys"
    for served, opens in (("usv-1", False), ("router", True)):
        endpoint = f"tls/127.0.0.1:{free_port()}"
        net = NetConfig(
            mode="client",
            connect=[endpoint],
            tls_ca=str(k / "ca.pem"),
            tls_cert=str(k / f"{served}.pem"),
            tls_key=str(k / f"{served}.key"),
            lease_ms=1000,
        )
        path = tmp_path / f"{served}.json"
        path.write_text(SwarmConfig(mission=MISSION, scenario="small", net=net).to_json())
        p = subprocess.Popen(
            [sys.executable, "-m", "usv_swarm", "router", "--listen", endpoint, "--config", str(path)],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        try:
            assert "mTLS, access control" in p.stdout.readline()
            member = NetConfig(
                mode="client",
                connect=[endpoint],
                tls_ca=str(k / "ca.pem"),
                tls_cert=str(k / "{name}.pem"),
                tls_key=str(k / "{name}.key"),
            )
            if opens:
                _open(member, "usv-0").close()
            else:
                with pytest.raises(zenoh.ZError):
                    _open(member, "usv-0")
        finally:
            stop([p])


def test_a_revoked_identity_may_neither_write_nor_read(tmp_path):
    """The operator revokes a captured boat (``net.revoked``) and restarts the router: that
    certificate still completes TLS, but nothing it writes reaches anyone and nothing reaches
    it; the other members go on."""
    make_keys(tmp_path / "keys", 3)
    k = tmp_path / "keys"
    endpoint = f"tls/127.0.0.1:{free_port()}"
    net = NetConfig(
        mode="client",
        connect=[endpoint],
        tls_ca=str(k / "ca.pem"),
        tls_cert=str(k / "{name}.pem"),
        tls_key=str(k / "{name}.key"),
        lease_ms=1000,
        revoked=["usv-1"],
    )
    path = tmp_path / "swarm.json"
    path.write_text(SwarmConfig(mission=MISSION, scenario="small", net=net).to_json())
    p = subprocess.Popen(
        [sys.executable, "-m", "usv_swarm", "router", "--listen", endpoint, "--config", str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    got: dict[str, list[str]] = {"usv-1": [], "usv-2": []}
    mid = codec.mission_id(MISSION)
    try:
        assert "revoked: usv-1" in p.stdout.readline()
        with _open(net, "usv-1") as revoked, _open(net, "usv-2") as member, _open(net, "world") as world:
            subs = [
                s.declare_subscriber(f"usv/{MISSION}/**", lambda smp, n=n: got[n].append(str(smp.key_expr)))
                for n, s in (("usv-1", revoked), ("usv-2", member))
            ]
            time.sleep(1.0)
            blob = codec.encode_map(mid, 1, 1, 3, MapKind.COUNTS, np.ones((2, 32, 32), dtype=np.int64))
            revoked.put(keys.vehicle_key(MISSION, 1, "map"), blob)  # its own prefix, but revoked
            world.put(keys.vehicle_key(MISSION, 2, "pose"), codec.encode_pose(mid, 2, 1, 3, 6, 6, 0, False))
            time.sleep(1.0)
            del subs
    finally:
        stop([p])
    assert got["usv-2"] == [keys.vehicle_key(MISSION, 2, "pose")]  # the world's pose, not the revoked map
    # and the revoked boat hears nothing from anyone (its own put comes back within its session)
    assert got["usv-1"] == [keys.vehicle_key(MISSION, 1, "map")]


def test_each_role_writes_only_its_own_part(secure_router):
    """Agent ``usv-1`` writes its command but not boat 1's pose or scan; bridge ``bridge-1``
    writes boat 1's pose and its bridge status (a mission end included) but no scan, command, map
    or world status; sonar ``sonar-1`` writes boat 1's scan and nothing else; none writes for
    vehicle 2."""
    _, net = secure_router
    mid = codec.mission_id(MISSION)
    got: list[str] = []
    lock = threading.Lock()

    def on(sample: zenoh.Sample) -> None:
        with lock:
            got.append(str(sample.key_expr))

    pose = codec.encode_pose(mid, 1, 1, 3, 5, 5, 0, False)
    done = codec.encode_status(mid, 1, 2, 3, {"state": "done", "reason": "field rule"})
    with (
        _open(net, "usv-1") as agent,
        _open(net, "bridge-1") as bridge,
        _open(net, "sonar-1") as sonar,
        _open(net, "station") as ear,
    ):
        sub = ear.declare_subscriber(f"usv/{MISSION}/**", on)
        time.sleep(1.0)
        agent.put(keys.vehicle_key(MISSION, 1, "cmd"), b"agent")
        for topic in ("pose", "scan", "bridge"):
            agent.put(keys.vehicle_key(MISSION, 1, topic), pose)  # the bridge's part: refused
        bridge.put(keys.vehicle_key(MISSION, 1, "pose"), pose)
        bridge.put(keys.vehicle_key(MISSION, 1, "bridge"), done)
        for key in ("1/cmd", "1/map", "1/scan", "2/pose", "world/status"):
            bridge.put(f"usv/{MISSION}/{key}", done)  # not a bridge's: refused
        sonar.put(keys.vehicle_key(MISSION, 1, "scan"), pose)
        for key in ("1/pose", "1/bridge", "1/cmd", "2/scan"):
            sonar.put(f"usv/{MISSION}/{key}", done)  # not a sonar's: refused
        time.sleep(1.0)
        del sub
    assert sorted(got) == sorted(keys.vehicle_key(MISSION, 1, t) for t in ("cmd", "pose", "bridge", "scan"))


def test_swarm_secure_runs_on_the_keys_it_is_given_and_says_which(tmp_path):
    k = tmp_path / "mine"
    run = [sys.executable, "-m", "usv_swarm"]
    subprocess.run([*run, "keys", "--out", str(k), "--vehicles", "3"], check=True, capture_output=True)
    r = subprocess.run(
        [*run, "swarm", "--secure", "--keys", str(k), "--scenario", "small", "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode in (0, 3), r.stderr
    assert f"secure, with the keys in {k}" in r.stdout and not (tmp_path / "o" / "keys").exists()
    (k / "usv-2.key").unlink()
    r = subprocess.run(
        [*run, "swarm", "--secure", "--keys", str(k), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "lacks usv-2.key" in r.stderr, r.stderr
