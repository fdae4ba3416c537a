"""The bridge's MAVLink side against an autopilot double that speaks real MAVLink over UDP."""

import itertools
import socket
import time
from contextlib import contextmanager

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from runtime.mission import MissionConfig
from sim_bridge.mavlink.bringup import bring_up
from sim_bridge.mavlink.geo import Geo
from sim_bridge.mavlink.link import POSITION_ONLY, Link, mode_number
from sim_bridge.mavlink.mission import upload
from sim_bridge.mavlink.safety import area_polygon, arm_safely, stand_down
from tests.sim_bridge.autopilot_double import ECHOED_MASK, MODES, AutopilotDouble

LAT, LON = -35.363261, 149.165230


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def running(sysid: int, **kw):
    """A double on a free port and a Link to it; the double stops on exit."""
    port = free_udp_port()
    d = AutopilotDouble(port, sysid=sysid, lat=LAT, lon=LON, **kw)
    d.start()
    try:
        yield d, Link(f"udpout:127.0.0.1:{port}", sysid=sysid, compid=191, target_system=sysid)
    finally:
        d.stop.set()
        d.join(timeout=5)


@pytest.fixture
def double():
    with running(1, ekf_delay=1.5) as (d, link):
        yield d, link


@settings(max_examples=100, deadline=None)
@given(
    x=st.floats(-50, 250),
    y=st.floats(-50, 250),
    bearing=st.floats(0, 360),
    lat=st.floats(-70, 70),
    lon=st.floats(-179, 179),
)
def test_geo_round_trip(x, y, bearing, lat, lon):
    g = Geo(lat, lon, cell_m=10.0, bearing_deg=bearing)
    gx, gy = g.to_grid(*g.to_latlon(x, y))
    assert abs(gx - x) < 1e-4 and abs(gy - y) < 1e-4  # a millimetre at 10 m cells
    assert g.to_cell(*g.to_latlon(round(x), round(y))) == (round(x), round(y))


def test_geo_orientation_and_scale():
    g = Geo(LAT, LON, cell_m=10.0)
    lat, lon = g.to_latlon(1, 0)  # one cell east
    assert abs(lat - LAT) < 1e-9 and lon > LON
    lat, lon = g.to_latlon(0, 1)  # one cell "south"
    assert lat < LAT and abs(lon - LON) < 1e-9
    assert abs(g.distance_m(*g.to_latlon(3, 4), 0, 0) - 50.0) < 1e-3
    assert [g.heading_of(c) for c in (90, 45, 0, 315, 270, 225, 180, 135)] == list(range(8))
    with pytest.raises(ValueError):
        Geo(95.0, 0.0)


def up(link: Link, mode: str = "GUIDED", **bounds) -> dict:
    kw = {"ready_timeout_s": 10.0, "arm_timeout_s": 10.0, "retry_s": 0.5, "position_hz": 10.0, **bounds}
    return bring_up(link, mode, True, log=lambda _: None, **kw)


def test_a_cold_autopilot_is_brought_up_and_positions_without_a_fix_are_dropped(double):
    d, link = double
    assert link.wait_heartbeat(5.0)
    assert link.target_component == 1  # from the heartbeat's source, not pymavlink's 0
    assert mode_number("GUIDED") == 15 and mode_number("hold") == 4
    t = up(link)
    # the double is cold for 1.5 s: positions at 0, 0 until then, arming refused, GUIDED taken
    # for one heartbeat and dropped; the bridge waits and asks again until it holds
    assert link.no_fix_positions > 0 and t["fix_s"] >= 1.0
    assert abs(link.position["lat"] - LAT) < 1e-6 and abs(link.position["lon"] - LON) < 1e-6
    assert d.mode == MODES["GUIDED"] and d.armed and d.arm_failures == 0
    assert link.held("GUIDED") and link.armed_held
    assert (
        "inconsistent" in link.last_error or "initialised" in link.last_error or "refused" in link.last_error
    )
    link.goto(LAT + 0.0003, LON)
    echoes = []
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and not echoes:
        echoes = [m for m in link.poll(0.1) if m.get_type() == "POSITION_TARGET_GLOBAL_INT"]
    assert d.targets[-1][2] == POSITION_ONLY == 3576 and echoes[0].type_mask == ECHOED_MASK
    time.sleep(1.5)
    link.poll(0.2)
    assert link.position is not None and link.position["lat"] > LAT  # it drives north towards the target


def test_a_mode_shown_by_one_heartbeat_is_not_held():
    with running(2, ekf_delay=1000.0) as (d, link):
        assert link.wait_heartbeat(5.0)
        assert not link.set_mode("GUIDED", timeout=3.0)  # it reverts to MANUAL each time
        assert MODES["GUIDED"] in d.modes_seen and d.mode == MODES["MANUAL"]
        with pytest.raises(
            RuntimeError, match="no position fix within 2 s: mode MANUAL, armed False, fix False"
        ):
            up(link, ready_timeout_s=2.0)


def test_arming_gives_up_with_the_autopilots_last_refusal():
    with running(2, arm_failures=10**6) as (d, link):
        with pytest.raises(
            RuntimeError, match=r"did not arm and hold GUIDED within 2 s \(\d+ attempts\).*Gyros inconsistent"
        ):
            up(link, arm_timeout_s=2.0)
        assert d.armed is False and d.arm_failures > 10**6 - 10


def test_mission_upload_with_a_lost_and_a_duplicated_request(double):
    d, link = double
    assert link.wait_heartbeat(5.0)
    pts = [(LAT + 0.0001 * k, LON) for k in range(1, 5)]
    assert upload(link, (LAT, LON), pts, item_timeout=0.5)
    # the duplicated request is answered again; how many counts a slow machine resends (each
    # restarting the requests) is timing, so the test counts answers, not resends
    assert d.requests_sent.count(1) >= 2 and d.items_received.count(1) >= 2
    got = [c for k in range(1, 5) for c in d.items[k]]
    assert got == pytest.approx([c for p in pts for c in p], abs=1e-7)
    assert d.items[0] == pytest.approx((LAT, LON), abs=1e-7)  # item 0 is home
    link.request_mode("AUTO")
    assert link.wait_ack(176, 1.0) == 4 and d.mode != MODES["AUTO"]  # refused before the EKF is ready
    up(link, "HOLD")
    assert link.set_mode("AUTO")
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and d.reached != [1, 2, 3, 4]:
        link.poll(0.1)
    assert d.reached == [1, 2, 3, 4]


def test_malformed_bytes_are_counted_not_fatal(double):
    d, link = double
    assert link.wait_heartbeat(5.0)
    for _ in range(5):
        d.garbage()
    time.sleep(0.3)
    link.poll(0.3)
    assert link.malformed > 0
    hb = link.last_heartbeat
    time.sleep(1.2)
    link.poll(0.3)
    assert link.last_heartbeat > hb  # still reading real frames


def test_console_text_between_frames_is_counted_apart_from_malformed_bytes(double):
    # ArduPilot prints its boot banner on SERIAL0 among its first frames
    d, link = double
    assert link.wait_heartbeat(5.0)
    before = link.malformed
    banner = b"\n\nInit ArduRover V4.7.0-dev (2598e9d4)\n\nFree RAM: 524288\nInit Gyro**\n"
    d.conn.write(banner)
    hb = link.last_heartbeat
    time.sleep(1.2)
    link.poll(0.3)
    assert link.console_bytes == len(banner) and link.malformed == before
    assert link.last_heartbeat > hb


def test_double_position_rate():
    with running(3, gpi_hz=8.0) as (_, link):
        assert link.wait_heartbeat(5.0)
        n = 0
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2.0:
            n += sum(m.get_type() == "GLOBAL_POSITION_INT" for m in link.poll(0.05))
        # rate-limited, never a flood; a loaded machine may deliver fewer than the 16 due
        assert 3 <= n <= 20


def test_bridge_geofence_refuses_points_outside_the_area_and_on_charted_obstacles():
    from runtime.swarm_config import BridgeConfig, SwarmConfig
    from sim_bridge.mavlink.bridge import Bridge

    cfg = SwarmConfig(scenario="small", bridge=BridgeConfig(origin_lat=LAT, origin_lon=LON))
    b = Bridge(cfg, 0, f"udpout:127.0.0.1:{free_udp_port()}")
    assert not b.send_target((-1, 4), 0.0) and not b.send_target((4, 32), 0.0)
    oy, ox = map(int, np.argwhere(b.obstacles)[0])
    assert not b.send_target((ox, oy), 0.0)
    assert b.stats["refused_outside"] == 3
    free = tuple(int(v) for v in np.argwhere(~b.obstacles)[0][::-1])
    assert b.send_target(free, 0.0) and b.stats["refused_outside"] == 3


def test_the_bridge_relays_its_agents_option_goal_in_the_boats_poses():
    from types import SimpleNamespace

    from runtime import codec, keys
    from runtime.swarm_config import BridgeConfig, SwarmConfig
    from sim_bridge.mavlink.bridge import Bridge

    cfg = SwarmConfig(scenario="small", bridge=BridgeConfig(origin_lat=LAT, origin_lon=LON))
    b = Bridge(cfg, 0, f"udpout:127.0.0.1:{free_udp_port()}")
    b.cell, b.step, sent = (3, 4), 2, []
    pubs = {"pose": SimpleNamespace(put=sent.append)}
    b.pose(pubs)
    assert codec.decode(sent[-1]).body["goal"] is None  # no command yet
    cmd = codec.encode_cmd(b.mid, 0, 1, 3, 0, False, np.zeros(0, dtype=np.int64), (7, 10, 4))
    b.inbox.put((keys.vehicle_key(cfg.mission, 0, "cmd"), cmd))
    b._drain(0.0)
    b.pose(pubs)
    assert codec.decode(sent[-1]).body["goal"] == (7, 10, 4) and b.target == (4, 4)


def test_the_end_rule_is_the_completion_test_on_a_cell_by_cell_station_map():
    from runtime.belief import from_counts
    from runtime.completion import risks
    from runtime.mission import scenario
    from sim_bridge.mavlink.ending import MissionEnd

    mc = scenario("small", width=12, height=9, n_obstacles=0, k_max=50)
    end = MissionEnd(mc, time_limit_s=30.0)
    rng = np.random.default_rng(5)
    ones, zeros = np.zeros((9, 12), np.int64), np.zeros((9, 12), np.int64)
    # scans at corners and edges too: their discs reach outside the area
    for k, (x, y) in enumerate([(0, 0), (11, 8), (0, 8), (11, 0), *rng.integers(0, [12, 9], size=(40, 2))]):
        z = rng.random(len(end.dx)) < 0.3
        end.add(k % 2, k, int(x), int(y), z)
        end.add(k % 2, k, int(x), int(y), z)  # a sensor's repeat of the scan: in the map once
        xs, ys = x + end.dx, y + end.dy
        ok = (xs >= 0) & (xs < 12) & (ys >= 0) & (ys < 9)
        np.add.at(ones, (ys[ok], xs[ok]), z[ok])
        np.add.at(zeros, (ys[ok], xs[ok]), ~z[ok])
    t = from_counts(ones, zeros, mc.sensor)
    p_false, p_missed = risks(t.ravel(), mc.completion)
    state = end.completion()
    assert state["p_missed"] == pytest.approx(p_missed, abs=1e-6) and state["p_false"] == pytest.approx(
        p_false, abs=1e-6
    )
    done = p_false <= mc.max_false and p_missed <= mc.max_missed
    assert end.reason(0, 0.0) == ("field rule" if done else None) and state["complete"] == done
    steps = itertools.count(100)
    for _ in range(6):  # six misses on every cell clear the whole area: the rule ends the mission
        for x, y in [(x, y) for x in range(0, 12, 4) for y in range(0, 9, 4)]:
            end.add(2, next(steps), x, y, np.zeros(len(end.dx), dtype=bool))
    assert end.reason(0, 0.0) == "field rule" and end.completion()["open"] == 0
    assert end.scans == 44 + 6 * 9
    fresh = MissionEnd(mc, time_limit_s=30.0)
    assert fresh.reason(49, 29.9) is None  # no scans: nothing is resolved yet
    assert fresh.reason(50, 0.0) == "k_max" and fresh.reason(3, 30.0) == "time limit"
    assert MissionEnd(mc, time_limit_s=0.0).reason(3, 1e9) is None  # 0: no time limit


def test_sitl_homes_start_every_boat_in_its_own_start_cell():
    from runtime.mission import charted_obstacles, episode_generator
    from runtime.swarm_config import SwarmConfig
    from sim_bridge.homes import home_loc, homes
    from sim_bridge.world_model import sample_world

    cfg = SwarmConfig(scenario="small", vehicles=5, episode=4)
    mc = cfg.mission_config()
    truth = sample_world(mc, episode_generator(mc.name, cfg.episode))
    # the chart a bridge fences off is the simulated world's obstacles, drawn without its targets
    np.testing.assert_array_equal(charted_obstacles(mc, cfg.episode), truth.obstacles)
    g = Geo(cfg.bridge.origin_lat, cfg.bridge.origin_lon, cfg.bridge.cell_m, cfg.bridge.bearing_deg)
    hs = homes(cfg)
    cells = [g.to_cell(lat, lon) for lat, lon, _ in hs]
    assert cells == [tuple(int(c) for c in s) for s in truth.starts] and len(set(cells)) == 5
    assert [g.heading_of(yaw) for *_, yaw in hs] == [int(h) for h in truth.headings]
    assert home_loc(hs[0]).count(",") == 3


def test_mission_mode_plans_the_whole_strip_the_agents_plan():
    from runtime.policies.lawnmower import strip_bounds, strip_ranks
    from runtime.swarm_config import BridgeConfig, SwarmConfig
    from sim_bridge.mavlink.bridge import Bridge

    cfg = SwarmConfig(scenario="small", vehicles=3, bridge=BridgeConfig(mode="mission"))
    starts = {0: [25, 4], 1: [3, 20], 2: [14, 9]}  # vehicle 0 starts east: it gets the east strip
    ranks = strip_ranks(np.array([starts[v][0] for v in range(3)]))
    for v in range(3):
        b = Bridge(cfg, v, f"udpout:127.0.0.1:{free_udp_port()}")
        b.starts, b.cell = starts, tuple(starts[v])
        plan = b.plan()
        x0, x1 = strip_bounds(int(ranks[v]), 3, 32)
        assert all(x0 <= x < x1 and 0 <= y < 32 for x, y in plan), (v, plan)
        # both passes: the lanes down and the shifted lanes back, so more than a first pass
        assert len({x for x, _ in plan}) >= 2 and len(plan) >= 4


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("end_mode", "LOITER", "end_mode must be HOLD or RTL"),
        ("retry_s", 0.0, "retry_s must be positive"),
        ("acceptance_m", 10.0, "acceptance_m must be less than"),
        ("lead_cells", -1, "lead_cells must be >= 0"),
        ("time_limit_s", -1.0, "time_limit_s must be >= 0"),
        ("ready_timeout_s", -5.0, "ready_timeout_s must be"),
    ],
)
def test_bridge_config_refuses_bad_values_with_one_line(field, value, message):
    from runtime.swarm_config import BridgeConfig

    with pytest.raises(ValueError, match=message):
        BridgeConfig(**{field: value})


def test_the_geofence_aims_beyond_the_target_only_inside_the_area():
    from runtime.swarm_config import BridgeConfig, SwarmConfig
    from sim_bridge.mavlink.bridge import Bridge

    cfg = SwarmConfig(scenario="small", overrides={"n_obstacles": 0}, bridge=BridgeConfig(lead_cells=1))
    b = Bridge(cfg, 0, f"udpout:127.0.0.1:{free_udp_port()}")
    b.heading = 0  # +x
    assert b.aim((5, 5)) == (6, 5) and b.aim((31, 5)) == (31, 5)  # at the east edge: the cell itself
    b.heading = 2  # -y
    assert b.aim((5, 0)) == (5, 0) and b.aim((5, 3)) == (5, 2)
    assert Bridge(
        SwarmConfig(scenario="small", bridge=BridgeConfig(lead_cells=0)),
        0,
        f"udpout:127.0.0.1:{free_udp_port()}",
    ).aim((5, 5)) == (5, 5)


def test_the_fence_and_the_failsafe_go_on_the_autopilot_and_are_read_back():
    geo = Geo(LAT, LON, 10.0, 90.0)
    fence = area_polygon(geo, MissionConfig(width=32, height=20), 10.0)
    # the corners lie half a cell plus the buffer outside the outer cell centres
    x, y = geo.to_grid(fence[2][0] / 1e7, fence[2][1] / 1e7)
    assert x == pytest.approx(31 + 1.5, abs=1e-3) and y == pytest.approx(19 + 1.5, abs=1e-3)
    with running(1) as (d, link):
        assert link.wait_heartbeat(5.0)
        lines: list[str] = []
        arm_safely(link, fence, "HOLD", 7.0, "RTL", 1, lines.append)
        assert [d.fence[s] for s in range(4)] == [(5001, lat, lon) for lat, lon in fence]
        assert d.params["FENCE_ENABLE"] == 1 and d.params["FENCE_TYPE"] == 4 and d.params["FENCE_ACTION"] == 2
        assert (
            d.params["FS_GCS_ENABLE"] == 1 and d.params["FS_GCS_TIMEOUT"] == 7 and d.params["FS_ACTION"] == 1
        )
        assert d.params["MAV_GCS_SYSID"] == 1 and "read back" in lines[-1]
        stand_down(link, lines.append)
        assert d.params["FS_GCS_ENABLE"] == 0


@pytest.mark.parametrize("ignored", ["FENCE_ENABLE", "FS_GCS_ENABLE"])
def test_the_bridge_refuses_to_arm_when_the_autopilot_does_not_take_its_safety(ignored):
    with running(1, ignore_params=(ignored,)) as (d, link):
        assert link.wait_heartbeat(5.0)
        fence = area_polygon(Geo(LAT, LON), MissionConfig(width=8, height=8), 0.0)
        with pytest.raises(RuntimeError, match=f"{ignored} reads 0.0, not 1: refusing to arm"):
            bring_up(
                link,
                "GUIDED",
                True,
                5.0,
                5.0,
                0.5,
                10.0,
                print,
                lambda: arm_safely(link, fence, "HOLD", 5.0, "HOLD", 1, print),
            )
        assert not d.armed
