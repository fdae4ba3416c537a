import contextlib
import struct

import numpy as np
import pytest
import zstandard
from hypothesis import given, settings
from hypothesis import strategies as st

from runtime import codec, keys
from runtime.codec import DecodeError, MapKind, MsgType

MID = codec.mission_id("m1")
u32 = st.integers(0, 2**32 - 1)


@settings(max_examples=60, deadline=None)
@given(
    v=st.integers(0, 20),
    seq=u32,
    step=u32,
    x=st.integers(-(2**31), 2**31 - 1),
    y=st.integers(-(2**31), 2**31 - 1),
    h=st.integers(0, 7),
    hit=st.booleans(),
)
def test_pose_round_trip(v, seq, step, x, y, h, hit):
    m = codec.decode(codec.encode_pose(MID, v, seq, step, x, y, h, hit), mission=MID)
    assert (m.type, m.vehicle, m.seq, m.step) == (MsgType.POSE, v, seq, step)
    assert m.body == {"x": x, "y": y, "heading": h, "collided": hit, "goal": None}


@settings(max_examples=60, deadline=None)
@given(
    option=st.integers(0, 255),
    gx=st.integers(0, 99),
    gy=st.integers(0, 79),
    d=st.lists(st.integers(0, 7999), max_size=30),
)
def test_pose_and_cmd_carry_an_option_goal_and_a_goal_outside_the_area_is_refused(option, gx, gy, d):
    goal = (option, gx, gy)
    m = codec.decode(codec.encode_pose(MID, 1, 1, 3, 5, 6, 2, False, goal), shape=(80, 100))
    assert m.body["goal"] == goal and (m.body["x"], m.body["y"]) == (5, 6)
    cmd = codec.encode_cmd(MID, 1, 1, 3, 4, True, np.array(d, dtype=np.int64), goal)
    m = codec.decode(cmd, shape=(80, 100))
    assert m.body["goal"] == goal and m.body["declared"].tolist() == d and m.body["heading"] == 4
    for blob in (cmd, codec.encode_pose(MID, 1, 1, 3, 5, 6, 2, False, goal)):
        with pytest.raises(DecodeError) as e:
            codec.decode(blob, shape=(gy, 100))  # the goal's row is outside
        assert e.value.reason == "shape"
        with pytest.raises(DecodeError) as e:
            codec.decode(blob[:-1])  # a trailer cut short is no goal and no plain payload
        assert e.value.reason == "payload"


@settings(max_examples=60, deadline=None)
@given(
    z=st.lists(st.booleans(), min_size=1, max_size=300), o=st.lists(st.booleans(), min_size=1, max_size=50)
)
def test_scan_round_trip(z, o):
    m = codec.decode(codec.encode_scan(MID, 2, 1, 5, 10, 11, 7, 3, np.array(z), np.array(o)))
    assert m.body["z"].tolist() == z and m.body["obstacles"].tolist() == o


@settings(max_examples=60, deadline=None)
@given(d=st.lists(st.integers(0, 9999), max_size=30), h=st.integers(0, 7), c=st.booleans())
def test_cmd_round_trip(d, h, c):
    m = codec.decode(codec.encode_cmd(MID, 1, 1, 3, h, c, np.array(d, dtype=np.int64)), shape=(100, 100))
    assert m.body["heading"] == h and m.body["complete"] == c and m.body["declared"].tolist() == d


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), h=st.integers(1, 40), w=st.integers(1, 40))
def test_map_round_trips(seed, h, w):
    rng = np.random.default_rng(seed)
    counts = rng.integers(0, 400, size=(2, h, w))
    m = codec.decode(codec.encode_map(MID, 0, 1, 2, MapKind.COUNTS, counts), shape=(h, w))
    assert np.array_equal(m.body["values"], counts)
    t = rng.normal(scale=5, size=(h, w)).astype(np.float32)
    m = codec.decode(codec.encode_map(MID, 0, 1, 2, MapKind.LOGODDS_F32, t))
    assert np.array_equal(m.body["values"], t)
    m = codec.decode(codec.encode_map(MID, 0, 1, 2, MapKind.LOGODDS_Q, t))
    assert np.abs(m.body["values"] - t).max() <= 1 / 512 + 1e-6
    cells = np.unique(rng.integers(0, h * w, size=min(h * w, 20)))
    vals = rng.integers(0, 500, size=(2, cells.size))
    m = codec.decode(codec.encode_delta(MID, 0, 1, 3, MapKind.COUNTS, (h, w), 2, cells, vals), shape=(h, w))
    assert (
        m.body["base"] == 2
        and np.array_equal(m.body["cells"], cells)
        and np.array_equal(m.body["values"], vals)
    )


def test_status_round_trip():
    m = codec.decode(codec.encode_status(MID, 0, 1, 7, {"state": "done", "steps": 7}))
    assert m.body == {"state": "done", "steps": 7}


def _valid_messages():
    t = np.zeros((8, 8), dtype=np.float32)
    return [
        codec.encode_pose(MID, 1, 1, 1, 3, 4, 2, False),
        codec.encode_scan(MID, 1, 1, 1, 3, 4, 7, 3, np.ones(149, bool), np.zeros(25, bool)),
        codec.encode_cmd(MID, 1, 1, 1, 3, False, np.array([5, 9])),
        codec.encode_map(MID, 1, 1, 1, MapKind.COUNTS, np.zeros((2, 8, 8), dtype=np.int64)),
        codec.encode_map(MID, 1, 1, 1, MapKind.LOGODDS_F32, t),
        codec.encode_delta(
            MID, 1, 1, 2, MapKind.COUNTS, (8, 8), 1, np.array([1, 5]), np.ones((2, 2), dtype=np.int64)
        ),
        codec.encode_status(MID, 0, 1, 1, {"state": "running"}),
    ]


@settings(max_examples=400, deadline=None)
@given(data=st.binary(max_size=600))
def test_random_bytes_only_ever_raise_decode_error(data):
    with contextlib.suppress(DecodeError):
        codec.decode(data, mission=MID, shape=(8, 8), n_vehicles=4)


@settings(max_examples=400, deadline=None)
@given(
    which=st.integers(0, 6),
    cut=st.integers(0, 400),
    flips=st.lists(st.tuples(st.integers(0, 400), st.integers(0, 255)), max_size=4),
)
def test_truncated_and_corrupted_messages_never_raise_anything_else(which, cut, flips):
    data = bytearray(_valid_messages()[which])
    for pos, val in flips:
        if pos < len(data):
            data[pos] = val
    data = bytes(data[: max(0, len(data) - cut % (len(data) + 1))])
    with contextlib.suppress(DecodeError):
        codec.decode(data, mission=MID, shape=(8, 8), n_vehicles=4)


@pytest.mark.parametrize(
    "data,reason,kw",
    [
        (codec.encode_pose(codec.mission_id("other"), 1, 1, 1, 0, 0, 0, False), "mission", {}),
        (b"USVM" + bytes([9]) + codec.encode_pose(MID, 1, 1, 1, 0, 0, 0, False)[5:], "version", {}),
        (b"XXXX" + codec.encode_pose(MID, 1, 1, 1, 0, 0, 0, False)[4:], "magic", {}),
        (codec.encode_map(MID, 1, 1, 1, MapKind.COUNTS, np.zeros((2, 9, 8))), "shape", {}),
        (codec.encode_map(MID, 1, 1, 1, MapKind.LOGODDS_F32, np.full((8, 8), np.nan)), "nonfinite", {}),
        (codec.encode_pose(MID, 7, 1, 1, 0, 0, 0, False), "vehicle", {}),
        (codec.encode_pose(MID, 1, 1, 1, 0, 0, 0, False)[:20], "short", {}),
    ],
)
def test_bad_messages_name_their_reason(data, reason, kw):
    with pytest.raises(DecodeError) as e:
        codec.decode(data, mission=MID, shape=(8, 8), n_vehicles=4)
    assert e.value.reason == reason


def test_header_layout_is_the_documented_one():
    raw = codec.encode_pose(MID, 3, 9, 11, 1, 2, 5, True)
    magic, ver, typ, flags, mid, veh, seq, step = struct.unpack_from("<4sBBHIIII", raw)
    assert (magic, ver, typ, flags, mid, veh, seq, step) == (b"USVM", 2, 1, 0, MID, 3, 9, 11)
    assert struct.unpack_from("<iiBB", raw, 24) == (1, 2, 5, 1)


def test_keys_come_from_one_place():
    assert keys.vehicle_key("m1", 3, "map/delta") == "usv/m1/3/map/delta"
    assert keys.alive("m1", 2) == "usv/m1/alive/2"
    assert keys.parse_vehicle("usv/m1/alive/2") == 2 and keys.parse_vehicle("usv/m1/4/pose") == 4
    assert keys.parse_vehicle("usv/m1/world/status") is None
    with pytest.raises(ValueError):
        keys.vehicle_key("bad/name", 1, "pose")


def test_encoding_from_many_threads_at_once_is_exact():
    # the agents encode on their main loop and on Zenoh's query threads at the same time
    import threading

    rng = np.random.default_rng(3)
    maps = [rng.integers(0, 40, size=(2, 64, 64)) for _ in range(6)]
    bad = []

    def work(i):
        for _ in range(150):
            blob = codec.encode_map(7, i, 1, 5, codec.MapKind.COUNTS, maps[i])
            if not np.array_equal(codec.decode(blob).body["values"], maps[i]):
                bad.append(i)

    ts = [threading.Thread(target=work, args=(i,)) for i in range(6)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert bad == []


def test_arrays_travel_little_endian():
    blob = codec.encode_map(1, 0, 1, 1, codec.MapKind.COUNTS, np.array([[[1, 2]], [[3, 258]]]))
    raw = zstandard.ZstdDecompressor().decompress(blob[codec.HEADER.size + 14 :])
    assert raw == bytes([1, 0, 2, 0, 3, 0, 2, 1])


def test_map_messages_carry_the_senders_epoch_and_role():
    counts = np.ones((2, 4, 5), dtype=np.int64)
    blob = codec.encode_map(MID, 1, 1, 7, MapKind.COUNTS, counts, epoch=2**32 - 1, role=codec.MapRole.EARLIER)
    assert struct.unpack_from("<BHHIBI", blob, codec.HEADER.size)[:5] == (0, 4, 5, 2**32 - 1, 1)
    m = codec.decode(blob, shape=(4, 5))
    assert m.body["epoch"] == 2**32 - 1 and m.body["role"] == codec.MapRole.EARLIER
    d = codec.encode_delta(MID, 1, 2, 8, MapKind.COUNTS, (4, 5), 7, np.array([3]), np.ones((2, 1)), epoch=9)
    assert codec.decode(d, shape=(4, 5)).body["epoch"] == 9
    bad = bytearray(blob)
    bad[codec.HEADER.size + 9] = 7  # no such role
    with pytest.raises(codec.DecodeError, match="payload"):
        codec.decode(bytes(bad))


def test_the_mission_ends_on_the_worlds_or_a_bridges_done_and_nothing_else():
    mid, m = codec.mission_id("end"), "end"
    done = codec.decode(codec.encode_status(mid, 1, 1, 9, {"state": "done", "reason": "field rule"}))
    running = codec.decode(codec.encode_status(mid, 1, 1, 9, {"state": "running"}))
    assert codec.mission_end(keys.world_status(m), done) == "field rule"
    assert codec.mission_end(keys.vehicle_key(m, 1, "bridge"), done) == "field rule"
    for key in (
        keys.vehicle_key(m, 1, "status"),
        keys.vehicle_key(m, 1, "cmd"),
        keys.vehicle_key(m, 1, "copy/2"),
    ):
        assert codec.mission_end(key, done) is None  # an agent's status says nothing of the mission
    assert codec.mission_end(keys.vehicle_key(m, 1, "bridge"), running) is None


def test_a_signed_message_decodes_as_the_message_and_other_flags_are_refused():
    blob = codec.encode_pose(7, 1, 1, 3, 4, 5, 2, False)
    signed = codec.with_signature(blob, lambda covered: bytes(64))
    assert codec.signature_of(blob) is None and codec.signature_of(signed)[1] == bytes(64)
    assert codec.decode(signed).body == codec.decode(blob).body
    with pytest.raises(codec.DecodeError, match="short"):
        codec.decode(signed[: codec.HEADER.size + 10])
    other = bytearray(blob)
    other[6] = 2  # a flag this version does not define
    with pytest.raises(codec.DecodeError, match="payload"):
        codec.decode(bytes(other))
