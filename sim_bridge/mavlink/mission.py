"""The MAVLink mission protocol (upload), as ArduPilot speaks it.

MISSION_COUNT, then the autopilot asks for each item by sequence -- ArduPilot with MISSION_REQUEST
(id 40), newer stacks with MISSION_REQUEST_INT; both are answered with MISSION_ITEM_INT. Item 0
is home; the waypoints are 1..N. A request may come twice (answered twice); when nothing comes
for ``item_timeout`` the count is sent again, ``retries`` times at most. MISSION_ACK ends it.
"""

from __future__ import annotations

from sim_bridge.mavlink.link import Link, mav


def _item(link: Link, seq: int, lat: float, lon: float) -> None:
    link.conn.mav.mission_item_int_send(
        link.target_system, link.target_component, seq, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mav.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, round(lat * 1e7), round(lon * 1e7), 0.0,
        mav.MAV_MISSION_TYPE_MISSION,
    )  # fmt: skip


def upload(link: Link, home: tuple[float, float], points: list[tuple[float, float]], item_timeout: float = 1.0,
           retries: int = 5) -> bool:  # fmt: skip
    """Upload ``points`` (lat, lon) after ``home``; True when the autopilot accepts the mission."""
    items = [home, *points]
    link.conn.mav.mission_count_send(
        link.target_system, link.target_component, len(items), mav.MAV_MISSION_TYPE_MISSION
    )
    misses = 0
    while True:
        msgs = link.poll(item_timeout)
        answered = False
        for m in msgs:
            t = m.get_type()
            if t in ("MISSION_REQUEST", "MISSION_REQUEST_INT") and 0 <= m.seq < len(items):
                _item(link, m.seq, *items[m.seq])
                answered = True
            elif t == "MISSION_ACK":
                return m.type == mav.MAV_MISSION_ACCEPTED
        if not answered:
            misses += 1
            if misses > retries:
                return False
            link.conn.mav.mission_count_send(
                link.target_system, link.target_component, len(items), mav.MAV_MISSION_TYPE_MISSION
            )
        else:
            misses = 0
