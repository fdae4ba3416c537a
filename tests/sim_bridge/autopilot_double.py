"""An ArduPilot Rover (boat frame) stand-in that speaks real MAVLink 2 over UDP, built on pymavlink.

It does what SPEC §4 and the SITL README record of Rover V4.7 SITL, cold start included: it
starts in MANUAL; until its EKF is "ready" (``ekf_delay`` seconds) it sends GLOBAL_POSITION_INT
at lat = lon = 0, GPS_RAW_INT without a fix and EKF_STATUS_REPORT without EKF_POS_HORIZ_ABS,
refuses arming ("Arm: System not initialised"), and takes a mode change for one heartbeat
before falling back to MANUAL ("Flight mode change failed"); AUTO is refused outright (COMMAND_ACK
result 4). Once ready it refuses arming ``arm_failures`` times more ("Arm: Gyros inconsistent").
Heartbeat type MAV_TYPE_SURFACE_BOAT; modes by Rover's numbers; GUIDED position targets (type
mask 3576) echoed as POSITION_TARGET_GLOBAL_INT with type mask 65016, as SITL echoes them, the
boat driving there at ``speed`` m/s and holding on arrival; the mission protocol answered with MISSION_REQUEST (id 40), home as item 0, one request
lost and one duplicated to exercise the sender's retries, MISSION_ACK 0; in AUTO it reports
MISSION_ITEM_REACHED and "Mission Complete". GLOBAL_POSITION_INT goes out at ``gpi_hz``.
The fence (mission type FENCE) is uploaded as ArduPilot takes it (MISSION_REQUEST with the type)
and downloaded (MISSION_REQUEST_LIST, MISSION_COUNT, MISSION_ITEM_INT); parameters are set and
read as ArduPilot answers them (PARAM_VALUE), except those named in ``ignore_params``, which it
echoes unchanged (a firmware that does not take them).
``pause(seconds)`` cuts the link both ways; ``garbage()`` sends bytes that are not MAVLink.

What it does not model: wind, tide and drift; steering dynamics (it moves straight at a constant
speed); EKF states other than ready/not ready; what a fence or a failsafe parameter does; any
message not listed above.
"""

from __future__ import annotations

import math
import threading
import time

from pymavlink import mavutil

mav = mavutil.mavlink
MODES = {name: num for num, name in mavutil.mode_mapping_bynumber(mav.MAV_TYPE_SURFACE_BOAT).items()}
ECHOED_MASK = 65016
"""The type mask SITL echoes in POSITION_TARGET_GLOBAL_INT for a position-only (3576) target."""
EKF_READY = 0x33F
"""EKF_STATUS_REPORT flags of SITL's EKF once it uses the GPS (EKF_POS_HORIZ_ABS among them)."""
EKF_COLD = 0xA7
"""The flags before that: attitude and velocities, no absolute position."""


class AutopilotDouble(threading.Thread):
    def __init__(
        self,
        port: int,
        sysid: int,
        lat: float,
        lon: float,
        speed: float = 40.0,
        gpi_hz: float = 10.0,
        ekf_delay: float = 0.0,
        arm_failures: int = 1,
        lose_first_request: bool = True,
        ignore_params: tuple[str, ...] = (),
    ) -> None:
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=sysid, source_component=1
        )
        self.conn.auto_mavlink_version(b"\xfd")  # MAVLink 2 from the first frame, as ArduPilot
        self.sysid, self.lat, self.lon, self.speed, self.gpi_hz = sysid, lat, lon, speed, gpi_hz
        self.mode, self.armed = MODES["MANUAL"], False
        self.revert = False  # a mode change taken before the EKF is ready: shown by one heartbeat
        self.target: tuple[float, float] | None = None
        self.targets: list[tuple[float, float, int]] = []  # every position target received: lat, lon, mask
        self.modes_seen: list[int] = []
        self.items: dict[int, tuple[float, float]] = {}
        self.expected, self.current_item = 0, 1
        self.reached: list[int] = []
        self.requests_sent: list[int] = []
        self.items_received: list[int] = []
        self.arm_failures = arm_failures
        self.lose_first_request = lose_first_request
        self.duplicated = False
        self.params: dict[str, float] = {
            "FENCE_ENABLE": 0.0,
            "FENCE_TYPE": 6.0,
            "FENCE_ACTION": 1.0,
            "FS_GCS_ENABLE": 0.0,
            "FS_GCS_TIMEOUT": 5.0,
            "FS_ACTION": 2.0,
            "MAV_GCS_SYSID": 255.0,
        }
        self.ignore_params = ignore_params
        self.fence: dict[int, tuple[int, int, int]] = {}  # seq -> (command, lat, lon)
        self.fence_expected = 0
        self.ekf_ready_at = time.monotonic() + ekf_delay
        self.paused_until = 0.0
        self.stop = threading.Event()
        self.vn = self.ve = 0.0
        self.heading = 0.0

    # --------------------------------------------------------------- faults
    def pause(self, seconds: float) -> None:
        self.paused_until = time.monotonic() + seconds

    def garbage(self) -> None:
        self.conn.write(bytes([0xFD, 9, 0, 0, 0, 1, 1, 0, 0, 0]) + b"not mavlink at all" + bytes(range(40)))

    # ------------------------------------------------------------- protocol
    def _ack(self, command: int, result: int) -> None:
        self.conn.mav.command_ack_send(command, result)

    def _handle(self, m) -> None:
        t = m.get_type()
        if t == "COMMAND_LONG":
            if m.command == mav.MAV_CMD_DO_SET_MODE:
                self._set_mode(int(m.param2), m.command)
            elif m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
                if m.param1 == 1 and not self.ready:
                    self.conn.mav.statustext_send(mav.MAV_SEVERITY_CRITICAL, b"Arm: System not initialised")
                    self._ack(m.command, mav.MAV_RESULT_FAILED)
                elif m.param1 == 1 and self.arm_failures > 0:
                    self.arm_failures -= 1
                    self.conn.mav.statustext_send(mav.MAV_SEVERITY_CRITICAL, b"Arm: Gyros inconsistent")
                    self._ack(m.command, mav.MAV_RESULT_FAILED)
                else:
                    self.armed = m.param1 == 1
                    self._ack(m.command, mav.MAV_RESULT_ACCEPTED)
            else:
                self._ack(m.command, mav.MAV_RESULT_UNSUPPORTED)
        elif t == "SET_MODE":
            self._set_mode(m.custom_mode, None)
        elif t == "SET_POSITION_TARGET_GLOBAL_INT":
            lat, lon = m.lat_int / 1e7, m.lon_int / 1e7
            self.targets.append((lat, lon, m.type_mask))
            if m.coordinate_frame == mav.MAV_FRAME_GLOBAL_INT and m.type_mask == 3576:
                self.target = (lat, lon)
                self.conn.mav.position_target_global_int_send(
                    0, m.coordinate_frame, ECHOED_MASK, m.lat_int, m.lon_int, 0, 0, 0, 0, 0, 0, 0, 0, 0
                )
        elif t in ("PARAM_SET", "PARAM_REQUEST_READ"):
            name = m.param_id
            if t == "PARAM_SET" and name not in self.ignore_params:
                self.params[name] = float(m.param_value)
            if name in self.params:
                self.conn.mav.param_value_send(
                    name.encode(), self.params[name], mav.MAV_PARAM_TYPE_REAL32, len(self.params), 0
                )
        elif t == "MISSION_COUNT" and m.mission_type == mav.MAV_MISSION_TYPE_FENCE:
            self.fence, self.fence_expected = {}, m.count
            self.conn.mav.mission_request_send(0, 0, 0, mav.MAV_MISSION_TYPE_FENCE)
        elif t == "MISSION_ITEM_INT" and m.mission_type == mav.MAV_MISSION_TYPE_FENCE:
            self.fence[m.seq] = (m.command, m.x, m.y)
            if m.seq + 1 < self.fence_expected:
                self.conn.mav.mission_request_send(0, 0, m.seq + 1, mav.MAV_MISSION_TYPE_FENCE)
            else:
                self.conn.mav.mission_ack_send(0, 0, mav.MAV_MISSION_ACCEPTED, mav.MAV_MISSION_TYPE_FENCE)
        elif t == "MISSION_REQUEST_LIST" and m.mission_type == mav.MAV_MISSION_TYPE_FENCE:
            self.conn.mav.mission_count_send(0, 0, len(self.fence), mav.MAV_MISSION_TYPE_FENCE)
        elif (
            t == "MISSION_REQUEST_INT"
            and m.mission_type == mav.MAV_MISSION_TYPE_FENCE
            and m.seq in self.fence
        ):
            cmd, lat, lon = self.fence[m.seq]
            self.conn.mav.mission_item_int_send(
                0,
                0,
                m.seq,
                mav.MAV_FRAME_GLOBAL,
                cmd,
                0,
                1,
                len(self.fence),
                0,
                0,
                0,
                lat,
                lon,
                0.0,
                mav.MAV_MISSION_TYPE_FENCE,
            )
        elif t == "MISSION_ACK":
            pass
        elif t == "MISSION_COUNT":
            self.expected, self.items, self.duplicated = m.count, {}, False
            self._request(0)
        elif t in ("MISSION_ITEM_INT", "MISSION_ITEM") and 0 <= m.seq < self.expected:
            scale = 1e7 if t == "MISSION_ITEM_INT" else 1.0
            self.items[m.seq] = (m.x / scale, m.y / scale)
            self.items_received.append(m.seq)
            if m.seq == 1 and not self.duplicated:
                self.duplicated = True
                self._request(1)  # a duplicate request: the sender must answer it again
            nxt = m.seq + 1
            if nxt < self.expected:
                self._request(nxt)
            elif len(self.items) == self.expected:
                self.conn.mav.mission_ack_send(0, 0, mav.MAV_MISSION_ACCEPTED)
                self.current_item = 1

    def _request(self, seq: int) -> None:
        if self.lose_first_request:  # this one never arrives: the sender must time out and retry
            self.lose_first_request = False
            return
        self.requests_sent.append(seq)
        self.conn.mav.mission_request_send(0, 0, seq)  # MISSION_REQUEST (40), as ArduPilot asks

    @property
    def ready(self) -> bool:
        return time.monotonic() >= self.ekf_ready_at

    def _set_mode(self, number: int, command: int | None) -> None:
        if number == MODES["AUTO"] and not self.ready:
            if command is not None:
                self._ack(command, mav.MAV_RESULT_FAILED)  # EKF has no absolute position yet
            return
        if not self.ready and number != MODES["MANUAL"]:
            self.revert = True  # shown by the next heartbeat, then refused
        self.mode = number
        self.modes_seen.append(number)
        if command is not None:
            self._ack(command, mav.MAV_RESULT_ACCEPTED)

    # --------------------------------------------------------------- motion
    def _drive(self, dt: float) -> None:
        goal = None
        if self.armed and self.mode == MODES["GUIDED"]:
            goal = self.target
        elif self.armed and self.mode == MODES["AUTO"] and self.current_item < self.expected:
            goal = self.items.get(self.current_item)
        self.vn = self.ve = 0.0
        if goal is None:
            return
        dn = (goal[0] - self.lat) * 111_320.0
        de = (goal[1] - self.lon) * 111_320.0 * math.cos(math.radians(self.lat))
        dist = math.hypot(dn, de)
        if dist < 0.3:
            if self.mode == MODES["AUTO"]:
                self.conn.mav.mission_item_reached_send(self.current_item)
                self.reached.append(self.current_item)
                self.current_item += 1
                if self.current_item >= self.expected:
                    self.conn.mav.statustext_send(mav.MAV_SEVERITY_INFO, b"Mission Complete")
            return
        step = min(dist, self.speed * dt)
        self.lat += dn / dist * step / 111_320.0
        self.lon += de / dist * step / (111_320.0 * math.cos(math.radians(self.lat)))
        self.vn, self.ve = dn / dist * self.speed, de / dist * self.speed
        self.heading = math.degrees(math.atan2(self.ve, self.vn)) % 360

    def run(self) -> None:
        last, last_hb, last_gpi = time.monotonic(), 0.0, 0.0
        while not self.stop.is_set():
            now = time.monotonic()
            paused = now < self.paused_until
            while True:
                try:
                    m = self.conn.recv_match(blocking=False)
                except Exception:
                    m = None
                if m is None:
                    break
                if not paused and m.get_type() != "BAD_DATA":
                    self._handle(m)
            self._drive(now - last)
            last = now
            if not paused and now - last_hb >= 0.5:
                base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                    mav.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
                )
                try:
                    self.conn.mav.heartbeat_send(
                        mav.MAV_TYPE_SURFACE_BOAT, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.mode, 4
                    )
                    last_hb = now
                    if self.revert:  # one heartbeat showed the refused mode: back to MANUAL
                        self.revert, self.mode = False, MODES["MANUAL"]
                        self.conn.mav.statustext_send(mav.MAV_SEVERITY_WARNING, b"Flight mode change failed")
                except OSError:
                    pass
            if not paused and now - last_gpi >= 1.0 / self.gpi_hz:
                ready = self.ready
                lat, lon = (round(self.lat * 1e7), round(self.lon * 1e7)) if ready else (0, 0)
                try:
                    self.conn.mav.global_position_int_send(
                        int(now * 1000) & 0xFFFFFFFF,
                        lat,
                        lon,
                        0,
                        0,
                        round(self.vn * 100),
                        round(self.ve * 100),
                        0,
                        round(self.heading * 100) % 36000,
                    )
                    self.conn.mav.ekf_status_report_send(EKF_READY if ready else EKF_COLD, 0, 0, 0, 0, 0)
                    self.conn.mav.gps_raw_int_send(
                        0, 6 if ready else 0, lat, lon, 0, 65535, 65535, 0, 65535, 10 if ready else 0
                    )
                    last_gpi = now
                except OSError:
                    pass
            time.sleep(0.005)
        self.conn.close()
