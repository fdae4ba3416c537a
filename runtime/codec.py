"""The wire format, version 2: every message the world, the agents, the bridge and outside tools
exchange (byte layout in docs/protocol.md). Little-endian throughout.

Every message starts with a 24-byte header ``<4sBBHIIII``: magic ``b"USVM"``, version, type,
flags (bit 0: signed, the message ends in a 64-byte signature, ``runtime.signing``; the
others 0), mission id (CRC-32 of the mission name), vehicle id, sequence number, step.
:func:`decode` checks all of it and raises :class:`DecodeError` (with a short ``reason`` used as
a counter name) and nothing else, whatever the bytes.
"""

from __future__ import annotations

import json
import struct
import threading
import zlib
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
import zstandard

from runtime import keys

MAGIC = b"USVM"
VERSION = 2
HEADER = struct.Struct("<4sBBHIIII")
MAX_CELLS = 4096 * 4096
SIGNED = 1  # header flag: the message ends in a signature of everything before it
SIGNATURE = 64  # ECDSA P-256, r and s as 32 bytes each, big-endian
ZSTD_LEVEL = 3
_MAX_RAW = 64 * 1024 * 1024
# python-zstandard's (de)compressor objects are not thread-safe, and the agents encode on their
# main loop and in Zenoh's query threads at once (a shared compressor crashed them with SIGSEGV):
# each thread keeps its own
_local = threading.local()

# the wire's array types, little-endian whatever the host's order
U16, I16, U32, F32 = np.dtype("<u2"), np.dtype("<i2"), np.dtype("<u4"), np.dtype("<f4")


def _compress(raw: bytes) -> bytes:
    zc = getattr(_local, "zc", None)
    if zc is None:
        # a plain zstd frame: content size in the header, no dictionary, no checksum
        zc = _local.zc = zstandard.ZstdCompressor(level=ZSTD_LEVEL, write_content_size=True)
    return zc.compress(raw)


class MsgType(IntEnum):
    POSE = 1
    SCAN = 2
    CMD = 3
    MAP_KEY = 4
    MAP_DELTA = 5
    STATUS = 6


class MapKind(IntEnum):
    COUNTS = 0
    """Own observation counts, uint16 (z=1, z=0) per cell: evidence fusion, lossless."""
    LOGODDS_Q = 1
    """Log-odds quantised to int16 in steps of 1/256: consensus fusion, compact."""
    LOGODDS_F32 = 2
    """Log-odds as float32: consensus fusion, lossless."""


class MapRole(IntEnum):
    """What a keyframe's counts are, within the sender's epoch (docs/protocol.md, "Epochs")."""

    STREAM = 0
    """The sender's map of this epoch: under evidence fusion, its own counts since it started."""
    EARLIER = 1
    """Evidence fusion: the sender's own counts from before this epoch, as it recovered them."""


class DecodeError(ValueError):
    """A message that must be dropped; ``reason`` names the counter it goes to."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


def new_epoch(now_ns: int) -> int:
    """A (re)started process's epoch: its start, in milliseconds, modulo 2**32."""
    return (now_ns // 1_000_000) & 0xFFFFFFFF


def next_epoch(epoch: int) -> int:
    return (epoch + 1) & 0xFFFFFFFF


def epoch_after(a: int, b: int) -> bool:
    """Epoch ``a`` is later than ``b`` (serial-number arithmetic, RFC 1982: right while one
    vehicle's restarts are less than 24.8 days apart)."""
    return 0 < (a - b) & 0xFFFFFFFF < 2**31


def mission_id(name: str) -> int:
    return zlib.crc32(name.encode())


@dataclass
class Message:
    """A decoded message: the header fields and the type's payload fields in ``body``."""

    type: MsgType
    mission: int
    vehicle: int
    seq: int
    step: int
    body: dict = field(default_factory=dict)


def _header(t: MsgType, mission: int, vehicle: int, seq: int, step: int) -> bytes:
    return HEADER.pack(MAGIC, VERSION, int(t), 0, mission, vehicle, seq & 0xFFFFFFFF, step)


def with_signature(data: bytes, sign) -> bytes:
    """``data`` with the signed flag set and ``sign(...)`` of the flagged bytes appended."""
    flags = struct.unpack_from("<H", data, 6)[0] | SIGNED
    covered = data[:6] + struct.pack("<H", flags) + data[8:]
    sig = sign(covered)
    if len(sig) != SIGNATURE:
        raise ValueError(f"a signature is {SIGNATURE} bytes, not {len(sig)}")
    return covered + sig


def signature_of(data: bytes) -> tuple[bytes, bytes] | None:
    """(signed bytes, signature) of a message with the signed flag, else None."""
    if len(data) < HEADER.size + SIGNATURE or not struct.unpack_from("<H", data, 6)[0] & SIGNED:
        return None
    return data[:-SIGNATURE], data[-SIGNATURE:]


def _bits(a: np.ndarray) -> bytes:
    return np.packbits(np.asarray(a, dtype=bool).ravel(), bitorder="little").tobytes()


GOAL = struct.Struct("<Bii")
"""The trailer of a POSE or CMD whose vehicle flies an option: its index, its goal cell x, y."""

Goal = tuple[int, int, int]  # (option, x, y): the option a vehicle flies and its goal cell


def _goal_of(p: bytes, at: int, shape: tuple[int, int] | None) -> Goal | None:
    """The goal trailer of payload ``p`` from offset ``at`` (None where the payload ends there)."""
    if len(p) == at:
        return None
    option, x, y = GOAL.unpack_from(p, at)
    if shape is not None and not (0 <= x < shape[1] and 0 <= y < shape[0]):
        raise DecodeError("shape", "goal outside the area")
    return option, x, y


def encode_pose(
    mission: int,
    vehicle: int,
    seq: int,
    step: int,
    x: int,
    y: int,
    heading: int,
    collided: bool,
    goal: Goal | None = None,
) -> bytes:
    """The vehicle's cell, heading and collision flag; ``goal``: the option it flies, as its
    last command said (the world or its bridge relays it)."""
    return (
        _header(MsgType.POSE, mission, vehicle, seq, step)
        + struct.pack("<iiBB", x, y, heading, int(collided))
        + (GOAL.pack(*goal) if goal else b"")
    )


def encode_scan(
    mission: int,
    vehicle: int,
    seq: int,
    step: int,
    x: int,
    y: int,
    r_s: int,
    r_o: int,
    z: np.ndarray,
    obstacles: np.ndarray,
) -> bytes:
    """z: bools over the disc offsets of radius r_s (runtime.observe.disc_offsets order);
    obstacles: bools over the (2 r_o - 1)^2 window, row-major."""
    head = struct.pack("<iiBBHH", x, y, r_s, r_o, len(z), len(obstacles))
    return _header(MsgType.SCAN, mission, vehicle, seq, step) + head + _bits(z) + _bits(obstacles)


def encode_cmd(
    mission: int,
    vehicle: int,
    seq: int,
    step: int,
    heading: int,
    complete: bool,
    declared: np.ndarray,
    goal: Goal | None = None,
) -> bytes:
    """The heading for step ``step``, the map-complete flag, the declared cells (flat y*W+x)
    and, for a vehicle that flies an option, the option and its goal."""
    d = np.asarray(declared, dtype=U32)
    return (
        _header(MsgType.CMD, mission, vehicle, seq, step)
        + struct.pack("<BBI", heading, int(complete), d.size)
        + d.tobytes()
        + (GOAL.pack(*goal) if goal else b"")
    )


def _map_values(kind: MapKind, values: np.ndarray) -> bytes:
    if kind == MapKind.COUNTS:
        return np.asarray(values).astype(U16).tobytes()
    if kind == MapKind.LOGODDS_Q:
        return np.clip(np.rint(np.asarray(values) * 256.0), -32767, 32767).astype(I16).tobytes()
    return np.asarray(values).astype(F32).tobytes()


def encode_map(
    mission: int,
    vehicle: int,
    seq: int,
    step: int,
    kind: MapKind,
    values: np.ndarray,
    epoch: int = 0,
    role: MapRole = MapRole.STREAM,
) -> bytes:
    """A keyframe: counts (2, H, W) or log-odds (H, W), of the sender's ``epoch``."""
    h, w = values.shape[-2:]
    raw = _map_values(kind, values)
    return (
        _header(MsgType.MAP_KEY, mission, vehicle, seq, step)
        + struct.pack("<BHHIBI", kind, h, w, epoch, role, len(raw))
        + _compress(raw)
    )


def encode_delta(
    mission: int,
    vehicle: int,
    seq: int,
    step: int,
    kind: MapKind,
    shape: tuple[int, int],
    base: int,
    cells: np.ndarray,
    values: np.ndarray,
    epoch: int = 0,
) -> bytes:
    """A delta on top of the map as of step ``base`` of the same ``epoch``: new values at flat
    cells (sorted, unique). values: (2, n) counts or (n,) log-odds."""
    cells = np.asarray(cells, dtype=np.int64)
    gaps = np.diff(cells, prepend=0).astype(U32)  # delta-coded indices compress well
    raw = gaps.tobytes() + _map_values(kind, values)
    head = struct.pack("<BHHIIII", kind, shape[0], shape[1], epoch, base, cells.size, len(raw))
    return _header(MsgType.MAP_DELTA, mission, vehicle, seq, step) + head + _compress(raw)


def encode_status(mission: int, vehicle: int, seq: int, step: int, status: dict) -> bytes:
    return _header(MsgType.STATUS, mission, vehicle, seq, step) + json.dumps(status, allow_nan=False).encode()


def _decompress(blob: bytes, size: int) -> bytes:
    if size > _MAX_RAW:
        raise DecodeError("payload", "declared size too large")
    try:
        zd = getattr(_local, "zd", None)
        if zd is None:
            zd = _local.zd = zstandard.ZstdDecompressor()
        raw = zd.decompress(blob, max_output_size=size)
    except zstandard.ZstdError as exc:
        raise DecodeError("payload", f"zstd: {exc}") from None
    if len(raw) != size:
        raise DecodeError("payload", "size mismatch")
    return raw


def _values(kind: int, raw: bytes, n: int) -> np.ndarray:
    if kind == MapKind.COUNTS:
        if len(raw) != 4 * n:
            raise DecodeError("shape", "counts length")
        return np.frombuffer(raw, dtype=U16).reshape(2, n).astype(np.int64)
    if kind == MapKind.LOGODDS_Q:
        if len(raw) != 2 * n:
            raise DecodeError("shape", "log-odds length")
        return np.frombuffer(raw, dtype=I16).astype(np.float32) / 256.0
    if kind == MapKind.LOGODDS_F32:
        if len(raw) != 4 * n:
            raise DecodeError("shape", "log-odds length")
        v = np.frombuffer(raw, dtype=F32).astype(np.float32)
        if not np.isfinite(v).all():
            raise DecodeError("nonfinite")
        return v
    raise DecodeError("payload", f"map kind {kind}")


def decode(
    data: bytes,
    mission: int | None = None,
    shape: tuple[int, int] | None = None,
    n_vehicles: int | None = None,
) -> Message:
    """Parse and check one message; with ``mission``, ``shape`` (H, W) and ``n_vehicles`` given,
    messages of another mission, another map shape or an unknown vehicle are refused too."""
    try:
        return _decode(bytes(data), mission, shape, n_vehicles)
    except DecodeError:
        raise
    except (struct.error, ValueError, OverflowError, UnicodeDecodeError, IndexError, TypeError) as exc:
        raise DecodeError("payload", exc.__class__.__name__) from None


def decode_from(
    key: str,
    data: bytes,
    mission: int | None = None,
    shape: tuple[int, int] | None = None,
    n_vehicles: int | None = None,
) -> Message:
    """``decode`` of a message received on key expression ``key``, whose vehicle part the router
    authorised (secure mode: only vehicle v's certificate may write under ``usv/<m>/<v>/``):
    the header's vehicle must be the key's (under ``copy/<u>``, the ``<u>``), else DecodeError
    ``vehicle``. The world's status key carries no vehicle and is taken as it is."""
    msg = decode(data, mission, shape, n_vehicles)
    if str(key).split("/")[2:] == ["world", "status"]:
        return msg
    if keys.about_vehicle(key) != msg.vehicle:
        raise DecodeError("vehicle", f"header vehicle {msg.vehicle} on {key}")
    return msg


def mission_end(key: str, msg: Message) -> str | None:
    """The reason given, if ``msg`` (received on ``key``, ``decode_from``) ends the mission: a
    STATUS with ``state: done`` from the world (``world/status``) or from a MAVLink bridge on its
    own key (``usv/<m>/<v>/bridge``: each bridge may end the mission of its swarm)."""
    if msg.type != MsgType.STATUS or msg.body.get("state") != "done":
        return None
    parts = str(key).split("/")
    if parts[2:] == ["world", "status"] or (len(parts) == 4 and parts[3] == "bridge"):
        return str(msg.body.get("reason", "done"))
    return None


def _decode(
    data: bytes, mission: int | None, shape: tuple[int, int] | None, n_vehicles: int | None
) -> Message:
    if len(data) < HEADER.size:
        raise DecodeError("short")
    magic, version, t, flags, mis, veh, seq, step = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise DecodeError("magic")
    if version != VERSION:
        raise DecodeError("version", str(version))
    try:
        mtype = MsgType(t)
    except ValueError:
        raise DecodeError("type", str(t)) from None
    if mission is not None and mis != mission:
        raise DecodeError("mission")
    if n_vehicles is not None and mtype != MsgType.STATUS and veh >= n_vehicles:
        raise DecodeError("vehicle", str(veh))
    if flags & ~SIGNED:
        raise DecodeError("payload", f"flags {flags:#x}")
    if flags & SIGNED and len(data) < HEADER.size + SIGNATURE:
        raise DecodeError("short", "signed message without its signature")
    p = data[HEADER.size : len(data) - SIGNATURE if flags & SIGNED else None]
    msg = Message(mtype, mis, veh, seq, step)
    if mtype == MsgType.POSE:
        if len(p) not in (10, 10 + GOAL.size):
            raise DecodeError("payload", "pose length")
        x, y, h, flags = struct.unpack_from("<iiBB", p)
        if h >= 8:
            raise DecodeError("payload", "heading")
        msg.body = {"x": x, "y": y, "heading": h, "collided": bool(flags & 1), "goal": _goal_of(p, 10, shape)}
    elif mtype == MsgType.SCAN:
        x, y, r_s, r_o, nz, no = struct.unpack_from("<iiBBHH", p)
        bz, bo = (nz + 7) // 8, (no + 7) // 8
        if len(p) != 14 + bz + bo:
            raise DecodeError("payload", "scan length")
        z = np.unpackbits(np.frombuffer(p[14 : 14 + bz], dtype=np.uint8), bitorder="little")[:nz].astype(bool)
        o = np.unpackbits(np.frombuffer(p[14 + bz :], dtype=np.uint8), bitorder="little")[:no].astype(bool)
        msg.body = {"x": x, "y": y, "r_s": r_s, "r_o": r_o, "z": z, "obstacles": o}
    elif mtype == MsgType.CMD:
        h, complete, n = struct.unpack_from("<BBI", p)
        if h >= 8 or len(p) not in (6 + 4 * n, 6 + 4 * n + GOAL.size):
            raise DecodeError("payload", "cmd")
        declared = np.frombuffer(p[6 : 6 + 4 * n], dtype=U32).astype(np.int64)
        if shape is not None and (declared >= shape[0] * shape[1]).any():
            raise DecodeError("shape", "declared cell outside the area")
        msg.body = {
            "heading": h,
            "complete": bool(complete),
            "declared": declared,
            "goal": _goal_of(p, 6 + 4 * n, shape),
        }
    elif mtype in (MsgType.MAP_KEY, MsgType.MAP_DELTA):
        msg.body = _decode_map(mtype, p, shape)
    else:
        status = json.loads(p.decode())
        if not isinstance(status, dict):
            raise DecodeError("payload", "status is not an object")
        msg.body = status
    return msg


def _decode_map(mtype: MsgType, p: bytes, shape: tuple[int, int] | None) -> dict:
    role = MapRole.STREAM
    if mtype == MsgType.MAP_KEY:
        kind, h, w, epoch, r, size = struct.unpack_from("<BHHIBI", p)
        blob, base, n = p[14:], None, h * w
        try:
            role = MapRole(r)
        except ValueError:
            raise DecodeError("payload", f"map role {r}") from None
    else:
        kind, h, w, epoch, base, n, size = struct.unpack_from("<BHHIIII", p)
        blob = p[21:]
    if shape is not None and (h, w) != tuple(shape):
        raise DecodeError("shape", f"{h}x{w}")
    if h * w == 0 or h * w > MAX_CELLS or n > h * w:
        raise DecodeError("shape", "cells")
    raw = _decompress(blob, size)
    if mtype == MsgType.MAP_KEY:
        v = _values(kind, raw, n)
        return {
            "kind": MapKind(kind),
            "shape": (h, w),
            "epoch": epoch,
            "role": role,
            "values": v.reshape((2, h, w) if kind == MapKind.COUNTS else (h, w)),
        }
    if len(raw) < 4 * n:
        raise DecodeError("payload", "delta length")
    cells = np.cumsum(np.frombuffer(raw[: 4 * n], dtype=U32).astype(np.int64))
    if n and (cells[-1] >= h * w or (np.diff(cells) <= 0).any()):
        raise DecodeError("payload", "delta cells")
    return {
        "kind": MapKind(kind),
        "shape": (h, w),
        "epoch": epoch,
        "base": base,
        "cells": cells,
        "values": _values(kind, raw[4 * n :], n),
    }
