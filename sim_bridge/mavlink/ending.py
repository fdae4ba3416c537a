"""When a mission without a simulated world is over, decided from the swarm's scans alone.

Each bridge keeps the station map of the field protocol (docs/model.md, "Protocols") (``runtime.stationmap.Station``)
from every vehicle's scans (``usv/<m>/*/scan``: its own boat's and the others', each step's
scan once however often its source repeats it), the same map the
simulated world ends a field-protocol mission on. The mission is over at the first of

* ``field rule``: the completion test holds on that map (:mod:`runtime.completion`: P(a declared
  cell is empty) <= ``max_false`` and P(an undeclared target remains) <= ``max_missed``);
* ``k_max``: this bridge's boat has made the mission's ``k_max`` steps;
* ``time limit``: ``bridge.time_limit_s`` wall seconds since the bridge published its first pose
  (0 = none).

Uses only beliefs (scans the agents hear too), never ground truth. The bridge that sees the end
first says so on its own status key (``usv/<m>/<v>/bridge``, ``state: done``: a bridge's
identity writes nothing else, ``runtime.codec.mission_end``); the agents, the station and the
other bridges end on that, and every bridge leaves its boat in ``bridge.end_mode``.
"""

from __future__ import annotations

import numpy as np

from runtime.mission import MissionConfig
from runtime.observe import disc_cells
from runtime.stationmap import Station


class MissionEnd:
    """The end rule of one mission, fed with scans."""

    def __init__(self, mc: MissionConfig, time_limit_s: float) -> None:
        self.w, self.h, self.k_max = mc.width, mc.height, mc.k_max
        self.station = Station(1, mc.water, mc.sensor, mc.completion, mc.completion.prior_map)
        self.dy, self.dx = disc_cells(mc.obs.r_s)
        self.time_limit_s = time_limit_s
        self.taken: set[tuple[int, int]] = set()  # (vehicle, step) of every scan in the map

    @property
    def scans(self) -> int:
        """Scans in the map (each vehicle's step once)."""
        return len(self.taken)

    def add(self, vehicle: int, step: int, x: int, y: int, z: np.ndarray) -> None:
        """Vehicle ``vehicle``'s scan of ``step`` at cell (x, y): ``z`` over the sensing disc
        (``disc_cells`` order); a repeat of a scan already in the map is left out."""
        if len(z) != len(self.dx) or (vehicle, step) in self.taken:
            return
        self.taken.add((vehicle, step))
        xs, ys = x + self.dx, y + self.dy
        inside = (xs >= 0) & (xs < self.w) & (ys >= 0) & (ys < self.h)
        self.station.add_scan(ys * self.w + xs, z, inside)

    def completion(self) -> dict:
        """The completion test's state: stated and achieved error probabilities, open cells."""
        return self.station.status(0)

    def reason(self, step: int, elapsed_s: float) -> str | None:
        """Why the mission is over, or None while it goes on."""
        if self.station.complete(0):  # after at least one scan
            return "field rule"
        if step >= self.k_max:
            return "k_max"
        if self.time_limit_s > 0 and elapsed_s >= self.time_limit_s:
            return "time limit"
        return None
