"""The MAVLink side of the bridge, on pymavlink: heartbeat, modes, arming, position targets.

Behaviour follows ArduPilot Rover (boat frame) as SPEC §4 records it: the autopilot's heartbeat
type is MAV_TYPE_SURFACE_BOAT; its component id is read from the heartbeat's source (pymavlink's
``target_component`` stays 0); modes are numbers from pymavlink's own mode table for that type;
arming may be refused once and succeed on a retry.
"""

from __future__ import annotations

import time

from pymavlink import mavutil

mav = mavutil.mavlink
POSITION_ONLY = (
    mav.POSITION_TARGET_TYPEMASK_VX_IGNORE | mav.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE | mav.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AY_IGNORE | mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)  # fmt: skip
"""3576: position only, as ArduPilot Rover expects in GUIDED."""
BOAT_MODES = {
    name: number for number, name in mavutil.mode_mapping_bynumber(mav.MAV_TYPE_SURFACE_BOAT).items()
}


def mode_number(name: str) -> int:
    """ArduPilot Rover's number of mode ``name`` (GUIDED, HOLD, AUTO, ...)."""
    try:
        return BOAT_MODES[name.upper()]
    except KeyError:
        raise ValueError(f"unknown boat mode {name!r}; known: {', '.join(sorted(BOAT_MODES))}") from None


class Link:
    """One autopilot over one pymavlink connection string."""

    def __init__(self, url: str, sysid: int, compid: int, target_system: int) -> None:
        try:
            self.conn = mavutil.mavlink_connection(
                url, source_system=sysid, source_component=compid, autoreconnect=True
            )
        except Exception as exc:  # pymavlink raises many kinds for a bad connection string
            raise ValueError(f"cannot open MAVLink connection {url!r}: {exc}") from None
        self.target_system, self.target_component = target_system, 0
        self.last_heartbeat = 0.0
        self.custom_mode: int | None = None
        self.armed = False
        self.position: dict | None = None
        self.malformed = 0
        self._hb_sent = 0.0

    # ------------------------------------------------------------------ io
    def heartbeat(self, now: float, period: float = 1.0) -> None:
        """Our heartbeat as a companion computer, at most every ``period`` seconds."""
        if now - self._hb_sent >= period:
            self.conn.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            self._hb_sent = now

    def poll(self, timeout: float = 0.0) -> list:
        """Every message waiting (up to ``timeout`` for the first); malformed ones are counted
        and skipped, never raised."""
        out = []
        deadline = time.monotonic() + timeout
        while True:
            try:
                msg = self.conn.recv_match(blocking=False)
            except Exception:  # a corrupt frame must not end the bridge
                self.malformed += 1
                msg = None
            if msg is None:
                if out or time.monotonic() >= deadline:
                    return out
                time.sleep(0.002)
                continue
            if msg.get_type() == "BAD_DATA":
                self.malformed += 1
                continue
            if msg.get_srcSystem() != self.target_system:
                continue
            self._note(msg)
            out.append(msg)

    def _note(self, msg) -> None:
        t = msg.get_type()
        if t == "HEARTBEAT" and msg.type != mav.MAV_TYPE_GCS:
            self.last_heartbeat = time.monotonic()
            self.target_component = msg.get_srcComponent()  # pymavlink leaves target_component at 0
            self.custom_mode = msg.custom_mode
            self.armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        elif t == "GLOBAL_POSITION_INT":
            self.position = {"lat": msg.lat / 1e7, "lon": msg.lon / 1e7, "vx": msg.vx / 100.0, "vy": msg.vy / 100.0,
                             "hdg": msg.hdg / 100.0 if msg.hdg != 65535 else None}  # fmt: skip

    def wait_heartbeat(self, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.heartbeat(time.monotonic())
            self.poll(0.05)
            if self.last_heartbeat:
                return True
        return False

    def link_ok(self, now: float, timeout: float) -> bool:
        return self.last_heartbeat > 0 and now - self.last_heartbeat < timeout

    # ------------------------------------------------------------- commands
    def command_long(self, command: int, *params: float) -> None:
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        self.conn.mav.command_long_send(self.target_system, self.target_component, command, 0, *p)

    def wait_ack(self, command: int, timeout: float) -> int | None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for m in self.poll(0.05):
                if m.get_type() == "COMMAND_ACK" and m.command == command:
                    return m.result
        return None

    def request_mode(self, name: str) -> None:
        """Ask for a mode without waiting (the heartbeat will show it)."""
        self.command_long(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode_number(name))

    def set_mode(self, name: str, timeout: float = 3.0, tries: int = 3) -> bool:
        """Switch mode and wait for the heartbeat to show it."""
        number = mode_number(name)
        for _ in range(tries):
            self.request_mode(name)
            deadline = time.monotonic() + timeout / tries
            while time.monotonic() < deadline:
                self.heartbeat(time.monotonic())
                self.poll(0.05)
                if self.custom_mode == number:
                    return True
        return False

    def arm(self, tries: int = 4, wait: float = 1.0) -> bool:
        """Arm, retrying: ArduPilot may refuse once ("Gyros inconsistent") and accept later."""
        for _ in range(tries):
            self.command_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            if self.wait_ack(mav.MAV_CMD_COMPONENT_ARM_DISARM, wait) == mav.MAV_RESULT_ACCEPTED:
                return True
            time.sleep(wait / 2)
        return False

    def goto(self, lat: float, lon: float) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT, frame GLOBAL_INT, position only (type mask 3576)."""
        self.conn.mav.set_position_target_global_int_send(
            0, self.target_system, self.target_component, mav.MAV_FRAME_GLOBAL_INT, POSITION_ONLY,
            round(lat * 1e7), round(lon * 1e7), 0.0, 0, 0, 0, 0, 0, 0, 0, 0,
        )  # fmt: skip
