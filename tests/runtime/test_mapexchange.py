"""What a vehicle's ``map/latest`` queryable answers, against the map stream it publishes: a late
joiner (the ground station, a restarted agent) that takes the reply and then applies the deltas
heard after it holds the vehicle's map, whenever in the step it asked. The agent's real step
loop, the real codec and ``runtime.mapstate.apply_map`` (the station's and the agents' intake)."""

import numpy as np
import pytest

from runtime import codec, keys
from runtime.agent import Agent
from runtime.mapstate import apply_map
from runtime.pki import make_keys, tls_paths
from runtime.swarm_config import NetConfig, SwarmConfig

OVER = {"width": 20, "height": 20, "n_vehicles": 3, "n_targets": 1, "n_obstacles": 0}


class Publisher:
    """The one member of ``zenoh.Publisher`` the step loop uses."""

    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def put(self, blob: bytes) -> None:
        self.sent.append(blob)


class Query:
    """The two members of ``zenoh.Query`` that ``MapExchange.on_query`` uses."""

    def __init__(self, key: str) -> None:
        self.key_expr, self.replies, self.keyed = key, [], []

    def reply(self, key: str, blob: bytes) -> None:
        self.replies.append(blob)
        self.keyed.append((key, blob))


def ask(a: Agent) -> codec.Message:
    q = Query(keys.vehicle_key(a.cfg.mission, a.me, "map/latest"))
    a.maps.on_query(q)
    assert len(q.replies) == 1
    return codec.decode(q.replies[0], a.mid, a.shape, a.mc.n_vehicles)


def decode(a: Agent, pub: Publisher) -> codec.Message | None:
    return codec.decode(pub.sent[-1], a.mid, a.shape, a.mc.n_vehicles) if pub.sent else None


def put(a: Agent, j: int, step: int, cell: tuple[int, int], rng: np.random.Generator) -> None:
    """The world's pose of vehicle ``j`` at ``step`` (and this vehicle's scan there)."""
    a.handle(
        keys.vehicle_key(a.cfg.mission, j, "pose"), codec.encode_pose(a.mid, j, step, step, *cell, 0, False)
    )
    if j == a.me:
        r_o, z = a.mc.obs.r_o, rng.random(len(a.map.disc_dx)) < 0.3
        blob = codec.encode_scan(
            a.mid, j, step, step, *cell, a.mc.obs.r_s, r_o, z, np.zeros((2 * r_o - 1) ** 2, bool)
        )
        a.handle(keys.vehicle_key(a.cfg.mission, j, "scan"), blob)


@pytest.mark.parametrize("fusion", ["evidence", "consensus"])
def test_a_reply_from_any_point_of_a_step_is_the_map_the_next_delta_applies_to(fusion):
    a = Agent(SwarmConfig(mission="latest", lockstep=True, overrides={**OVER, "fusion": fusion}), 0)
    evidence, rng = fusion == "evidence", np.random.default_rng(3)
    a.peers[1].alive = a.peers[2].alive = True  # in lock-step the step waits for their poses
    a.maps.serve()  # what the agent's start-up (recover) leaves
    pubs = {t: Publisher() for t in ("map", "delta", "cmd", "status")}
    replies = [ask(a)]
    for k in range(1, 30):
        put(a, 0, k, (2 + k % 6, 2), rng)  # R_c = 9 cells from both others: no fusion waits
        a.try_step(pubs, now=0.0)
        assert a.pending is not None and a.maps.published_step == k  # its map is out, the step goes on
        (msg,) = [m for m in (decode(a, pubs["map"]), decode(a, pubs["delta"])) if m and m.step == k]
        for old in replies:  # a joiner that asked during the step before follows on from it
            held = apply_map(None, -1, old, a.shape[1], evidence)
            held = apply_map(held, old.step, msg, a.shape[1], evidence)
            np.testing.assert_array_equal(held, a.maps.published_own if evidence else a.maps.published_t)
        replies = [ask(a)]  # between its map and its command: lock-step holds most of a step here
        put(a, 1, k, (18, 18), rng)
        put(a, 2, k, (2, 18), rng)
        a.try_step(pubs, now=0.0)
        assert a.pending is None and a.step == k
        replies.append(ask(a))  # after its command
        assert [r.step for r in replies] == [k, k]
    assert len(pubs["map"].sent) == 2 and len(pubs["delta"].sent) == 27  # keyframes at 1 and 26


def _sense(a: Agent, steps: range, rng: np.random.Generator) -> None:
    r_o = a.mc.obs.r_o
    for k in steps:
        z = rng.random(len(a.map.disc_dx)) < 0.3
        a.map.sense(3 + k % 10, 4, z, r_o, np.zeros((2 * r_o - 1) ** 2, bool))


def _replies(a: Agent, key: str) -> list[tuple[str, bytes]]:
    q = Query(keys.vehicle_key(a.cfg.mission, a.me, key))
    a.maps.on_query(q)
    return q.keyed


@pytest.mark.parametrize("recovered", [True, False])
def test_a_restarted_vehicle_is_a_new_epoch_that_adds_to_its_earlier_counts_once(recovered):
    """Vehicle 1 restarts; its recovery from vehicle 0's copy succeeds or fails. Either way
    vehicle 0 drops nothing of the new stream and holds every count of vehicle 1 once, and a
    late joiner (vehicle 2) holds what vehicle 1 itself holds."""
    cfg = SwarmConfig(mission="epoch", lockstep=True, overrides={**OVER, "fusion": "evidence"})
    rng = np.random.default_rng(5)
    a, old = Agent(cfg, 0), Agent(cfg, 1)
    _sense(old, range(1, 6), rng)
    a.handle(keys.vehicle_key(cfg.mission, 1, "map"), old.maps.keyframe(5))
    np.testing.assert_array_equal(a.peers[1].evidence(), old.map.own)
    late_old = codec.encode_delta(
        a.mid,
        1,
        99,
        6,
        codec.MapKind.COUNTS,
        a.shape,
        5,
        np.array([0]),
        np.full((2, 1), 1),
        epoch=old.maps.epoch,
    )

    new = Agent(cfg, 1)
    new.maps.epoch = old.maps.epoch  # restarted within the same millisecond: recovery must still move it on
    a.step = 5
    a.maps.serve()
    copies = [(k, b, True) for k, b in _replies(a, "copy/1")] if recovered else []
    new.maps.recover_from(copies + [(k, b, False) for k, b in _replies(a, "map/latest")])
    assert codec.epoch_after(new.maps.epoch, old.maps.epoch) or not recovered
    if not recovered:
        new.maps.epoch = codec.next_epoch(old.maps.epoch)  # its own clock, a millisecond on
    np.testing.assert_array_equal(new.map.own, old.map.own if recovered else 0)
    _sense(new, range(7, 10), rng)
    pubs = {t: Publisher() for t in ("map", "delta")}
    for k in (9, 10):  # a keyframe, then a delta on it
        if k == 10:
            _sense(new, range(10, 11), rng)
        new.maps.publish(pubs["map"], pubs["delta"], k)
    a.handle(keys.vehicle_key(cfg.mission, 1, "map"), pubs["map"].sent[-1])
    a.handle(keys.vehicle_key(cfg.mission, 1, "map/delta"), pubs["delta"].sent[-1])
    assert a.counters.snapshot() == {}, "nothing of the new stream is dropped"
    everything = old.map.own + new.map.stream()  # each scan of vehicle 1 once
    np.testing.assert_array_equal(a.peers[1].evidence(), everything)
    np.testing.assert_array_equal(new.map.own, everything if recovered else new.map.stream())
    a.handle(keys.vehicle_key(cfg.mission, 1, "map/delta"), late_old)  # the old stream, late
    assert a.counters.snapshot() == {"epoch": 1}
    np.testing.assert_array_equal(a.peers[1].evidence(), everything)

    joiner = Agent(cfg, 2)
    new.maps.serve()
    joiner.maps.recover_from([(k, b, False) for k, b in _replies(new, "map/latest")])
    np.testing.assert_array_equal(joiner.peers[1].evidence(), new.map.own)


def test_recovery_takes_no_reply_whose_header_is_not_about_the_vehicle_its_key_names():
    """A captured vehicle (3) answers the queries on its own keys with headers about others: a
    map of vehicle 1 far ahead, and "own evidence" of the asker. The key the router authorised
    says who sent it; the reply is dropped as ``vehicle`` and the asker holds nothing of it."""
    cfg = SwarmConfig(
        mission="forge", lockstep=True, overrides={**OVER, "n_vehicles": 4, "fusion": "evidence"}
    )
    a = Agent(cfg, 0)
    a.step = 201
    counts = np.zeros((2, 20, 20), dtype=np.int64)
    counts[0] = 1
    fake_map = codec.encode_map(a.mid, 1, 1, 201, codec.MapKind.COUNTS, counts, 7)
    fake_own = codec.encode_map(a.mid, 0, 2, 201, codec.MapKind.COUNTS, counts, 7)
    used = a.maps.recover_from(
        [
            (keys.vehicle_key(cfg.mission, 3, "map/latest"), fake_map, False),
            (keys.vehicle_key(cfg.mission, 3, "copy/2"), fake_own, True),  # about 0, keyed as a copy of 2
        ]
    )
    assert used == 0 and a.counters.snapshot() == {"vehicle": 2}
    assert a.peers[1].map_step == -1 and a.peers[1].evidence() is None and not a.map.own.any()
    # keyed as a copy of vehicle 0 by its holder it is taken: nothing but a signature (secure
    # mode, below) tells the asker's own messages from a replier's forgery
    assert a.maps.recover_from([(keys.vehicle_key(cfg.mission, 3, "copy/0"), fake_own, True)]) == 1
    assert (a.map.own == counts).all()


def _secure(tmp_path, n: int) -> SwarmConfig:
    make_keys(tmp_path / "keys", n)
    k = tmp_path / "keys"
    net = NetConfig(mode="client", **tls_paths(k))
    return SwarmConfig(
        mission="signed", lockstep=True, net=net, overrides={**OVER, "n_vehicles": n, "fusion": "evidence"}
    )


def test_a_relayed_copy_is_the_vehicles_own_signed_word_and_nothing_else(tmp_path):
    """Secure mode: vehicle 0's map messages carry its signature; vehicle 2 relays them verbatim
    on ``copy/0`` and a restarted vehicle 0 rebuilds exactly its own evidence from them. What a
    captured vehicle (1) makes up (unsigned, signed with its own key, or 0's message with one
    count changed) is dropped as ``signature`` and adds nothing."""
    cfg, rng = _secure(tmp_path, 3), np.random.default_rng(8)
    old, holder, thief = Agent(cfg, 0), Agent(cfg, 2), Agent(cfg, 1)
    pubs = {t: Publisher() for t in ("map", "delta")}
    for k in range(1, 8):  # a keyframe at 1, deltas after it
        _sense(old, range(k, k + 1), rng)
        old.maps.publish(pubs["map"], pubs["delta"], k)
    for blob in pubs["map"].sent[:1] + pubs["delta"].sent:
        assert codec.signature_of(blob) is not None and holder.maps.keyring.verify(0, blob)
        assert not holder.maps.keyring.verify(1, blob)
        holder.handle(
            keys.vehicle_key(cfg.mission, 0, "map/delta" if blob in pubs["delta"].sent else "map"), blob
        )
    assert holder.counters.snapshot() == {}
    holder.maps.serve()
    relayed = _replies(holder, "copy/0")
    assert len(relayed) == 7 and all(k.endswith("/2/copy/0") for k, _ in relayed)

    counts = np.zeros((2, 20, 20), dtype=np.int64)
    counts[0] = 3
    forged = codec.encode_map(thief.mid, 0, 1, 7, codec.MapKind.COUNTS, counts, old.maps.epoch)
    tampered = bytearray(relayed[-1][1])
    tampered[20] ^= 1  # the header's step: still a well-formed message
    lies = [forged, thief.maps.signer(forged), bytes(tampered)]
    new = Agent(cfg, 0)
    used = new.maps.recover_from([(keys.vehicle_key(cfg.mission, 1, "copy/0"), b, True) for b in lies])
    assert used == 0 and new.counters.snapshot() == {"signature": 3} and not new.map.own.any()
    new = Agent(cfg, 0)
    replies = [(k, b, True) for k, b in relayed] + [
        (keys.vehicle_key(cfg.mission, 1, "copy/0"), b, True) for b in lies
    ]
    assert new.maps.recover_from(replies) == 7
    np.testing.assert_array_equal(new.map.own, old.map.own)
    np.testing.assert_array_equal(new.map.earlier, old.map.own)
    assert codec.epoch_after(new.maps.epoch, old.maps.epoch) or new.maps.epoch != old.maps.epoch


def test_secure_mode_refuses_a_certificate_the_swarms_ca_did_not_issue(tmp_path):
    cfg = _secure(tmp_path, 2)
    make_keys(tmp_path / "other", 2)
    (tmp_path / "keys" / "usv-1.pem").write_bytes((tmp_path / "other" / "usv-1.pem").read_bytes())
    with pytest.raises(ValueError, match="usv-1's certificate is not issued by the swarm's CA"):
        Agent(cfg, 0)
    (tmp_path / "keys" / "usv-1.pem").write_bytes((tmp_path / "keys" / "world.pem").read_bytes())
    with pytest.raises(ValueError, match="the certificate given for usv-1 names"):
        Agent(cfg, 0)
