"""A third-party sensor process, written from docs/protocol.md ("Sensors", "Header", "SCAN")
alone: it imports nothing of usv-swarm, only the standard library and eclipse-zenoh.

    python contract_sonar.py ROUTER MISSION VEHICLE R_S R_O CONTACTS

It hears its boat's poses on ``usv/<m>/<v>/pose``, and for every new step k >= 1 publishes
the scan of step k at the pose's cell on ``usv/<m>/<v>/scan``: a detection (z = 1) on each
cell of ``CONTACTS`` (``x,y;x,y;...``, where this "real" sonar's targets lie) within its disc of
radius R_S, no detection elsewhere, no obstacle. It repeats the scan of step k once a second
until the boat's command for step k + 1 is heard on ``usv/<m>/<v>/cmd``, and exits on the
first bridge status that says the mission is done. It prints one line per scan it sends."""

import json
import queue
import struct
import sys
import time
import zlib

import zenoh

HEADER = struct.Struct("<4sBBHIIII")
POSE, SCAN, CMD, STATUS = 1, 2, 3, 6


def header(mission_id: int, vehicle: int, seq: int, step: int) -> bytes:
    return HEADER.pack(b"USVM", 2, SCAN, 0, mission_id, vehicle, seq, step)


def bits(values: list[bool]) -> bytes:
    out = bytearray((len(values) + 7) // 8)
    for i, v in enumerate(values):
        if v:
            out[i // 8] |= 1 << (i % 8)
    return bytes(out)


def disc(r_s: int) -> list[tuple[int, int]]:
    """(dy, dx) with dx^2 + dy^2 <= r_s^2, dy from -r_s to r_s, then dx ascending."""
    return [
        (dy, dx)
        for dy in range(-r_s, r_s + 1)
        for dx in range(-r_s, r_s + 1)
        if dx * dx + dy * dy <= r_s * r_s
    ]


def main() -> int:
    router, mission, vehicle, r_s, r_o, contacts = sys.argv[1:7]
    vehicle, r_s, r_o = int(vehicle), int(r_s), int(r_o)
    targets = {tuple(int(c) for c in xy.split(",")) for xy in contacts.split(";") if xy}
    mission_id = zlib.crc32(mission.encode())
    offsets = disc(r_s)
    n_obst = (2 * r_o - 1) ** 2
    inbox: queue.Queue = queue.Queue()
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("client"))
    conf.insert_json5("connect/endpoints", json.dumps([router]))
    seq, scanned, answered, last, sent_at = 0, 0, 0, b"", 0.0
    with zenoh.open(conf) as s:
        base = f"usv/{mission}"
        pub = s.declare_publisher(f"{base}/{vehicle}/scan")
        subs = [
            s.declare_subscriber(key, lambda smp: inbox.put((str(smp.key_expr), smp.payload.to_bytes())))
            for key in (f"{base}/{vehicle}/pose", f"{base}/{vehicle}/cmd", f"{base}/*/bridge")
        ]
        while True:
            try:
                key, data = inbox.get(timeout=0.05)
            except queue.Empty:
                key, data = "", b""
            if len(data) >= HEADER.size:
                magic, _version, mtype, _flags, mid, v, _seq, step = HEADER.unpack_from(data)
                body = data[HEADER.size :]
                if magic != b"USVM" or mid != mission_id:
                    continue
                if mtype == STATUS and key.endswith("/bridge") and json.loads(body).get("state") == "done":
                    break
                if mtype == POSE and v == vehicle and step > scanned and step >= 1:
                    x, y, _heading, _flags = struct.unpack_from("<iiBB", body)
                    z = [(x + dx, y + dy) in targets for dy, dx in offsets]
                    seq += 1
                    last = (
                        header(mission_id, vehicle, seq, step)
                        + struct.pack("<iiBBHH", x, y, r_s, r_o, len(z), n_obst)
                        + bits(z)
                        + bits([False] * n_obst)
                    )
                    pub.put(last)
                    scanned, sent_at = step, time.monotonic()
                    print(f"scan {step} at {x},{y}: {sum(z)} detections", flush=True)
                elif mtype == CMD and v == vehicle:
                    answered = max(answered, step - 1)
            if last and answered < scanned and time.monotonic() - sent_at > 1.0:
                pub.put(last)
                sent_at = time.monotonic()
        del subs
    return 0


if __name__ == "__main__":
    sys.exit(main())
