"""The ground station's state: real encoded messages in, the view out (no network)."""

import base64
import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from runtime import codec, keys
from runtime.belief import from_counts
from runtime.codec import MapKind
from runtime.swarm_config import BridgeConfig, SwarmConfig
from sim_bridge.groundstation.server import parse_http
from sim_bridge.groundstation.state import StationState
from sim_bridge.mavlink.geo import Geo

M = "gs"
MID = codec.mission_id(M)
H = W = 32


def station(fusion: str = "evidence", **kw) -> StationState:
    return StationState(SwarmConfig(mission=M, scenario="small", overrides={"fusion": fusion}, **kw))


def key(v, topic):
    return keys.vehicle_key(M, v, topic)


def counts(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 3, size=(2, H, W))


def levels(snap: dict) -> np.ndarray:
    return np.frombuffer(base64.b64decode(snap["map"]), dtype=np.uint8).reshape(H, W)


def test_the_fused_map_is_every_vehicles_evidence_summed_through_keyframes_and_deltas():
    s = station()
    a, b = counts(1), counts(2)
    s.handle(key(0, "map"), codec.encode_map(MID, 0, 1, 1, MapKind.COUNTS, a))
    s.handle(key(1, "map"), codec.encode_map(MID, 1, 1, 1, MapKind.COUNTS, b))
    b2 = b.copy()
    b2[:, 3, 4] += [2, 5]
    b2[:, 0, 31] += [1, 0]
    cells = np.array([31, 3 * W + 4])
    s.handle(
        key(1, "map/delta"),
        codec.encode_delta(MID, 1, 2, 2, MapKind.COUNTS, (H, W), 1, cells, b2.reshape(2, -1)[:, cells]),
    )
    t, seen = s.fused()
    total = a + b2
    assert np.array_equal(t, from_counts(total[0], total[1], s.mc.sensor))
    assert np.array_equal(seen, total.sum(0) > 0)
    snap = s.snapshot()
    lv = levels(snap)
    assert np.array_equal(lv == 0, total.sum(0) == 0)  # unseen cells are 0, every seen one is not
    assert snap["progress"]["searched"] == pytest.approx(seen.mean())
    assert snap["progress"]["undecided"] == int((np.abs(t) < s.mc.sensor.threshold).sum())
    assert [v["map_step"] for v in snap["vehicles"]] == [1, 2, -1]
    json.dumps(snap, allow_nan=False)  # plain JSON, nothing numpy left in it


def test_bad_messages_are_dropped_and_counted_against_their_sender():
    s = station()
    good = counts(3)
    s.handle(key(1, "map"), codec.encode_map(MID, 1, 1, 5, MapKind.COUNTS, good))
    bad = [
        (key(1, "map"), b"garbage", "short"),
        (key(1, "map"), b"XXXX" + bytes(40), "magic"),
        (key(1, "pose"), codec.encode_pose(codec.mission_id("other"), 1, 1, 1, 2, 2, 0, False), "mission"),
        (key(2, "pose"), codec.encode_pose(MID, 1, 1, 1, 2, 2, 0, False), "vehicle"),  # key says 2
        (key(1, "map"), codec.encode_map(MID, 1, 2, 4, MapKind.COUNTS, good), "sequence"),  # older
        (key(1, "map"), codec.encode_map(MID, 1, 2, 6, MapKind.COUNTS, good - 1), "sequence"),  # shrinks
        (
            key(1, "map/delta"),
            codec.encode_delta(
                MID, 1, 3, 7, MapKind.COUNTS, (H, W), 3, np.array([0]), good.reshape(2, -1)[:, :1] + 1
            ),
            "gap",
        ),
        (key(1, "map"), codec.encode_map(MID, 1, 4, 8, MapKind.LOGODDS_F32, np.zeros((H, W))), "payload"),
        (key(1, "pose"), codec.encode_pose(MID, 1, 1, 1, 99, 2, 0, False), "payload"),  # off the area
        (key(1, "map"), codec.encode_map(MID, 1, 5, 9, MapKind.COUNTS, np.zeros((2, 8, 8))), "shape"),
    ]
    for k, data, _ in bad:
        s.handle(k, data)
    snap = s.snapshot()
    dropped = {
        r: snap["vehicles"][1]["dropped"].get(r, 0) + snap["vehicles"][2]["dropped"].get(r, 0)
        for r in {r for *_, r in bad}
    }
    expected: dict[str, int] = {}
    for *_, r in bad:
        expected[r] = expected.get(r, 0) + 1
    assert dropped == expected
    assert snap["station"]["dropped"] == expected and snap["station"]["received"] == len(bad) + 1
    assert snap["vehicles"][1]["map_step"] == 5  # the good map stands
    assert np.array_equal(s.fused()[0], from_counts(good[0], good[1], s.mc.sensor))


def test_consensus_maps_are_averaged_and_counts_refused():
    s = station("consensus")
    t0, t1 = np.full((H, W), -2.0, dtype=np.float32), np.zeros((H, W), dtype=np.float32)
    t1[0, :5] = 4.0
    s.handle(key(0, "map"), codec.encode_map(MID, 0, 1, 1, MapKind.LOGODDS_F32, t0))
    s.handle(key(1, "map"), codec.encode_map(MID, 1, 1, 1, MapKind.LOGODDS_F32, t1))
    s.handle(key(2, "map"), codec.encode_map(MID, 2, 1, 1, MapKind.COUNTS, counts(4)))
    assert np.allclose(s.fused()[0], (t0 + t1) / 2)
    assert s.snapshot()["vehicles"][2]["dropped"] == {"payload": 1}


def test_poses_tracks_links_declared_cells_and_the_end():
    s = station()
    snap = s.snapshot()
    assert [v["link"] for v in snap["vehicles"]] == ["unknown"] * 3 and snap["progress"]["elapsed"] is None
    for v in range(3):
        s.liveliness(keys.alive(M, v), True)
    s.liveliness(keys.alive(M, "world"), True)
    for k in range(4):
        for v in range(3):
            s.handle(key(v, "pose"), codec.encode_pose(MID, v, k, k, v + k, 10, 6, False))
        s.handle(keys.world_status(M), codec.encode_status(MID, 0, k, k, {"state": "running", "step": k}))
    s.handle(key(0, "pose"), codec.encode_pose(MID, 0, 9, 3, 3, 10, 6, False))  # the same step again
    s.handle(key(1, "cmd"), codec.encode_cmd(MID, 1, 1, 4, 0, False, np.array([5, 40])))
    s.handle(key(2, "cmd"), codec.encode_cmd(MID, 2, 1, 4, 0, False, np.array([40, 70])))
    s.liveliness(keys.alive(M, 2), False)
    snap = s.snapshot()
    assert [v["link"] for v in snap["vehicles"]] == ["alive", "alive", "lost"]
    assert snap["vehicles"][0]["track"] == [[0, 10], [1, 10], [2, 10], [3, 10]]
    assert (snap["vehicles"][2]["x"], snap["vehicles"][2]["y"], snap["vehicles"][2]["heading"]) == (5, 10, 6)
    assert snap["declared"] == [5, 40, 70] and snap["progress"]["declared"] == 3
    assert snap["progress"]["step"] == 3 and snap["progress"]["outcome"] is None
    assert (
        snap["vehicles"][1]["age"] is not None and snap["vehicles"][0]["age"] is None
    )  # 0 sent nothing itself
    done = {"state": "done", "steps": 4, "found": True, "success": True, "targets": [[3, 4], [20, 7]]}
    s.handle(keys.world_status(M), codec.encode_status(MID, 0, 9, 4, done))
    snap = s.snapshot()
    assert snap["targets"] == [[3, 4], [20, 7]] and snap["world"]["state"] == "done"
    for v in range(2):  # after the end the agents exit: their boats are finished, not lost
        s.liveliness(keys.alive(M, v), False)
    assert [v["link"] for v in s.snapshot()["vehicles"]] == ["finished", "finished", "lost"]
    assert snap["progress"]["outcome"] == {"steps": 4, "found": True, "success": True}
    assert snap["progress"]["elapsed"] == s.snapshot()["progress"]["elapsed"]  # frozen at the end


def test_a_bridged_boat_shows_its_fix_and_its_autopilot_mode():
    s = station(bridge=BridgeConfig(origin_lat=-35.0, origin_lon=149.0))
    s.handle(key(0, "pose"), codec.encode_pose(MID, 0, 1, 2, 4, 6, 0, False))
    s.handle(key(1, "pose"), codec.encode_pose(MID, 1, 1, 2, 7, 1, 0, False))
    fix = {
        "link": "ok",
        "step": 2,
        "holding": False,
        "mode": "GUIDED",
        "armed": True,
        "lat": -35.0001,
        "lon": 149.0004,
    }
    s.handle(key(0, "bridge"), codec.encode_status(MID, 0, 2, 2, fix))
    s.handle(key(1, "bridge"), codec.encode_status(MID, 1, 2, 2, {"link": "lost", "mode": None, "lat": None}))
    v0, v1, v2 = s.snapshot()["vehicles"]
    assert v0["latlon"] == [-35.0001, 149.0004] and v0["bridge"]["mode"] == "GUIDED" and v0["bridge"]["armed"]
    # no fix reported: the centre of the cell it is in
    assert v1["latlon"] == pytest.approx(list(Geo(-35.0, 149.0).to_latlon(7, 1)))
    assert v1["bridge"]["link"] == "lost" and v2["bridge"] is None and v2["latlon"] is None


def test_callbacks_on_many_threads_and_snapshots_at_once():
    s = station()
    errors: list[BaseException] = []
    steps = 150

    def traffic(v: int) -> list[tuple[str, bytes]]:
        """Vehicle v's poses and maps, encoded beforehand: only the station runs on the threads."""
        out, own = [], np.zeros((2, H, W), dtype=np.int64)
        for k in range(1, steps + 1):
            out.append((key(v, "pose"), codec.encode_pose(MID, v, k, k, k % W, v, 0, False)))
            prev = own.copy()
            own[1, v, k % W] += 1
            cells = np.flatnonzero((own != prev).any(0))
            out.append(
                (
                    key(v, "map/delta"),
                    codec.encode_delta(
                        MID, v, k, k, MapKind.COUNTS, (H, W), k - 1, cells, own.reshape(2, -1)[:, cells]
                    ),
                )
                if k > 1
                else (key(v, "map"), codec.encode_map(MID, v, k, k, MapKind.COUNTS, own))
            )
        return out

    def vehicle(msgs: list[tuple[str, bytes]]) -> None:
        try:
            for k, data in msgs:
                s.handle(k, data)
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=vehicle, args=(traffic(v),)) for v in range(3)]
    for t in threads:
        t.start()
    while any(t.is_alive() for t in threads):
        json.dumps(s.snapshot())
    for t in threads:
        t.join()
    assert not errors
    snap = s.snapshot()
    assert all(
        len(v["track"]) == steps and v["map_step"] == steps and not v["dropped"] for v in snap["vehicles"]
    )
    t, _ = s.fused()
    assert (s.vehicles[0].counts[1].sum(), s.vehicles[2].counts[1].sum()) == (steps, steps)
    assert np.count_nonzero(t) == 3 * W  # rows 0..2, every column looked at


@pytest.mark.parametrize("bad", ["8080", "localhost:", ":80", "host:99999", "host:http"])
def test_a_bad_http_address_is_one_clear_error(bad):
    with pytest.raises(ValueError, match="HOST:PORT"):
        parse_http(bad)
    assert parse_http("0.0.0.0:8080") == ("0.0.0.0", 8080) and parse_http("[::1]:9") == ("::1", 9)


def test_a_delta_with_no_map_under_it_marks_its_vehicle_for_a_keyframe_once():
    s = station()
    delta = codec.encode_delta(MID, 1, 1, 5, MapKind.COUNTS, (H, W), 4, np.array([3]), np.array([[1], [1]]))
    s.handle(key(1, "map/delta"), delta)
    s.handle(key(1, "map/delta"), delta)
    s.handle(key(0, "pose"), b"junk")  # other drops ask for nothing
    assert s.take_stale() == [1] and s.take_stale() == [] and s.take_stale(wait=0.05) == []
    # the asking thread waits for a gap and wakes on it, not at the end of its wait
    other = codec.encode_delta(MID, 2, 1, 5, MapKind.COUNTS, (H, W), 4, np.array([3]), np.array([[1], [1]]))
    threading.Timer(0.2, s.handle, (key(2, "map/delta"), other)).start()
    t0 = time.monotonic()
    assert s.take_stale(wait=30.0) == [2] and time.monotonic() - t0 < 20.0


def test_the_completion_test_runs_on_the_fused_map_and_its_history_falls():
    from runtime.completion import need, risks

    s = station()
    mc = s.mc
    own = np.zeros((2, H, W), dtype=np.int64)
    history = []
    for k in range(1, 12):  # vehicle 0 sees every cell empty once a step, but (6, 5): a hit each time
        own[1] += 1
        own[:, 5, 6] = [k, 0]
        s.handle(key(0, "map"), codec.encode_map(MID, 0, k, k, MapKind.COUNTS, own.copy()))
        s.handle(key(0, "pose"), codec.encode_pose(MID, 0, k, k, 1, 1, 0, False))
        c = s.snapshot()["completion"]
        history.append(c["p_missed"])
        t = from_counts(own[0], own[1], mc.sensor).ravel()
        p_false, p_missed = risks(t, mc.completion)
        assert c["p_false"] == pytest.approx(p_false, abs=1e-12) and c["p_missed"] == pytest.approx(p_missed)
        assert c["max_false"] == mc.max_false and c["max_missed"] == mc.max_missed
        assert set(c["needed"]) == set(np.flatnonzero(need(t, mc.completion) >= 1e-3).tolist())
        assert c["complete"] == (p_false <= mc.max_false and p_missed <= mc.max_missed)
    # the target-like cell holds the missed probability up until the test declares it
    assert history[5] > 0.5 and history[-1] < mc.max_missed
    assert c["declared"] == [5 * W + 6] and c["complete"] and c["needed"] == []
    assert [h[0] for h in c["history"]] == list(range(1, 12))


def test_the_page_gets_the_charts_land_scale_north_and_lat_lon_ticks(tmp_path):
    from sim_bridge.chart import area_file

    bay = area_file(Path(__file__).resolve().parents[2] / "examples" / "bay.geojson", tmp_path)
    st = StationState(SwarmConfig(mission=M, area=bay, overrides={"fusion": "evidence"}))
    mc = st.mc
    chart = st.snapshot()["chart"]
    bits = np.unpackbits(np.frombuffer(base64.b64decode(chart["land"]), dtype=np.uint8))[
        : mc.width * mc.height
    ]
    assert (bits.reshape(mc.height, mc.width).astype(bool) == ~mc.water).all()
    a = mc.chart
    assert chart["cell_m"] == a.cell_m and chart["bearing_deg"] == a.bearing_deg
    geo = Geo(a.origin_lat, a.origin_lon, a.cell_m, a.bearing_deg)
    assert len(chart["ticks"]) == 8
    for x, y, lat, lon in chart["ticks"]:
        assert (lat, lon) == pytest.approx(geo.to_latlon(x, y), abs=1e-9)
    # a rectangle: no land at all, the bridge settings' grid
    plain = station().snapshot()["chart"]
    assert not np.unpackbits(np.frombuffer(base64.b64decode(plain["land"]), dtype=np.uint8)).any()
