"""The MAVLink side of the bridge, on pymavlink: heartbeat, modes, arming, position targets.

Behaviour follows ArduPilot Rover (boat frame) as docs/sitl.md records it: the autopilot's heartbeat
type is MAV_TYPE_SURFACE_BOAT; its component id is read from the heartbeat's source (pymavlink's
``target_component`` stays 0); modes are numbers from pymavlink's own mode table for that type.

What a cold autopilot says is tracked here, so that nothing is taken at face value:

* a position counts only with a fix: EKF_STATUS_REPORT carries EKF_POS_HORIZ_ABS (and not
  EKF_CONST_POS_MODE), GPS_RAW_INT (when the autopilot sends it) a 3D fix, and the
  GLOBAL_POSITION_INT itself is not at lat = lon = 0 (what SITL sends before its GPS has a fix);
  earlier positions are counted (``no_fix_positions``) and dropped;
* a mode (and the armed state) is *held* only once ``HELD_BEATS`` heartbeats in a row report it:
  a refused mode change shows one heartbeat in the new mode, then the old one again;
* bytes that are not MAVLink are either the autopilot's console text (ArduPilot prints its boot
  banner, "Init ArduRover V4.7.0-dev ... Init Gyro**", on SERIAL0 before and between its first
  frames: about 200 bytes, which pymavlink hands over as some 23 BAD_DATA chunks) and counted as
  ``console_bytes``, or anything else, counted as ``malformed``;
* the last refusal -- a STATUSTEXT of severity warning or worse ("Arm: Gyros inconsistent"), a
  COMMAND_ACK that is not ACCEPTED -- is ``last_error``.
"""

from __future__ import annotations

import contextlib
import io
import time
from collections.abc import Callable

from pymavlink import mavutil

mav = mavutil.mavlink
POSITION_ONLY = (
    mav.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
"""3576: position only, as ArduPilot Rover expects in GUIDED."""
HELD_BEATS = 3
"""Consecutive heartbeats that must report a mode (or the armed state) before it counts as held."""
FIX_3D = 3
"""GPS_RAW_INT fix_type of a 3D fix."""
BOAT_MODES = {
    name: number for number, name in mavutil.mode_mapping_bynumber(mav.MAV_TYPE_SURFACE_BOAT).items()
}


def mode_number(name: str) -> int:
    """ArduPilot Rover's number of mode ``name`` (GUIDED, HOLD, AUTO, ...)."""
    try:
        return BOAT_MODES[name.upper()]
    except KeyError:
        raise ValueError(f"unknown boat mode {name!r}; known: {', '.join(sorted(BOAT_MODES))}") from None


def mode_name(number: int | None) -> str:
    """The Rover mode name of a custom mode number (``"?"`` before the first heartbeat)."""
    if number is None:
        return "?"
    return mavutil.mode_mapping_bynumber(mav.MAV_TYPE_SURFACE_BOAT).get(number, str(number))


_TEXT = frozenset(b"\t\n\r" + bytes(range(0x20, 0x7F)))


def is_console_text(data: bytes) -> bool:
    """Printable ASCII only: the autopilot's console, not a damaged frame (a MAVLink frame starts
    with 0xFD or 0xFE and carries binary fields)."""
    return bool(data) and all(b in _TEXT for b in data)


class Link:
    """One autopilot over one pymavlink connection string."""

    def __init__(
        self,
        url: str,
        sysid: int,
        compid: int,
        target_system: int,
        wait_s: float = 0.0,
        retry_s: float = 1.0,
        log: Callable[[str], None] | None = None,
    ) -> None:
        """Open ``url``; an autopilot that refuses the connection (not up yet) is asked again
        every ``retry_s`` for ``wait_s`` seconds, then RuntimeError (a runtime failure, not bad
        input); a connection string pymavlink cannot open is ValueError."""
        deadline, said = time.monotonic() + wait_s, False
        while True:
            try:
                # pymavlink prints its own retries ("... sleeping"): our one line says it instead
                with contextlib.redirect_stdout(io.StringIO()):
                    self.conn = mavutil.mavlink_connection(
                        url, source_system=sysid, source_component=compid, autoreconnect=True
                    )
                break
            except (ConnectionRefusedError, TimeoutError) as exc:
                if time.monotonic() >= deadline:
                    raise RuntimeError(
                        f"no autopilot answers at {url!r} ({exc.strerror or exc}) after {wait_s:.0f} s"
                    ) from None
                if log is not None and not said:
                    log(
                        f"no autopilot at {url} yet ({exc.strerror or exc}); asking every {retry_s:g} s for {wait_s:.0f} s"
                    )
                    said = True
                time.sleep(retry_s)
            except Exception as exc:  # pymavlink raises many kinds for a bad connection string
                raise ValueError(f"cannot open MAVLink connection {url!r}: {exc}") from None
        self.sysid, self.target_system, self.target_component = sysid, target_system, 0
        self.last_heartbeat = 0.0
        self.custom_mode: int | None = None
        self.armed = False
        self.mode_beats = 0  # heartbeats in a row in custom_mode
        self.armed_beats = 0  # heartbeats in a row with the armed state as it is now
        self.position: dict | None = None
        self.positions = 0  # GLOBAL_POSITION_INTs taken (with a fix)
        self.no_fix_positions = 0  # GLOBAL_POSITION_INTs dropped: no fix yet, or at lat = lon = 0
        self.item_reached = -1  # the last MISSION_ITEM_REACHED
        self.ekf_flags: int | None = None
        self.gps_fix: int | None = None
        self.last_error = ""
        self._text, self._text_at = "", 0.0
        self.malformed = 0
        self.console_bytes = 0  # printable text between frames: the firmware's console
        self._hb_sent = 0.0

    # ------------------------------------------------------------------ io
    def heartbeat(self, now: float, period: float = 0.5) -> None:
        """Our heartbeat as a companion computer, at most every ``period`` seconds (the
        autopilot's failsafe counts it: twice a second leaves a 5 s timeout ten beats)."""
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
                if is_console_text(bytes(msg.data)):
                    self.console_bytes += len(msg.data)
                else:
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
            armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            self.mode_beats = self.mode_beats + 1 if msg.custom_mode == self.custom_mode else 1
            self.armed_beats = self.armed_beats + 1 if armed == self.armed else 1
            self.custom_mode, self.armed = msg.custom_mode, armed
        elif t == "MISSION_ITEM_REACHED":
            self.item_reached = msg.seq
        elif t == "EKF_STATUS_REPORT":
            self.ekf_flags = msg.flags
        elif t == "GPS_RAW_INT":
            self.gps_fix = msg.fix_type
        elif t == "GLOBAL_POSITION_INT":
            if not self.fix or (msg.lat == 0 and msg.lon == 0):
                self.no_fix_positions += 1
                return
            self.positions += 1
            self.position = {
                "lat": msg.lat / 1e7,
                "lon": msg.lon / 1e7,
                "vx": msg.vx / 100.0,
                "vy": msg.vy / 100.0,
                "hdg": msg.hdg / 100.0 if msg.hdg != 65535 else None,
            }
        elif t == "STATUSTEXT" and msg.severity <= mav.MAV_SEVERITY_WARNING:
            self._text, self._text_at = str(msg.text).strip("\x00 "), time.monotonic()
            self.last_error = self._text
        elif t == "COMMAND_ACK" and msg.result != mav.MAV_RESULT_ACCEPTED:
            name = (
                mav.enums["MAV_CMD"][msg.command].name if msg.command in mav.enums["MAV_CMD"] else msg.command
            )
            why = f": {self._text}" if time.monotonic() - self._text_at < 1.0 else ""  # the text says why
            self.last_error = f"{name} refused (result {msg.result}){why}"

    @property
    def fix(self) -> bool:
        """The autopilot knows where it is: its EKF has an absolute horizontal position (and is not
        in constant-position mode), and its GPS (when it reports one) has a 3D fix."""
        if self.ekf_flags is None:
            return False
        ekf = bool(self.ekf_flags & mav.EKF_POS_HORIZ_ABS) and not self.ekf_flags & mav.EKF_CONST_POS_MODE
        return ekf and (self.gps_fix is None or self.gps_fix >= FIX_3D)

    def held(self, name: str) -> bool:
        """The heartbeats have reported mode ``name`` ``HELD_BEATS`` times in a row."""
        return self.custom_mode == mode_number(name) and self.mode_beats >= HELD_BEATS

    @property
    def armed_held(self) -> bool:
        """The heartbeats have reported the autopilot armed ``HELD_BEATS`` times in a row."""
        return self.armed and self.armed_beats >= HELD_BEATS

    def request_rates(self, position_hz: float) -> None:
        """Ask for GLOBAL_POSITION_INT at ``position_hz`` and the fix reports at 2 Hz
        (MAV_CMD_SET_MESSAGE_INTERVAL; an autopilot that refuses keeps its own rates)."""
        for msg_id, hz in (
            (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, position_hz),
            (mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT, 2.0),
            (mav.MAVLINK_MSG_ID_GPS_RAW_INT, 2.0),
        ):
            self.command_long(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)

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

    def set_mode(self, name: str, timeout: float = 5.0, tries: int = 3) -> bool:
        """Switch mode and wait until the heartbeats show it held (``HELD_BEATS`` in a row)."""
        for _ in range(tries):
            self.request_mode(name)
            deadline = time.monotonic() + timeout / tries
            while time.monotonic() < deadline:
                self.heartbeat(time.monotonic())
                self.poll(0.05)
                if self.held(name):
                    return True
        return False

    def request_arm(self) -> None:
        """Ask the autopilot to arm without waiting (the heartbeats will show it)."""
        self.command_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def goto(self, lat: float, lon: float) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT, frame GLOBAL_INT, position only (type mask 3576)."""
        self.conn.mav.set_position_target_global_int_send(
            0,
            self.target_system,
            self.target_component,
            mav.MAV_FRAME_GLOBAL_INT,
            POSITION_ONLY,
            round(lat * 1e7),
            round(lon * 1e7),
            0.0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        )
