"""Cells <-> WGS84 through pymap3d (a local East-North-Up frame at the mission origin).

The origin is the centre of cell (0, 0), the north-west corner cell. The grid's ``x`` axis
points along ``bearing_deg`` (degrees clockwise from true north; 90 = east, the default) and
``y`` ("south") along ``bearing_deg + 90``; cells are ``cell_m`` metres apart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pymap3d


@dataclass(frozen=True)
class Geo:
    """Where the mission grid lies on the Earth."""

    lat: float
    """Latitude of the centre of cell (0, 0), degrees."""
    lon: float
    """Longitude of the centre of cell (0, 0), degrees."""
    cell_m: float = 10.0
    """Cell size, metres."""
    bearing_deg: float = 90.0
    """Direction of the grid's x axis, degrees clockwise from true north."""
    alt: float = 0.0
    """Altitude of the frame, metres (sea level)."""

    def __post_init__(self) -> None:
        if not (-90 <= self.lat <= 90 and -180 <= self.lon <= 180):
            raise ValueError(f"origin ({self.lat}, {self.lon}) is not a latitude/longitude")
        if self.cell_m <= 0:
            raise ValueError("cell_m must be positive")

    def axes(self) -> tuple[np.ndarray, np.ndarray]:
        """Unit (east, north) vectors of the grid's x and y axes."""
        bearing = math.radians(self.bearing_deg)
        ex = np.array([math.sin(bearing), math.cos(bearing)])  # (east, north) of grid x
        ey = np.array([math.sin(bearing + math.pi / 2), math.cos(bearing + math.pi / 2)])  # grid y ("south")
        return ex, ey

    def to_latlon(self, x: float, y: float) -> tuple[float, float]:
        """WGS84 (lat, lon) of the point at grid coordinates (x, y) (cell centres are integers)."""
        ex, ey = self.axes()
        e, n = (x * ex + y * ey) * self.cell_m
        lat, lon, _ = pymap3d.enu2geodetic(e, n, 0.0, self.lat, self.lon, self.alt)
        return float(lat), float(lon)

    def to_grid(self, lat: float, lon: float) -> tuple[float, float]:
        """Continuous grid coordinates (x, y) of a WGS84 point."""
        e, n, _ = pymap3d.geodetic2enu(lat, lon, self.alt, self.lat, self.lon, self.alt)
        ex, ey = self.axes()
        v = np.array([e, n]) / self.cell_m
        return float(v @ ex), float(v @ ey)

    def to_cell(self, lat: float, lon: float) -> tuple[int, int]:
        """The cell a WGS84 point lies in."""
        x, y = self.to_grid(lat, lon)
        return round(x), round(y)

    def distance_m(self, lat: float, lon: float, x: float, y: float) -> float:
        """Horizontal distance, metres, from a WGS84 point to grid point (x, y)."""
        gx, gy = self.to_grid(lat, lon)
        return math.hypot(gx - x, gy - y) * self.cell_m

    def heading_of(self, course_deg: float) -> int:
        """The grid heading (0..7, 0 = +x, 2 = -y) nearest to a course over ground in degrees."""
        rel = math.radians(course_deg - self.bearing_deg)  # clockwise from grid +x
        ang = math.atan2(-math.sin(rel), math.cos(rel))  # counter-clockwise, with +y pointing "south"
        return round(ang / (math.pi / 4)) % 8


def mission_geo(bridge: Any, mc: Any) -> Geo:
    """Where a mission's grid lies: a chart area's own origin, cell size and bearing, else the
    bridge settings' (``BridgeConfig``)."""
    a = mc.chart
    if a is not None:
        return Geo(a.origin_lat, a.origin_lon, a.cell_m, a.bearing_deg)
    return Geo(bridge.origin_lat, bridge.origin_lon, bridge.cell_m, bridge.bearing_deg)
