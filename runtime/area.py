"""A mission's area on the chart, compiled to the grid: which cells are water to search, and
where the grid lies on the Earth (docs/missions.md).

A chart mission (GeoJSON or a QGroundControl ``.plan``; ``sim_bridge.chart`` reads them with
shapely on the shore) compiles to one small JSON file that this module reads with numpy alone,
so a boat needs no geometry library: the grid's size, its cell size, the WGS84 position of the
centre of cell (0, 0), the bearing of its x axis, one string per row with ``.`` for water and
``#`` for everything else (land, piers, water outside the area), and the fence rings the autopilot
keeps (lat/lon), and the datums a search starts from. ``sim_bridge.mavlink.geo.Geo`` places the cells on the Earth from the same
origin, cell size and bearing.

Cells that are not water are charted obstacles: no target lies on one, no boat is sent to one,
the safety filter masks moves into them, and the completion test counts water cells only.
A rectangle mission (``MissionConfig.area`` empty) is all water.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

FORMAT = "usv-swarm-area/1"
"""The ``format`` field of a compiled area file."""


@dataclass(frozen=True)
class Datum:
    """A last known position or a survey's suspect contact: where a target is expected, as a
    Gaussian on the grid."""

    x: float
    """Grid x of its centre (cells; fractional)."""
    y: float
    """Grid y of its centre."""
    sigma: float
    """One standard deviation, cells."""
    weight: float = 1.0
    """Its share of the prior, relative to the other datums' and the area's ``background``."""


@dataclass(frozen=True)
class Area:
    """One compiled area."""

    width: int
    """Cells along x (the grid's bearing)."""
    height: int
    """Cells along y (90 degrees clockwise of x)."""
    cell_m: float
    """Cell side, metres."""
    origin_lat: float
    """Latitude of the centre of cell (0, 0)."""
    origin_lon: float
    """Longitude of the centre of cell (0, 0)."""
    bearing_deg: float
    """Direction of the grid's x axis, degrees clockwise from north."""
    rows: tuple[str, ...]
    """``height`` strings of ``width`` characters: ``.`` water to search, ``#`` not."""
    fence: tuple[tuple[tuple[float, float], ...], ...] = ()
    """The area's outer rings as (lat, lon) vertices: the autopilot's inclusion fence."""
    exclusions: tuple[tuple[tuple[float, float], ...], ...] = ()
    """Land and charted obstacles inside the area as (lat, lon) rings: exclusion fences."""
    name: str = "chart"
    """The mission's name: seeds its episodes."""
    datums: tuple[Datum, ...] = ()
    """What is known beforehand (none: a target is equally likely in every water cell)."""
    background: float = 0.0
    """With datums: the prior's share spread evenly over the water, relative to their weights
    (the chance that a target is nowhere near any datum)."""
    vehicles: int = 3
    """Boats the mission file plans for (a run may override it)."""
    targets: int = 2
    """Targets the mission expects (the simulator places this many; a run may override it)."""
    source: str = field(default="", compare=False)
    """The file it was compiled from (for messages)."""

    def __post_init__(self) -> None:
        if self.width < 4 or self.height < 4:
            raise ValueError(f"area must be at least 4 x 4 cells, got {self.width} x {self.height}")
        if len(self.rows) != self.height or any(len(r) != self.width for r in self.rows):
            raise ValueError(f"area rows must be {self.height} strings of {self.width} characters")
        if any(set(r) - {".", "#"} for r in self.rows):
            raise ValueError("area rows hold only '.' (water) and '#' (not searched)")
        if self.vehicles < 1 or self.targets < 1:
            raise ValueError("area vehicles and targets must be >= 1")
        if any(not (d.sigma > 0 and d.weight > 0) for d in self.datums) or self.background < 0:
            raise ValueError("a datum's sigma and weight must be positive, and background >= 0")
        if not self.cell_m > 0:
            raise ValueError(f"area cell_m must be positive, got {self.cell_m}")

    @functools.cached_property
    def water(self) -> np.ndarray:
        """(H, W) bool: the cells to search."""
        return np.array([[c == "." for c in r] for r in self.rows], dtype=bool).reshape(
            self.height, self.width
        )

    @property
    def cells(self) -> int:
        """Water cells: what the completion test counts."""
        return int(self.water.sum())

    def density(self) -> np.ndarray | None:
        """(H, W) float64: where a target is, summing to 1 over the water (the datums'
        Gaussians, each cut to the water and renormalised there, mixed with the background by
        weight); None without datums (uniform)."""
        if not self.datums:
            return None
        w = self.water.astype(np.float64)
        ys, xs = np.mgrid[0 : self.height, 0 : self.width]
        out = self.background * w / w.sum()
        for d in self.datums:
            g = np.exp(-0.5 * ((xs - d.x) ** 2 + (ys - d.y) ** 2) / d.sigma**2) * w
            if g.sum() > 0:
                out = out + d.weight * g / g.sum()
        return out / out.sum()

    def to_json(self) -> dict:
        """The compiled file's content."""
        return {
            "format": FORMAT,
            "name": self.name,
            "width": self.width,
            "height": self.height,
            "cell_m": self.cell_m,
            "origin_lat": self.origin_lat,
            "origin_lon": self.origin_lon,
            "bearing_deg": self.bearing_deg,
            "rows": list(self.rows),
            "fence": [[list(p) for p in ring] for ring in self.fence],
            "exclusions": [[list(p) for p in ring] for ring in self.exclusions],
            "datums": [vars(d) for d in self.datums],
            "background": self.background,
            "vehicles": self.vehicles,
            "targets": self.targets,
        }

    @classmethod
    def from_json(cls, doc: dict, source: str = "") -> Area:
        """An area from a compiled file's content; a clear error for a malformed one."""
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            raise ValueError(f"not a compiled area (format {FORMAT!r})")
        try:
            return cls(
                width=int(doc["width"]),
                height=int(doc["height"]),
                cell_m=float(doc["cell_m"]),
                origin_lat=float(doc["origin_lat"]),
                origin_lon=float(doc["origin_lon"]),
                bearing_deg=float(doc["bearing_deg"]),
                rows=tuple(str(r) for r in doc["rows"]),
                fence=tuple(tuple((float(a), float(b)) for a, b in ring) for ring in doc.get("fence", [])),
                exclusions=tuple(
                    tuple((float(a), float(b)) for a, b in ring) for ring in doc.get("exclusions", [])
                ),
                name=str(doc.get("name", "chart")),
                datums=tuple(Datum(**{k: float(v) for k, v in d.items()}) for d in doc.get("datums", [])),
                background=float(doc.get("background", 0.0)),
                vehicles=int(doc.get("vehicles", 3)),
                targets=int(doc.get("targets", 2)),
                source=source,
            )
        except (KeyError, TypeError) as e:
            raise ValueError(f"malformed area: {e}") from None


def save(area: Area, path: str | Path) -> None:
    """Write ``area`` as a compiled area file."""
    Path(path).write_text(json.dumps(area.to_json(), indent=1) + "\n")


def read_json(path: str | Path) -> object:
    """A mission file's JSON; a one-line error naming the file where it cannot be read."""
    try:
        return json.loads(Path(path).read_text())
    except OSError as e:
        raise ValueError(f"{path}: cannot read: {e.strerror}") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not JSON: {e.msg} (line {e.lineno})") from None


@functools.lru_cache(maxsize=16)
def load(path: str) -> Area:
    """The compiled area at ``path`` (cached: a mission reads it once); one-line errors."""
    doc = read_json(path)
    try:
        return Area.from_json(doc, source=str(path))
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
