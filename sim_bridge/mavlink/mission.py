"""The MAVLink mission protocol (upload and download), as ArduPilot speaks it, for the mission
and for the fence (``mission_type``).

Upload: MISSION_COUNT, then the autopilot asks for each item by sequence -- ArduPilot with
MISSION_REQUEST (id 40), newer stacks with MISSION_REQUEST_INT; both are answered with
MISSION_ITEM_INT. A request may come twice (answered twice); when nothing comes for
``item_timeout`` the count is sent again, ``retries`` times at most. MISSION_ACK ends it. In a
mission item 0 is home and the waypoints are 1..N. Download: MISSION_REQUEST_LIST, MISSION_COUNT,
then MISSION_REQUEST_INT for each item (asked again when it does not come), then our
MISSION_ACK. The bridge's heartbeat goes on throughout: the autopilot's failsafe watches it.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from sim_bridge.mavlink.link import Link, mav


def _item(link: Link, seq: int, lat: float, lon: float) -> None:
    link.conn.mav.mission_item_int_send(
        link.target_system,
        link.target_component,
        seq,
        mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mav.MAV_CMD_NAV_WAYPOINT,
        0,
        1,
        0,
        0,
        0,
        0,
        round(lat * 1e7),
        round(lon * 1e7),
        0.0,
        mav.MAV_MISSION_TYPE_MISSION,
    )


def send_items(
    link: Link,
    count: int,
    send: Callable[[int], None],
    mission_type: int,
    item_timeout: float = 1.0,
    retries: int = 5,
) -> bool:
    """Upload ``count`` items, item ``s`` sent by ``send(s)``; True when the autopilot accepts."""
    link.conn.mav.mission_count_send(link.target_system, link.target_component, count, mission_type)
    misses, heard = 0, time.monotonic()
    while True:
        link.heartbeat(time.monotonic())
        for m in link.poll(0.05):  # the autopilot's other messages do not count as an answer
            if getattr(m, "mission_type", mission_type) != mission_type:
                continue
            t = m.get_type()
            if t in ("MISSION_REQUEST", "MISSION_REQUEST_INT") and 0 <= m.seq < count:
                send(m.seq)
                misses, heard = 0, time.monotonic()
            elif t == "MISSION_ACK":
                return m.type == mav.MAV_MISSION_ACCEPTED
        if time.monotonic() - heard > item_timeout:
            misses += 1
            if misses > retries:
                return False
            link.conn.mav.mission_count_send(link.target_system, link.target_component, count, mission_type)
            heard = time.monotonic()


def upload(
    link: Link,
    home: tuple[float, float],
    points: list[tuple[float, float]],
    item_timeout: float = 1.0,
    retries: int = 5,
) -> bool:
    """Upload ``points`` (lat, lon) after ``home``; True when the autopilot accepts the mission."""
    items = [home, *points]
    return send_items(
        link,
        len(items),
        lambda s: _item(link, s, *items[s]),
        mav.MAV_MISSION_TYPE_MISSION,
        item_timeout,
        retries,
    )


def download(link: Link, mission_type: int, item_timeout: float = 1.0, retries: int = 5) -> list | None:
    """Every item the autopilot holds of ``mission_type`` (MISSION_ITEM_INT messages, in order);
    None when it does not answer."""
    tgt, comp = link.target_system, link.target_component

    def ask(what: Callable[[], None], want: str, seq: int | None = None):
        for _ in range(retries + 1):
            what()
            deadline = time.monotonic() + item_timeout
            while time.monotonic() < deadline:
                link.heartbeat(time.monotonic())
                for m in link.poll(0.05):
                    same = getattr(m, "mission_type", mission_type) == mission_type
                    if m.get_type() == want and same and (seq is None or m.seq == seq):
                        return m
        return None

    head = ask(lambda: link.conn.mav.mission_request_list_send(tgt, comp, mission_type), "MISSION_COUNT")
    if head is None:
        return None
    items = []
    for s in range(head.count):
        it = ask(
            lambda s=s: link.conn.mav.mission_request_int_send(tgt, comp, s, mission_type),
            "MISSION_ITEM_INT",
            s,
        )
        if it is None:
            return None
        items.append(it)
    link.conn.mav.mission_ack_send(tgt, comp, mav.MAV_MISSION_ACCEPTED, mission_type)
    return items
