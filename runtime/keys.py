"""Key expressions: the one place they are made. Everything lives under ``usv/<mission>/``.

==============================  ======================================================
``usv/<m>/<v>/pose``            world -> all: vehicle v's cell and heading (POSE)
``usv/<m>/<v>/scan``            world -> v: the sonar returns of v's disc (SCAN)
``usv/<m>/<v>/cmd``             agent v -> world: the next heading + declared cells (CMD)
``usv/<m>/<v>/map``             agent v -> all: keyframe of v's map (MAP_KEY)
``usv/<m>/<v>/map/delta``       agent v -> all: changes since the previous message (MAP_DELTA)
``usv/<m>/<v>/map/latest``      agent v's queryable: its latest keyframe (late joiners)
``usv/<m>/<v>/copy/<u>``        agent v's queryable: its copy of u's evidence (recovery)
``usv/<m>/<v>/status``          agent v -> all: counters and state (STATUS, JSON)
``usv/<m>/<v>/bridge``          MAVLink bridge v -> all: link state and counters (STATUS, JSON)
``usv/<m>/world/status``        world -> all: mission status (STATUS, JSON)
``usv/<m>/alive/<v>``           liveliness token of agent v (``world`` for the world)
==============================  ======================================================
"""

from __future__ import annotations

import re

_SAFE = re.compile(r"^[A-Za-z0-9_\-]+$")


def _check(mission: str) -> str:
    if not _SAFE.match(mission):
        raise ValueError(f"mission name {mission!r} must be letters, digits, '_' or '-'")
    return mission


def vehicle_key(mission: str, vehicle: int | str, topic: str) -> str:
    """``usv/<mission>/<vehicle>/<topic>``; ``vehicle='*'`` for a wildcard."""
    return f"usv/{_check(mission)}/{vehicle}/{topic}"


def world_status(mission: str) -> str:
    return f"usv/{_check(mission)}/world/status"


def alive(mission: str, who: int | str = "*") -> str:
    return f"usv/{_check(mission)}/alive/{who}"


def about_vehicle(key: str) -> int | None:
    """The vehicle a message on ``key`` is about: ``<v>`` of ``usv/<m>/<v>/...``, ``<u>`` of a
    ``usv/<m>/<v>/copy/<u>`` reply; None for any other key."""
    parts = str(key).split("/")
    cand = parts[4] if len(parts) == 5 and parts[3] == "copy" else parts[2] if len(parts) > 3 else ""
    return int(cand) if cand.isdigit() else None


def parse_vehicle(key: str) -> int | None:
    """The vehicle number of a ``usv/<m>/<v>/...`` or ``usv/<m>/alive/<v>`` key, else None."""
    parts = str(key).split("/")
    cand = parts[3] if len(parts) > 3 and parts[2] == "alive" else parts[2] if len(parts) > 2 else ""
    return int(cand) if cand.isdigit() else None
