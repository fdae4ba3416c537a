"""The autopilot's own fence and failsafe: what keeps a boat in its area and stops it when the
bridge or its host misbehaves, whatever the companion computer does.

Before arming (``arm_safely``) the bridge

1. uploads the mission area, widened by ``fence_buffer_m`` on every side (room for a turn at
   the edge cells), as one inclusion polygon (MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, mission
   type FENCE). Charted obstacles are not uploaded as exclusion zones: the grid lets a diagonal
   step pass an obstacle cell's corner, which an exclusion polygon on the cells would count as a
   breach; the bridge's own geofence keeps the boat out of obstacle cells;
2. sets FENCE_TYPE 4 (polygons only: Rover's default adds a 300 m circle about home, which a
   larger area breaches), FENCE_ACTION (``fence_action``: 2 Hold or 1 RTL), FENCE_ENABLE 1;
3. sets the GCS failsafe on its own heartbeat: MAV_GCS_SYSID its system id, FS_GCS_TIMEOUT
   ``failsafe_s``, FS_ACTION (``failsafe_action``: 2 Hold or 1 RTL), FS_GCS_ENABLE 1;
4. reads every parameter back (PARAM_REQUEST_READ) and downloads the fence, vertex for vertex,
   and raises ``RuntimeError`` naming the first that did not take: the bridge then exits 1
   without arming.

At the end of a mission (``stand_down``) it sets FS_GCS_ENABLE 0: the boat is left in its end
mode on purpose, and a failsafe on the bridge's silence would turn an RTL end into a HOLD.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from sim_bridge.mavlink.geo import Geo
from sim_bridge.mavlink.link import Link, mav
from sim_bridge.mavlink.mission import download, send_items

ACTIONS = {"fence": {"HOLD": 2, "RTL": 1}, "failsafe": {"HOLD": 2, "RTL": 1}}
"""FENCE_ACTION and FS_ACTION values of ArduPilot Rover for the end modes the bridge offers."""
FENCE_TYPE_POLYGON = 4


def area_polygon(geo: Geo, mc: Any, buffer_m: float) -> list[tuple[int, int]]:
    """The fence's vertices, (lat, lon) in 1e-7 degrees: the area's outer edge widened by
    ``buffer_m``. A rectangle mission's edge lies half a cell outside its edge cells' centres;
    a chart area's is its outer ring (its first), each vertex moved ``buffer_m`` away from the
    ring's centre (a widening that keeps a convex or star-shaped ring around its water)."""
    if mc.chart is None:
        half = 0.5 + buffer_m / geo.cell_m
        w, h = mc.width, mc.height
        ring = [(-half, -half), (w - 1 + half, -half), (w - 1 + half, h - 1 + half), (-half, h - 1 + half)]
    else:
        pts = np.array([geo.to_grid(lat, lon) for lat, lon in mc.chart.fence[0]])
        out = pts - pts.mean(axis=0)
        r = np.maximum(np.hypot(out[:, 0], out[:, 1]), 1e-9)[:, None]
        ring = [tuple(p) for p in pts + out / r * (buffer_m / geo.cell_m)]
    return [tuple(round(v * 1e7) for v in geo.to_latlon(x, y)) for x, y in ring]


def read_param(link: Link, name: str, timeout: float = 1.0, tries: int = 3) -> float | None:
    """The autopilot's value of ``name`` (PARAM_REQUEST_READ), None when it does not answer."""
    for _ in range(tries):
        link.conn.mav.param_request_read_send(link.target_system, link.target_component, name.encode(), -1)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            link.heartbeat(time.monotonic())
            for m in link.poll(0.05):
                if m.get_type() == "PARAM_VALUE" and m.param_id == name:
                    return float(m.param_value)
    return None


def _set_param(link: Link, name: str, value: float) -> None:
    link.conn.mav.param_set_send(
        link.target_system, link.target_component, name.encode(), float(value), mav.MAV_PARAM_TYPE_REAL32
    )


def arm_safely(
    link: Link,
    polygon: list[tuple[int, int]],
    fence_action: str,
    failsafe_s: float,
    failsafe_action: str,
    gcs_sysid: int,
    log: Callable[[str], None],
) -> float:
    """Fence and failsafe on the autopilot, checked; the seconds it took. Raises
    ``RuntimeError`` with what did not take."""
    t0 = time.monotonic()

    def vertex(s: int) -> None:
        lat, lon = polygon[s]
        link.conn.mav.mission_item_int_send(
            link.target_system,
            link.target_component,
            s,
            mav.MAV_FRAME_GLOBAL,
            mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
            0,
            1,
            len(polygon),
            0,
            0,
            0,
            lat,
            lon,
            0.0,
            mav.MAV_MISSION_TYPE_FENCE,
        )

    if not send_items(link, len(polygon), vertex, mav.MAV_MISSION_TYPE_FENCE):
        raise RuntimeError(f"the autopilot refused the fence upload: {link.last_error or 'no reason given'}")
    want = {
        "FENCE_TYPE": FENCE_TYPE_POLYGON,
        "FENCE_ACTION": ACTIONS["fence"][fence_action],
        "FENCE_ENABLE": 1,
        "MAV_GCS_SYSID": gcs_sysid,
        "FS_GCS_TIMEOUT": failsafe_s,
        "FS_ACTION": ACTIONS["failsafe"][failsafe_action],
        "FS_GCS_ENABLE": 1,
    }
    for name, value in want.items():
        _set_param(link, name, value)
    for name, value in want.items():
        got = read_param(link, name)
        if got is None or abs(got - value) > 1e-3 * max(1.0, abs(value)):
            raise RuntimeError(f"the autopilot's {name} reads {got}, not {value}: refusing to arm")
    items = download(link, mav.MAV_MISSION_TYPE_FENCE)
    held = None if items is None else [(it.command, it.x, it.y) for it in items]
    sent = [(mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, lat, lon) for lat, lon in polygon]
    if held != sent:
        raise RuntimeError(f"the autopilot holds fence {held}, not the area {sent}: refusing to arm")
    took = time.monotonic() - t0
    log(
        f"fence ({len(polygon)} vertices, {fence_action} on breach) and failsafe ({failsafe_action} after "
        f"{failsafe_s:g} s of silence) read back from the autopilot after {took:.1f} s"
    )
    return took


def stand_down(link: Link, log: Callable[[str], None]) -> None:
    """The mission is over: no failsafe on the bridge's silence from now on."""
    _set_param(link, "FS_GCS_ENABLE", 0)
    if read_param(link, "FS_GCS_ENABLE") != 0:
        log("the autopilot kept FS_GCS_ENABLE on: it acts when this bridge's heartbeat stops")
