import numpy as np

from runtime import codec
from runtime.agent import Agent
from runtime.belief import SensorModel, from_counts
from runtime.codec import MapKind
from runtime.mapstate import VehicleMap
from runtime.swarm_config import SwarmConfig

S = SensorModel()


def test_sense_counts_only_cells_inside_and_evidence_fusion_never_rolls_back():
    vm = VehicleMap(0, 3, 20, 20, "evidence", S, 7)
    z = np.zeros(len(vm.disc_dx), dtype=bool)
    changed = vm.sense(0, 0, z, 3, np.zeros(25, dtype=bool))
    assert (
        vm.own[1].sum()
        == changed.size
        == ((np.arange(20)[:, None] ** 2 + np.arange(20)[None] ** 2) <= 49).sum()
    )
    newer = np.zeros((2, 20, 20), dtype=np.int64)
    newer[0, 5, 5] = 3
    vm.fuse_evidence({1: newer})
    older = np.zeros((2, 20, 20), dtype=np.int64)
    vm.fuse_evidence({1: older})  # a stale copy must not undo what was heard
    assert vm.copies[1, 0, 5, 5] == 3
    assert np.allclose(vm.logodds, from_counts(vm.own[0] + vm.copies[1, 0], vm.own[1] + vm.copies[1, 1], S))


def test_consensus_fusion_weights():
    vm = VehicleMap(0, 4, 5, 5, "consensus", S, 2)
    vm.logodds[:] = 4.0
    vm.fuse_consensus({1: np.zeros((5, 5)), 2: np.full((5, 5), 8.0)})
    # w_self = 1 - 2/4, w_other = 1/4
    assert np.allclose(vm.logodds, 0.5 * 4 + 0.25 * 0 + 0.25 * 8)


def test_agent_drops_and_counts_what_it_cannot_trust():
    cfg = SwarmConfig(mission="m", scenario="small", policy="lawnmower", overrides={"fusion": "evidence"})
    a = Agent(cfg, 0)
    mid = codec.mission_id("m")
    key = codec.encode_map(mid, 1, 1, 5, MapKind.COUNTS, np.ones((2, 32, 32), dtype=np.int64))
    a.handle("usv/m/1/map", key)
    assert a.peers[1].map_step == 5
    a.handle("usv/m/2/map", key)  # key names vehicle 2, message says 1
    a.handle(
        "usv/m/1/map", codec.encode_map(mid, 1, 2, 4, MapKind.COUNTS, np.ones((2, 32, 32)))
    )  # older step
    a.handle(
        "usv/m/1/map", codec.encode_map(mid, 1, 3, 6, MapKind.COUNTS, np.zeros((2, 32, 32)))
    )  # counts shrink
    a.handle(
        "usv/m/1/map/delta",
        codec.encode_delta(mid, 1, 4, 9, MapKind.COUNTS, (32, 32), 7, np.array([3]), np.ones((2, 1))),
    )
    a.handle(
        "usv/m/1/map", codec.encode_map(mid, 1, 5, 7, MapKind.LOGODDS_F32, np.zeros((32, 32)))
    )  # wrong kind
    a.handle("usv/m/1/pose", b"\x00" * 5)
    assert a.counters.dropped == {"vehicle": 1, "sequence": 2, "gap": 1, "payload": 1, "short": 1}
    assert a.peers[1].map_step == 5 and (a.peers[1].counts == 1).all()  # none of it was taken
    # a vehicle adds one scan a step: 4 + 4 observations of a cell by step 6 cannot be
    a.handle(
        "usv/m/1/map/delta",
        codec.encode_delta(mid, 1, 6, 6, MapKind.COUNTS, (32, 32), 5, np.array([3]), np.full((2, 1), 4)),
    )
    a.handle("usv/m/1/map", codec.encode_map(mid, 1, 7, 2**32 - 1, MapKind.COUNTS, np.ones((2, 32, 32))))
    assert a.counters.dropped["counts"] == 1 and a.counters.dropped["step"] == 1
    ok = codec.encode_delta(mid, 1, 6, 6, MapKind.COUNTS, (32, 32), 5, np.array([3]), np.full((2, 1), 3))
    a.handle("usv/m/1/map/delta", ok)
    assert a.peers[1].map_step == 6 and a.peers[1].counts[0, 0, 3] == 3


def test_apply_map_takes_keyframes_and_deltas_and_refuses_what_it_cannot_trust():
    import pytest

    from runtime.codec import DecodeError
    from runtime.mapstate import apply_map

    def dec(blob):
        return codec.decode(blob, shape=(4, 5))

    t = np.arange(20, dtype=np.float32).reshape(4, 5)
    held = apply_map(None, -1, dec(codec.encode_map(1, 0, 1, 3, MapKind.LOGODDS_F32, t)), 5, evidence=False)
    assert np.array_equal(held, t)
    delta = codec.encode_delta(
        1, 0, 2, 4, MapKind.LOGODDS_F32, (4, 5), 3, np.array([1, 7]), np.array([-1.0, -2.0])
    )
    out = apply_map(held, 3, dec(delta), 5, evidence=False)
    assert out[0, 1] == -1.0 and out[1, 2] == -2.0 and out[0, 0] == 0.0
    for held_step, blob, reason in (
        (5, delta, "sequence"),  # older than the map held
        (2, delta, "gap"),  # its base is not the map held
        (-1, codec.encode_map(1, 0, 3, 5, MapKind.COUNTS, np.ones((2, 4, 5))), "payload"),  # evidence's kind
    ):
        with pytest.raises(DecodeError) as err:
            apply_map(out, held_step, dec(blob), 5, evidence=False)
        assert err.value.reason == reason
