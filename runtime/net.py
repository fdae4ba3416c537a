"""Opening Zenoh sessions from a NetConfig: the only place Zenoh is configured."""

from __future__ import annotations

import json
import re
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import zenoh

from runtime.swarm_config import NetConfig


def zenoh_config(
    net: NetConfig,
    mode: str | None = None,
    listen: list[str] | None = None,
    name: str = "",
    acl: dict | None = None,
) -> zenoh.Config:
    """Zenoh settings of one process; ``name`` is its identity for the secure mode's
    certificates (``usv-<i>``, ``world``, ``router``), ``acl`` a secure router's access control."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode or net.mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(net.multicast_scouting))
    conf.insert_json5("transport/shared_memory/enabled", json.dumps(net.shared_memory))
    conf.insert_json5("transport/link/tx/lease", json.dumps(net.lease_ms))
    if net.tls_ca:
        # mutual TLS: verify the other side against our CA and show our own certificate
        cert = (net.tls_cert or "").format(name=name)
        key = (net.tls_key or "").format(name=name)
        conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(net.tls_ca))
        for side in ("listen", "connect"):
            conf.insert_json5(f"transport/link/tls/{side}_certificate", json.dumps(cert))
            conf.insert_json5(f"transport/link/tls/{side}_private_key", json.dumps(key))
        conf.insert_json5("transport/link/tls/enable_mtls", "true")
    if acl is not None:
        conf.insert_json5("access_control", json.dumps(acl))
    if net.connect:
        conf.insert_json5("connect/endpoints", json.dumps(net.connect))
    endpoints = net.listen if listen is None else listen
    if endpoints:
        conf.insert_json5("listen/endpoints", json.dumps(endpoints))
    return conf


@contextmanager
def session(
    net: NetConfig,
    mode: str | None = None,
    listen: list[str] | None = None,
    name: str = "",
    acl: dict | None = None,
) -> Iterator[zenoh.Session]:
    """A Zenoh session, closed on exit; a session that cannot open (a client with no router, a
    port in use, a bad endpoint) is a RuntimeError of one line (:func:`open_error`)."""
    try:
        s = zenoh.open(zenoh_config(net, mode, listen, name, acl))
    except zenoh.ZError as exc:
        raise RuntimeError(open_error(exc, net, mode, listen)) from None
    try:
        yield s
    finally:
        s.close()


QUERY_TRIES = 3
"""How often a query is asked (1 s each) before its silence is taken for the answer."""


def query(
    s: zenoh.Session,
    selector: str,
    enough: Callable[[list[zenoh.Reply]], bool] = bool,
    tries: int = QUERY_TRIES,
) -> list[zenoh.Reply]:
    """The good replies to a query, asked again (1 s each, ``tries`` at most) until the replies
    gathered so far are ``enough`` (by default: any). Right after a session opens, Zenoh may not
    know the others' queryables yet, and a first query then reaches nobody, or only some: a
    restarted agent came back without its own evidence, a ground station without two of three
    vehicles' maps."""
    replies: list[zenoh.Reply] = []
    for _ in range(tries):
        # every reply: a queryable answers with several messages on one key (a map/latest
        # keyframe and its EARLIER one, a copy's keyframe and deltas), which Zenoh's default
        # (latest per key) consolidation would cut to one
        got = s.get(selector, timeout=1.0, consolidation=zenoh.ConsolidationMode.NONE)
        replies += [r for r in got if r.ok is not None]
        if enough(replies):
            break
    return replies


def open_error(exc: Exception, net: NetConfig, mode: str | None, listen: list[str] | None) -> str:
    """Zenoh's error as one line: what this process tried (mode, endpoints), Zenoh's reason
    without the Rust source locations."""
    reason = re.sub(r"\s*at /\S+\.rs:\d+\.?\]?", "", " ".join(str(exc).split())).strip(" .[]")
    tried = [f"connect {', '.join(net.connect)}"] if net.connect else []
    endpoints = net.listen if listen is None else listen
    tried += [f"listen {', '.join(endpoints)}"] if endpoints else []
    return f"zenoh {mode or net.mode} session could not open ({'; '.join(tried) or 'no endpoints'}): {reason}"


@dataclass
class Counters:
    """Messages a process received and, by reason, dropped: a bad message is counted, never fatal.

    Zenoh's callback threads count too (a query that cannot be answered), so updates hold a lock.
    """

    received: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)

    def drop(self, reason: str) -> None:
        with self._lock:
            self.dropped[reason] = self.dropped.get(reason, 0) + 1

    def snapshot(self) -> dict[str, int]:
        """A copy of the drop counters, safe to serialise while other threads count."""
        with self._lock:
            return dict(self.dropped)
