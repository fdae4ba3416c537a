"""An outside program written from docs/protocol.md alone joins a running swarm and decodes
everything. Its decoder below uses struct, zlib, zstandard and numpy, never runtime.codec: a
layout the page gets wrong fails here."""

import json
import re
import struct
import subprocess
import sys
import time
import zlib

import numpy as np
import zenoh
import zstandard

# ----------------------------------------------------------------- the decoder, from the page
HEADER = struct.Struct("<4sBBHIIII")
POSE, SCAN, CMD, MAP_KEY, MAP_DELTA, STATUS = range(1, 7)
COUNTS, LOGODDS_Q, LOGODDS_F32 = range(3)
R_S, R_O = 7, 3


def unzstd(blob, size):
    raw = zstandard.ZstdDecompressor().decompress(blob, max_output_size=size)
    assert len(raw) == size
    return raw


def bits(data, n):
    return np.unpackbits(np.frombuffer(data, dtype=np.uint8), bitorder="little")[:n].astype(bool)


def map_values(kind, raw, n):
    if kind == COUNTS:
        return np.frombuffer(raw, dtype="<u2").reshape(2, n).astype(np.int64)
    if kind == LOGODDS_Q:
        return np.frombuffer(raw, dtype="<i2") / 256.0
    assert kind == LOGODDS_F32
    return np.frombuffer(raw, dtype="<f4").astype(np.float32)


def decode(data):
    magic, version, mtype, flags, mission, vehicle, seq, step = HEADER.unpack_from(data)
    assert (magic, version, flags) == (b"USVM", 2, 0)
    m = {"type": mtype, "mission": mission, "vehicle": vehicle, "seq": seq, "step": step}
    p = data[HEADER.size :]
    if mtype == POSE:
        m["x"], m["y"], m["heading"], f = struct.unpack("<iiBB", p)
        m["collided"] = bool(f & 1)
    elif mtype == SCAN:
        m["x"], m["y"], r_s, r_o, nz, no = struct.unpack_from("<iiBBHH", p)
        assert (r_s, r_o) == (R_S, R_O) and len(p) == 14 + (nz + 7) // 8 + (no + 7) // 8
        m["z"] = bits(p[14 : 14 + (nz + 7) // 8], nz)
        m["obstacles"] = bits(p[14 + (nz + 7) // 8 :], no)
    elif mtype == CMD:
        m["heading"], m["complete"], n = struct.unpack_from("<BBI", p)
        assert len(p) == 6 + 4 * n
        m["declared"] = np.frombuffer(p[6:], dtype="<u4").astype(np.int64)
    elif mtype == MAP_KEY:
        m["kind"], h, w, m["epoch"], m["role"], size = struct.unpack_from("<BHHIBI", p)
        raw = unzstd(p[14:], size)
        v = map_values(m["kind"], raw, h * w)
        m["shape"], m["values"] = (h, w), v.reshape((2, h, w) if m["kind"] == COUNTS else (h, w))
    elif mtype == MAP_DELTA:
        m["kind"], h, w, m["epoch"], m["base"], n, size = struct.unpack_from("<BHHIIII", p)
        raw = unzstd(p[21:], size)
        m["shape"] = (h, w)
        m["cells"] = np.cumsum(np.frombuffer(raw[: 4 * n], dtype="<u4").astype(np.int64))
        m["values"] = map_values(m["kind"], raw[4 * n :], n)
    else:
        assert mtype == STATUS
        m["body"] = json.loads(p.decode("utf-8"))
    return m


def disc():
    """(dy, dx) of the sensing disc in the page's order: dy ascending, then dx ascending."""
    return [
        (dy, dx)
        for dy in range(-R_S, R_S + 1)
        for dx in range(-R_S, R_S + 1)
        if dx * dx + dy * dy <= R_S * R_S
    ]


# ------------------------------------------------------------------------------------ the test
def test_an_outside_program_joins_a_running_swarm_and_decodes_everything(tmp_path):
    args = [sys.executable, "-m", "usv_swarm", "swarm", "--seed", "12", "--out", str(tmp_path)]
    launcher = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    got, replies = [], {}
    try:
        line = launcher.stdout.readline()
        m = re.match(r"swarm: mission (\S+), (\d+) vehicles; Zenoh clients connect to (\S+)$", line)
        assert m, line
        mission, n, endpoint = m.group(1), int(m.group(2)), m.group(3)
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        with zenoh.open(conf) as s:
            sub = s.declare_subscriber(
                f"usv/{mission}/**", lambda smp: got.append((str(smp.key_expr), smp.payload.to_bytes()))
            )
            deadline = time.monotonic() + 90
            # query in mid-mission: from the world's status of step 5 on
            while time.monotonic() < deadline and not any(
                k.endswith("world/status") and decode(d)["step"] >= 5 for k, d in got[-50:]
            ):
                time.sleep(0.05)
            for sel in [f"usv/{mission}/*/map/latest"] + [f"usv/{mission}/*/copy/{u}" for u in range(n)]:
                replies[sel] = [
                    (str(r.ok.key_expr), r.ok.payload.to_bytes()) for r in s.get(sel, timeout=5.0) if r.ok
                ]
            launcher.wait(timeout=120)
            time.sleep(0.3)
            del sub
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    log = json.loads((tmp_path / "episode.json").read_text())
    width, height = log["width"], log["height"]
    mid = zlib.crc32(mission.encode())

    msgs = []
    for key, data in got:
        msg = decode(data)
        assert msg["mission"] == mid
        parts = key.split("/")
        if parts[2].isdigit():
            assert int(parts[2]) == msg["vehicle"], key
        msgs.append((key, msg))
    assert {msg["type"] for _, msg in msgs} == {POSE, SCAN, CMD, MAP_KEY, MAP_DELTA, STATUS}

    # the world status: running at every step, then the outcome, as the page lists it
    world = [msg["body"] for k, msg in msgs if k.endswith("world/status")]
    done = [b for b in world if b["state"] == "done"]
    assert done and done[-1]["steps"] == done[-1]["step"] == log["outcome"]["steps"]
    assert {b["state"] for b in world} == {"running", "done"} and done[-1]["found"] == log["outcome"]["found"]
    for b in (b for b in world if b["state"] == "running"):
        assert set(b) == {"state", "step", "completion"}
        assert set(b["completion"]) == {
            "max_false",
            "max_missed",
            "p_false",
            "p_missed",
            "open",
            "complete",
            "declared",
        }
        assert 0.0 <= b["completion"]["p_missed"] <= 1.0 and b["completion"]["open"] >= 0
    agent_status = [msg["body"] for k, msg in msgs if re.fullmatch(r"usv/[^/]+/\d+/status", k)]
    assert agent_status
    for b in agent_status:
        assert {
            "vehicle",
            "step",
            "received",
            "dropped",
            "policy",
            "peers",
            "fused",
            "missed_scans",
            "clock_jumps",
        } <= set(b)

    # poses: the world's own trajectories, for every step heard
    traj = np.array(log["trajectories"])
    for _, msg in (x for x in msgs if x[1]["type"] == POSE):
        assert (msg["x"], msg["y"]) == tuple(traj[msg["step"], msg["vehicle"]])

    # every vehicle's own counts, rebuilt twice: from its scans (disc order, bit order, area
    # clipping) and from its keyframes and deltas (gaps, planes, base): they agree at every map
    dyx = disc()
    compared = 0
    for v in range(n):
        scans = {msg["step"]: msg for _, msg in msgs if msg["type"] == SCAN and msg["vehicle"] == v}
        maps = [
            msg
            for k, msg in msgs
            if msg["vehicle"] == v and msg["type"] in (MAP_KEY, MAP_DELTA) and "/copy/" not in k
        ]
        assert maps and maps[0]["type"] == MAP_KEY, "the first map message is a keyframe"
        held, held_step, from_scans, applied = None, -1, np.zeros((2, height, width), dtype=np.int64), 0
        for msg in maps:
            assert msg["kind"] == COUNTS and msg["shape"] == (height, width)  # evidence swarm
            if msg["type"] == MAP_KEY:
                held = msg["values"].copy()
            else:
                assert msg["base"] == held_step
                ys, xs = np.divmod(msg["cells"], width)
                held[:, ys, xs] = msg["values"]
            held_step = msg["step"]
            while applied < held_step and applied + 1 in scans:
                applied += 1
                sc = scans[applied]
                for (dy, dx), z in zip(dyx, sc["z"], strict=True):
                    x, y = sc["x"] + dx, sc["y"] + dy
                    if 0 <= x < width and 0 <= y < height:
                        from_scans[0 if z else 1, y, x] += 1
            if applied == held_step:
                assert np.array_equal(held, from_scans), (v, held_step)
                compared += 1
        assert (held.sum(0) <= held_step).all()
    assert compared >= 2 * n

    # the queryables: every agent answers map/latest with its own counts, copy/<u> with u's
    latest = replies[f"usv/{mission}/*/map/latest"]
    assert sorted(decode(d)["vehicle"] for _, d in latest) == list(range(n))
    for _, data in latest:  # no agent restarted: each one's stream of its only epoch
        assert decode(data)["kind"] == COUNTS and decode(data)["role"] == 0
    epochs = {msg["vehicle"]: msg["epoch"] for _, msg in msgs if msg["type"] in (MAP_KEY, MAP_DELTA)}
    for u in range(n):  # u's own messages, relayed as they came: a keyframe, then deltas
        relayed = [
            decode(data) for key, data in replies[f"usv/{mission}/*/copy/{u}"] if key.endswith(f"/copy/{u}")
        ]
        assert len(relayed) == len(replies[f"usv/{mission}/*/copy/{u}"])
        for msg in relayed:
            assert msg["vehicle"] == u and msg["kind"] == COUNTS and msg["epoch"] == epochs[u]
            assert msg["type"] == MAP_DELTA or msg["role"] == 0

    # the commands of the last step declare every target when the mission found them
    last = max(msg["step"] for _, msg in msgs if msg["type"] == CMD)
    declared = set()
    for _, msg in msgs:
        if msg["type"] == CMD and msg["step"] == last:
            declared |= set(msg["declared"].tolist())
    targets = {y * width + x for x, y in log["targets"]}
    assert log["outcome"]["found"] and targets <= declared
