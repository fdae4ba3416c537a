"""Opening Zenoh sessions from a NetConfig: the only place Zenoh is configured."""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager

import zenoh

from runtime.swarm_config import NetConfig


def zenoh_config(net: NetConfig, mode: str | None = None, listen: list[str] | None = None) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode or net.mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(net.multicast_scouting))
    conf.insert_json5("transport/shared_memory/enabled", json.dumps(net.shared_memory))
    conf.insert_json5("transport/link/tx/lease", json.dumps(net.lease_ms))
    if net.connect:
        conf.insert_json5("connect/endpoints", json.dumps(net.connect))
    endpoints = net.listen if listen is None else listen
    if endpoints:
        conf.insert_json5("listen/endpoints", json.dumps(endpoints))
    return conf


@contextmanager
def session(
    net: NetConfig, mode: str | None = None, listen: list[str] | None = None
) -> Iterator[zenoh.Session]:
    """A Zenoh session, closed on exit."""
    s = zenoh.open(zenoh_config(net, mode, listen))
    try:
        yield s
    finally:
        s.close()
