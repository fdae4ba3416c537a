"""Bringing a cold autopilot into the search, and keeping it in the mode the bridge needs.

A cold ArduPilot (real or SITL) is not ready when its first heartbeat arrives: for tens of
seconds it refuses arming ("Arm: System not initialised", "Gyros inconsistent") and mode
changes (one heartbeat in the new mode, then back to MANUAL), and it reports GLOBAL_POSITION_INT
at lat = lon = 0 until its GPS has a fix. So the bridge

1. waits for a heartbeat, sets up the autopilot's own fence and failsafe (``safety``), then
   waits for a position fix (``Link.fix``: the EKF's absolute horizontal
   position, a 3D GPS fix) and a position with it, up to ``ready_timeout_s``;
2. asks for its mode (and arming) every ``retry_s`` until the heartbeats show both held
   (``HELD_BEATS`` in a row), up to ``arm_timeout_s``, logging every attempt with the
   autopilot's last refusal;
3. raises ``RuntimeError`` with the state it saw and that refusal when a bound runs out.

While the search runs, ``Keeper.tick`` keeps the mode on the same schedule (a regained link, a
resumed agent after HOLD) and logs each attempt; it never ends the bridge.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from sim_bridge.mavlink.link import Link, mode_name, mode_number


def describe(link: Link) -> str:
    """The autopilot's state in one line, for logs and errors."""
    ekf = "none" if link.ekf_flags is None else f"{link.ekf_flags:#x}"
    return (
        f"mode {mode_name(link.custom_mode)}, armed {link.armed}, fix {link.fix} (EKF flags {ekf}, "
        f"GPS fix type {link.gps_fix}), last error {link.last_error or 'none'!r}"
    )


class Keeper:
    """Asks the autopilot for a mode, and arming, every ``retry_s`` until they hold."""

    def __init__(self, link: Link, retry_s: float, log: Callable[[str], None]) -> None:
        self.link, self.retry_s, self.log = link, retry_s, log
        self.attempts = 0
        self._next = 0.0
        self._want: tuple[str, bool] | None = None

    def tick(self, mode: str, arm: bool, now: float) -> bool:
        """True once ``mode`` (and, with ``arm``, the armed state) is held; otherwise asks again
        when the schedule says so."""
        link = self.link
        if (mode, arm) != self._want:  # a new wish starts its own schedule
            self._want, self.attempts, self._next = (mode, arm), 0, 0.0
        if link.held(mode) and (not arm or link.armed_held):
            return True
        # a mode or arming shown but not yet held: wait for the heartbeats, do not ask again
        missing = link.custom_mode != mode_number(mode) or (arm and not link.armed)
        if missing and now >= self._next:
            self.attempts += 1
            if link.custom_mode != mode_number(mode):
                link.request_mode(mode)
            if arm and not link.armed:
                link.request_arm()
            if self.attempts > 1:
                self.log(
                    f"asking for {mode}{' and arming' if arm else ''} (attempt {self.attempts}): {describe(link)}"
                )
            self._next = now + self.retry_s
        return False


def _wait(
    link: Link, until: Callable[[], bool], timeout: float, what: str, log: Callable[[str], None]
) -> float:
    t0 = time.monotonic()
    said = t0
    while not until():
        now = time.monotonic()
        if now - t0 > timeout:
            raise RuntimeError(f"{what} within {timeout:.0f} s: {describe(link)}")
        if now - said > 5.0:
            log(f"waiting: {what.replace('no ', '', 1)} ({now - t0:.0f} s): {describe(link)}")
            said = now
        link.heartbeat(now)
        link.poll(0.05)
    return time.monotonic() - t0


def bring_up(
    link: Link,
    mode: str,
    arm: bool,
    ready_timeout_s: float,
    arm_timeout_s: float,
    retry_s: float,
    position_hz: float,
    log: Callable[[str], None],
    prepare: Callable[[], object] | None = None,
) -> dict[str, float]:
    """Heartbeat, ``prepare`` (the autopilot's own fence and failsafe), fix, then ``mode`` (and
    arming) held; the wall seconds each took from the start. Raises ``RuntimeError`` with the
    autopilot's state when a bound runs out, and what ``prepare`` raises."""
    t0 = time.monotonic()
    _wait(link, lambda: link.last_heartbeat > 0, ready_timeout_s, "no heartbeat from the autopilot", log)
    out = {"heartbeat_s": time.monotonic() - t0}
    if prepare is not None:
        prepare()
        out["safety_s"] = time.monotonic() - t0
    link.request_rates(position_hz)
    _wait(link, lambda: link.fix and link.position is not None, ready_timeout_s, "no position fix", log)
    out["fix_s"] = time.monotonic() - t0
    log(f"position fix after {out['fix_s']:.1f} s ({link.no_fix_positions} positions without a fix dropped)")
    keeper = Keeper(link, retry_s, log)
    start = time.monotonic()
    while not keeper.tick(mode, arm, time.monotonic()):
        if time.monotonic() - start > arm_timeout_s:
            raise RuntimeError(
                f"the autopilot did not {'arm and ' if arm else ''}hold {mode} within {arm_timeout_s:.0f} s "
                f"({keeper.attempts} attempts): {describe(link)}"
            )
        link.heartbeat(time.monotonic())
        link.poll(0.05)
    out["armed_s"] = time.monotonic() - t0
    log(
        f"{mode}{' and armed' if arm else ''} held after {out['armed_s']:.1f} s ({keeper.attempts} attempt(s))"
    )
    return out
