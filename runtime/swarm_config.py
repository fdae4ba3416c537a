"""The swarm's configuration file (JSON), read by the world, every agent and the bridges.

Validated at the entry point by pydantic (strict JSON types, unknown keys refused) against the
dataclasses below: an unknown key, a wrong type or a bad value is one line that names the key
and what it expects (``vehicles: expected a valid integer, got 'five'``). ``overrides`` are
checked the same way against the fields of ``runtime.mission.MissionConfig``.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import ConfigDict, TypeAdapter, ValidationError

# JSON types as written: "200" is not an int, and a key no field has is an error, not ignored
_STRICT = ConfigDict(extra="forbid", strict=True)


@dataclass
class NetConfig:
    """How a process joins the Zenoh network."""

    __pydantic_config__ = _STRICT

    mode: str = "peer"
    """Zenoh mode of agents and bridges: 'peer' or 'client' (the world may be 'router')."""
    connect: list[str] = field(default_factory=list)
    """Endpoints to connect to, e.g. ['tcp/127.0.0.1:7447']."""
    listen: list[str] = field(default_factory=list)
    """Endpoints to listen on."""
    multicast_scouting: bool = False
    """Zenoh multicast scouting (off: explicit endpoints only)."""
    shared_memory: bool = False
    """Zenoh shared-memory transport between local processes (off when measuring)."""
    lease_ms: int = 3000
    """Transport lease: a silent peer is dropped, and its liveliness token vanishes, after this."""
    tls_ca: str | None = None
    """Secure mode: the CA certificate (PEM) every TLS peer must be signed by; None = plain TCP."""
    tls_cert: str | None = None
    """Secure mode: this process's certificate (PEM); ``{name}`` is replaced by its identity
    (``usv-<i>``, ``world``, ``router``)."""
    tls_key: str | None = None
    """Secure mode: this process's private key (PEM); ``{name}`` as for tls_cert."""
    revoked: list[str] = field(default_factory=list)
    """Secure mode: identities (certificate common names, e.g. a captured boat's ``usv-3`` and
    ``bridge-3``) the router lets do nothing, neither write nor read, whatever their certificate
    says; read when the router starts and again on SIGHUP (it reopens under the new list, the
    members reconnect)."""

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise ValueError(f"net.mode must be peer, client or router, got {self.mode!r}")
        if self.lease_ms < 100:
            raise ValueError("net.lease_ms must be >= 100")
        if any(not isinstance(r, str) or not r for r in self.revoked):
            raise ValueError("net.revoked must list certificate common names")


@dataclass
class BridgeConfig:
    """The MAVLink bridge of one vehicle (``usv-swarm bridge``)."""

    __pydantic_config__ = _STRICT

    origin_lat: float = -35.363261
    """Latitude of the centre of cell (0, 0) (default: ArduPilot SITL's home, Canberra)."""
    origin_lon: float = 149.165230
    """Longitude of the centre of cell (0, 0)."""
    cell_m: float = 10.0
    """Cell size, metres."""
    bearing_deg: float = 90.0
    """Direction of the grid's x axis, degrees clockwise from north."""
    acceptance_m: float = 5.0
    """The boat has reached its target cell within this distance of its centre: the step's pose
    goes out and the next cell is sent from there, so the boat does not slow down for every cell
    (half a cell: the boat is in the cell)."""
    arm: bool = True
    """Arm the autopilot after switching to GUIDED."""
    mode: str = "guided"
    """'guided': one SET_POSITION_TARGET_GLOBAL_INT per agent command; 'mission': upload the
    planned cells with the mission protocol and fly them in AUTO."""
    agent_silence_s: float = 5.0
    """Command HOLD when the agent has been silent this long after a new pose."""
    link_timeout_s: float = 3.0
    """The autopilot link counts as lost without a heartbeat for this long."""
    sysid: int = 0
    """Our (companion) system id; 0 = the autopilot's system id, as on a boat's own computer."""
    compid: int = 191
    """Our component id (MAV_COMP_ID_ONBOARD_COMPUTER)."""
    target_system: int = 0
    """The autopilot's system id (SYSID_THISMAV); 0 = vehicle index + 1."""
    lead_cells: int = 1
    """Steer for this many cells beyond the target cell along the heading (while they are in the
    area), so the boat passes through its cell at speed; 0 = steer for the cell itself."""
    ready_timeout_s: float = 120.0
    """Give up (exit 1) when no autopilot accepts the connection, sends a heartbeat or gets a
    position fix within this long (each wait its own)."""
    arm_timeout_s: float = 120.0
    """Give up (exit 1) when the autopilot has not armed and held its mode after this long."""
    retry_s: float = 2.0
    """Seconds between requests for a mode or for arming until the heartbeats show it held."""
    position_hz: float = 10.0
    """GLOBAL_POSITION_INT rate asked of the autopilot; every position goes out as a pose."""
    time_limit_s: float = 0.0
    """End the mission after this many seconds of search (0 = no limit; k_max always applies)."""
    end_mode: str = "HOLD"
    """The mode every boat is left in when the mission ends: HOLD or RTL."""
    fence: bool = True
    """Before arming, make the autopilot keep the area itself: its fence and its failsafe on the
    bridge's heartbeat (sim_bridge/mavlink/safety.py), read back; refuse to arm otherwise."""
    fence_buffer_m: float = 10.0
    """The autopilot's fence lies this far outside the area's edge (room for a turn at the edge
    cells; the autopilot stops FENCE_MARGIN, 2 m by default, short of its fence)."""
    fence_action: str = "HOLD"
    """What the autopilot does at its fence: HOLD or RTL."""
    failsafe_s: float = 5.0
    """The autopilot acts when the bridge's heartbeat has been silent this long (FS_GCS_TIMEOUT,
    in the autopilot's seconds: SITL at speedup S counts S of them in a wall second)."""
    failsafe_action: str = "HOLD"
    """What the autopilot does when the bridge falls silent: HOLD or RTL."""

    def __post_init__(self) -> None:
        if self.mode not in ("guided", "mission"):
            raise ValueError(f"bridge.mode must be guided or mission, got {self.mode!r}")
        for name in ("end_mode", "fence_action", "failsafe_action"):
            if getattr(self, name) not in ("HOLD", "RTL"):
                raise ValueError(f"bridge.{name} must be HOLD or RTL, got {getattr(self, name)!r}")
        if self.fence_buffer_m < 0:
            raise ValueError("bridge.fence_buffer_m must be >= 0")
        if not 2.0 <= self.failsafe_s <= 120.0:
            raise ValueError(
                f"bridge.failsafe_s must lie in [2, 120] (FS_GCS_TIMEOUT), got {self.failsafe_s}"
            )
        for name in (
            "cell_m",
            "acceptance_m",
            "agent_silence_s",
            "link_timeout_s",
            "ready_timeout_s",
            "arm_timeout_s",
            "retry_s",
            "position_hz",
        ):
            if getattr(self, name) <= 0:
                raise ValueError(f"bridge.{name} must be positive")
        if self.time_limit_s < 0:
            raise ValueError("bridge.time_limit_s must be >= 0")
        if self.lead_cells < 0:
            raise ValueError("bridge.lead_cells must be >= 0")
        if self.acceptance_m >= self.cell_m:
            raise ValueError("bridge.acceptance_m must be less than bridge.cell_m")


@dataclass
class SwarmConfig:
    """One mission of the swarm."""

    __pydantic_config__ = _STRICT

    mission: str = "demo"
    """Mission name: the key-expression namespace and the mission id in every message."""
    scenario: str = "small"
    """Named scenario of the simulated world (unless ``area`` is set)."""
    area: str = ""
    """A compiled chart area (``usv-swarm chart``; docs/missions.md): the mission is the chart's
    (its grid, boats and targets), and ``scenario`` is not used."""
    overrides: dict[str, Any] = field(default_factory=dict)
    """MissionConfig field overrides, e.g. {"fusion": "evidence", "k_max": 200}."""
    episode: int = 0
    """Episode index: seeds the world exactly as the simulator seeds that episode."""
    vehicles: int | None = None
    """Swarm size; None = the scenario's."""
    policy: str = "lawnmower"
    """Agent policy, a name of ``runtime.policies.base.POLICY_NAMES`` (ddqn, lawnmower, ...)."""
    model: str | None = None
    """ONNX model for the ddqn policy (default: the shipped models/ddqn.onnx)."""
    lockstep: bool = True
    """Agents wait for the maps of in-range neighbours of the same step before fusing."""
    step_timeout: float = 2.0
    """World: seconds to wait for the commands of a step; a silent vehicle holds position."""
    step_period: float = 0.0
    """World: at least this many seconds per step (0 = as fast as the agents answer; 0.5 = 2 Hz)."""
    start_timeout: float = 30.0
    """World: seconds to wait for all agents before starting with those alive."""
    map_wait: float = 1.0
    """Agent: seconds to wait for neighbours' maps within a step."""
    pose_max_age: float = 2.0
    """Agent, out of lock-step: a neighbour's map is fused while its latest pose, received at most
    this many seconds ago, lies within R_c (in lock-step: its pose of the same step). A bridge
    sends a pose for every autopilot position (``bridge.position_hz``, 10 Hz), so 2 s is some
    twenty missed poses, a neighbour out of radio range or lost; a boat at 2-3 m/s moves well
    under one 10 m cell in that time, so the range test on its last pose still holds."""
    keyframe_every: int = 25
    """Agent: steps between map keyframes (deltas in between)."""
    world_timeout: float = 10.0
    """Agent: after this long without hearing the world, say so and hold; rejoin when it is back
    (before the mission starts, the world's liveliness token counts: it waits up to
    start_timeout for the swarm)."""
    world_give_up: float = 0.0
    """Agent: exit (status 3) after this long without hearing the world; 0 = never, hold and
    wait for it."""
    out: str = "out/swarm"
    """World: folder for the episode log and results."""
    net: NetConfig = field(default_factory=NetConfig)
    """Zenoh settings."""
    bridge: BridgeConfig = field(default_factory=BridgeConfig)
    """MAVLink bridge settings."""

    def __post_init__(self) -> None:
        if isinstance(self.net, dict):
            self.net = _validate(NetConfig, self.net, "net")
        if isinstance(self.bridge, dict):
            self.bridge = _validate(BridgeConfig, self.bridge, "bridge")
        for name in ("step_timeout", "start_timeout", "map_wait", "world_timeout", "pose_max_age"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive")
        if self.world_give_up < 0:
            raise ValueError("world_give_up must be >= 0 (0 = never)")
        if self.keyframe_every < 1:
            raise ValueError("keyframe_every must be >= 1")
        if self.vehicles is not None and self.vehicles < 1:
            raise ValueError("vehicles must be >= 1")
        self.overrides = check_overrides(self.overrides)

    def mission_config(self) -> Any:
        from runtime.mission import chart_mission, scenario

        over = dict(self.overrides)
        if self.vehicles is not None:
            over["n_vehicles"] = self.vehicles
        return chart_mission(self.area, **over) if self.area else scenario(self.scenario, **over)

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=2)


def _names_at(cls: type, loc: tuple) -> list[str]:
    """The field names of the dataclass ``loc`` leads to inside ``cls`` (none past a leaf)."""
    for part in loc:
        hints = typing.get_type_hints(cls) if dataclasses.is_dataclass(cls) else {}
        cls = hints.get(str(part))
        if cls is None:
            return []
    return [f.name for f in dataclasses.fields(cls)] if dataclasses.is_dataclass(cls) else []


def _message(exc: ValidationError, where: str, cls: type | None = None) -> str:
    """One line for every problem pydantic found: the key's dotted path, what it expects."""
    parts = []
    for e in exc.errors():
        key = ".".join(str(p) for p in (where, *e["loc"]) if p != "")
        if e["type"] == "unexpected_keyword_argument":
            close = difflib.get_close_matches(
                str(e["loc"][-1]), _names_at(cls, e["loc"][:-1]) if cls else [], n=1
            )
            parts.append(f"{key}: unknown key" + (f" (did you mean {close[0]!r}?)" if close else ""))
        elif e["type"] == "value_error":
            msg = e["msg"].removeprefix("Value error, ")
            parts.append(f"{key}: {msg}" if key else msg)
        else:
            msg = e["msg"].replace("Input should be", "expected")
            parts.append(f"{key}: {msg}, got {e['input']!r}" if key else f"{msg}, got {e['input']!r}")
    return "; ".join(parts)


def _validate(cls: type, data: Any, where: str = "") -> Any:
    """``data`` (parsed JSON) as a ``cls``, or a ValueError of one line naming each bad key."""
    try:
        return TypeAdapter(cls).validate_json(json.dumps(data), strict=True)
    except ValidationError as exc:
        raise ValueError(_message(exc, where, cls)) from None


def check_overrides(overrides: Any) -> dict[str, Any]:
    """``overrides`` with every key a MissionConfig field and every value of that field's type
    (nested settings such as ``sensor`` as objects); a clear error naming the key otherwise."""
    from runtime.mission import MissionConfig

    if not isinstance(overrides, dict):
        raise ValueError(f"overrides: expected an object, got {overrides!r}")
    hints = typing.get_type_hints(MissionConfig)
    names = [f.name for f in dataclasses.fields(MissionConfig) if f.name != "name"]
    out = {}
    for key, value in overrides.items():
        if key not in names:
            close = difflib.get_close_matches(key, names, n=1)
            hint = (
                f" (did you mean {close[0]!r}?)" if close else f"; a MissionConfig field: {', '.join(names)}"
            )
            raise ValueError(f"overrides.{key}: unknown scenario field{hint}")
        if dataclasses.is_dataclass(value):  # already built (a caller in Python)
            out[key] = value
            continue
        out[key] = _validate(hints[key], value, f"overrides.{key}")
    return out


def load(path: str | Path) -> SwarmConfig:
    """Read and validate a swarm config file."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"config file not found: {p}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{p}: expected a JSON object of settings, got {type(data).__name__}")
    try:
        return _validate(SwarmConfig, data)
    except ValueError as exc:
        raise ValueError(f"{p}: {exc}") from None
