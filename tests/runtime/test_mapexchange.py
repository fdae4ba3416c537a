"""What a vehicle's ``map/latest`` queryable answers, against the map stream it publishes: a late
joiner (the ground station, a restarted agent) that takes the reply and then applies the deltas
heard after it holds the vehicle's map, whenever in the step it asked. The agent's real step
loop, the real codec and ``runtime.mapstate.apply_map`` (the station's and the agents' intake)."""

import numpy as np
import pytest

from runtime import codec, keys
from runtime.agent import Agent
from runtime.mapstate import apply_map
from runtime.swarm_config import SwarmConfig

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
        self.key_expr, self.replies = key, []

    def reply(self, key: str, blob: bytes) -> None:
        self.replies.append(blob)


def ask(a: Agent) -> codec.Message:
    q = Query(keys.vehicle_key(a.cfg.mission, a.me, "map/latest"))
    a.on_query(q)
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
    a.serve()  # what the agent's start-up (recover) leaves
    pubs = {t: Publisher() for t in ("map", "delta", "cmd", "status")}
    replies = [ask(a)]
    for k in range(1, 30):
        put(a, 0, k, (2 + k % 6, 2), rng)  # R_c = 9 cells from both others: no fusion waits
        a.try_step(pubs, now=0.0)
        assert a.pending is not None and a.published_step == k  # its map is out, the step goes on
        (msg,) = [m for m in (decode(a, pubs["map"]), decode(a, pubs["delta"])) if m and m.step == k]
        for old in replies:  # a joiner that asked during the step before follows on from it
            held = apply_map(None, -1, old, a.shape[1], evidence)
            held = apply_map(held, old.step, msg, a.shape[1], evidence)
            np.testing.assert_array_equal(held, a.published_own if evidence else a.published_t)
        replies = [ask(a)]  # between its map and its command: lock-step holds most of a step here
        put(a, 1, k, (18, 18), rng)
        put(a, 2, k, (2, 18), rng)
        a.try_step(pubs, now=0.0)
        assert a.pending is None and a.step == k
        replies.append(ask(a))  # after its command
        assert [r.step for r in replies] == [k, k]
    assert len(pubs["map"].sent) == 2 and len(pubs["delta"].sent) == 27  # keyframes at 1 and 26
