"""The world's ground station holds exactly the scans the world publishes, at the area's edges
and corners too (the station map decides when a field-protocol mission is over)."""

import numpy as np
import pytest

from runtime import codec
from runtime.completion import risks
from runtime.observe import disc_cells
from runtime.swarm_config import SwarmConfig
from sim_bridge.world import World


class Sent:
    """Records what the world puts on one key (its publisher's ``put``)."""

    def __init__(self) -> None:
        self.blobs: list[bytes] = []

    def put(self, blob: bytes) -> None:
        self.blobs.append(blob)


def test_station_counts_every_published_scan_even_at_the_top_left_corner():
    cfg = SwarmConfig(mission="corner", vehicles=1, overrides={"n_obstacles": 0, "fusion": "evidence"})
    w = World(cfg)
    mc = w.mc
    dy, dx = disc_cells(mc.obs.r_s)
    n1, n0 = np.zeros(mc.cells, dtype=np.int64), np.zeros(mc.cells, dtype=np.int64)
    pubs = {"pose": [Sent()], "scan": [Sent()]}
    cells = [(0, 0), (0, 0), (1, 0), (0, 1), (2, 3), (mc.width - 1, mc.height - 1), (0, 0)]
    for k, cell in enumerate(cells, start=1):
        w.step, w.pos[0] = k, cell
        w._publish(pubs, np.zeros(1, dtype=bool))
        sc = codec.decode(pubs["scan"][0].blobs[-1], mission=w.mid).body
        xs, ys = sc["x"] + dx, sc["y"] + dy
        inside = (xs >= 0) & (xs < mc.width) & (ys >= 0) & (ys < mc.height)
        flat, z = (ys * mc.width + xs)[inside], np.asarray(sc["z"], dtype=bool)[inside]
        np.add.at(n1, flat, z)
        np.add.at(n0, flat, ~z)
        c = w.station.counts[0]
        assert ((c & 0xFFFF) == n1).all() and ((c >> 16) == n0).all(), f"step {k} at {cell}"
        p_false, p_missed = risks(w.station.belief(0), mc.completion)
        assert w.station.p_missed(0) == pytest.approx(p_missed, rel=1e-9), f"step {k} at {cell}"
        assert w.station.p_false(0) == pytest.approx(p_false, rel=1e-9, abs=1e-12)
    assert n1[0] + n0[0] == len(cells) - 1  # every scan but the far corner's sees cell 0


def test_the_world_files_a_command_under_the_vehicle_its_key_names_never_its_header():
    """A captured boat (3) writes commands on its own key whose headers say vehicles 1 and 2:
    the world takes none of them (counted ``vehicle``); its own, and vehicle 1's on its key, go."""
    from runtime import keys

    cfg = SwarmConfig(mission="steer", vehicles=4, overrides={"fusion": "evidence"})
    w = World(cfg)
    w.step = 5

    def cmd(v: int, heading: int) -> bytes:
        return codec.encode_cmd(w.mid, v, 1, 6, heading, False, np.zeros(0, dtype=np.int64))

    for key_v, head_v in ((3, 1), (3, 2), (3, 3), (1, 1)):
        w.inbox.put((keys.vehicle_key(cfg.mission, key_v, "cmd"), cmd(head_v, 4)))
    w._drain(0.1)
    assert sorted(w.cmds) == [1, 3] and w.counters.snapshot() == {"vehicle": 2}
