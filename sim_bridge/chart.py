"""Chart missions in and out: GeoJSON and QGroundControl ``.plan`` to a compiled area
(``runtime.area``), and the area with each boat's lanes back to ``.plan`` (docs/missions.md).

Reading. A GeoJSON FeatureCollection in WGS84 (lon, lat) holds one feature with ``"role":
"area"`` (a Polygon or MultiPolygon: the water to search; its holes are land) and any number
with ``"role": "land"`` (islands, piers, charted obstacles: Polygons or MultiPolygons) or
``"role": "datum"`` (a Point with ``sigma_m``, one standard deviation in metres, and an
optional relative ``weight``: a last known position, a suspect contact). The
area feature's properties may set ``name``, ``cell_m`` (default 20), ``vehicles``,
``targets`` and ``background`` (with datums: the prior's share spread evenly over the water,
relative to the datums' weights; default ``DATUM_BACKGROUND``). A ``.plan`` gives the area as its inclusion fence polygons (or, without one, the
polygon of its first survey item) and land as its exclusion polygons.

The grid. Everything is projected to a local East-North-Up frame at the area's centre
(pymap3d). The grid's y axis, along which the lawnmower's lanes run, is the long side of the
area's minimum rotated rectangle (shapely), so lanes are long and turns few; x is 90 degrees
counter-clockwise of it (``bearing_deg``, clockwise from north, as ``Geo`` reads it), and the
grid just covers the rectangle. A cell is water when its centre lies in the area and its whole
square is clear of land: a boat sent from cell centre to cell centre never crosses a pier
thinner than a cell.

Writing. One ``.plan`` per boat: the area's inclusion fence, the land as exclusion fences,
the boat's lawnmower plan as waypoints (MAV_CMD_NAV_WAYPOINT at the surface), no rally points:
the fields QGroundControl's plan format has (fileType, geoFence, mission, rallyPoints).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pymap3d
import shapely
from shapely import affinity
from shapely.geometry import MultiPolygon, Polygon, shape

from runtime.area import FORMAT, Area, Datum, read_json, save
from sim_bridge.mavlink.geo import Geo

DEFAULT_CELL_M = 20.0
"""Cell side when the mission file does not say (metres)."""
DATUM_BACKGROUND = 0.1
"""With datums and no ``background`` given: a tenth of the prior spread evenly over the water
(a target may lie far from every datum; a search that trusted them fully would never look)."""
NAV_WAYPOINT = 16
"""MAV_CMD_NAV_WAYPOINT."""
FRAME_GLOBAL_RELATIVE_ALT = 3
"""MAV_FRAME_GLOBAL_RELATIVE_ALT: a surface waypoint at altitude 0."""
MAV_TYPE_SURFACE_BOAT = 11
FIRMWARE_ARDUPILOT = 3


def _polygons(geom: object, what: str) -> list[Polygon]:
    if isinstance(geom, Polygon):
        return [geom]
    if isinstance(geom, MultiPolygon):
        return list(geom.geoms)
    raise ValueError(f"{what} must be a Polygon or MultiPolygon, got {getattr(geom, 'geom_type', geom)}")


def read_geojson(doc: dict) -> tuple[list[Polygon], list[Polygon], dict]:
    """(area polygons, land polygons, the area's properties) in (lon, lat), from GeoJSON."""
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection":
        raise ValueError("a chart mission is a GeoJSON FeatureCollection")
    area, land, datums, props = [], [], [], None
    for i, f in enumerate(doc.get("features", [])):
        role = (f.get("properties") or {}).get("role")
        try:
            geom = shape(f["geometry"])
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise ValueError(f"feature {i}: bad geometry ({e})") from None
        if role == "area":
            if props is not None:
                raise ValueError("more than one feature has role 'area'")
            area, props = _polygons(geom, f"feature {i} (area)"), dict(f["properties"])
        elif role == "land":
            land += _polygons(geom, f"feature {i} (land)")
        elif role == "datum":
            datums.append(_datum(geom, f["properties"], i))
        else:
            raise ValueError(f"feature {i}: role must be 'area', 'land' or 'datum', got {role!r}")
    if props is None:
        raise ValueError("no feature has role 'area'")
    return area, land, {**props, "datums": datums}


def _datum(geom: object, props: dict, i: int) -> dict:
    if geom.geom_type != "Point":
        raise ValueError(f"feature {i} (datum) must be a Point, got {geom.geom_type}")
    try:
        sigma, weight = float(props["sigma_m"]), float(props.get("weight", 1.0))
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"feature {i} (datum) needs a numeric sigma_m (metres, one sigma)") from None
    if not (sigma > 0 and weight > 0):
        raise ValueError(f"feature {i} (datum): sigma_m and weight must be positive")
    return {"lon": geom.x, "lat": geom.y, "sigma_m": sigma, "weight": weight}


def read_plan(doc: dict) -> tuple[list[Polygon], list[Polygon], dict]:
    """(area polygons, land polygons, properties) in (lon, lat), from a QGroundControl plan."""
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise ValueError("not a QGroundControl plan (fileType 'Plan')")

    def ring(points: list) -> Polygon:
        try:
            poly = Polygon([(float(lon), float(lat)) for lat, lon, *_ in points])
        except (TypeError, ValueError) as e:
            raise ValueError(f"bad polygon vertex ({e})") from None
        if len(points) < 3:
            raise ValueError("a fence polygon needs at least 3 vertices")
        return poly

    fences = (doc.get("geoFence") or {}).get("polygons") or []
    area = [ring(f["polygon"]) for f in fences if f.get("inclusion", True)]
    land = [ring(f["polygon"]) for f in fences if not f.get("inclusion", True)]
    if not area:
        surveys = [it for it in (doc.get("mission") or {}).get("items", []) if it.get("polygon")]
        if not surveys:
            raise ValueError("the plan has no inclusion fence and no survey polygon")
        area = [ring(surveys[0]["polygon"])]
    return area, land, {}


def read_mission(path: str | Path) -> tuple[list[Polygon], list[Polygon], dict]:
    """A mission file's polygons (``.geojson``/``.json`` GeoJSON, or ``.plan``); one-line errors."""
    doc = read_json(path)
    try:
        return read_plan(doc) if Path(path).suffix == ".plan" else read_geojson(doc)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None


def _to_enu(polys: list[Polygon], lat0: float, lon0: float) -> list[Polygon]:
    def f(coords: np.ndarray) -> np.ndarray:
        e, n, _ = pymap3d.geodetic2enu(coords[:, 1], coords[:, 0], 0.0, lat0, lon0, 0.0)
        return np.stack([e, n], axis=-1)

    return [shapely.transform(p, f) for p in polys]


def compile_area(
    area: list[Polygon],
    land: list[Polygon],
    props: dict,
    cell_m: float | None = None,
    name: str | None = None,
) -> Area:
    """The compiled grid of a mission's polygons (lon, lat)."""
    cell = float(cell_m if cell_m is not None else props.get("cell_m", DEFAULT_CELL_M))
    if not cell > 0:
        raise ValueError(f"cell_m must be positive, got {cell}")
    lon0, lat0 = np.mean(np.vstack([np.asarray(p.exterior.coords) for p in area]), axis=0)
    a_enu = shapely.union_all(_to_enu(area, lat0, lon0))
    land_enu = shapely.union_all(_to_enu(land, lat0, lon0)) if land else Polygon()
    if a_enu.is_empty or not a_enu.is_valid:
        raise ValueError("the area polygon is empty or invalid (self-intersecting?)")
    rect = np.asarray(a_enu.minimum_rotated_rectangle.exterior.coords)[:4]
    edges = np.diff(np.vstack([rect, rect[:1]]), axis=0)
    long = edges[np.argmax(np.hypot(edges[:, 0], edges[:, 1]))]
    y_bearing = math.degrees(math.atan2(long[0], long[1])) % 180.0  # the lanes' direction
    bearing = (y_bearing - 90.0) % 360.0  # x is 90 degrees counter-clockwise of y
    # grid frame: u along x, v along y; rotate the ENU plane so x -> +u, y -> +v
    ex, ey = Geo(lat0, lon0, 1.0, bearing).axes()
    m = [ex[0], ex[1], ey[0], ey[1], 0.0, 0.0]  # u = e ex_e + n ex_n, v = e ey_e + n ey_n

    def to_grid(g: object) -> object:
        return affinity.affine_transform(g, m)

    ag, lg = to_grid(a_enu), to_grid(land_enu)
    u0, v0, u1, v1 = ag.bounds
    width, height = max(4, math.ceil((u1 - u0) / cell)), max(4, math.ceil((v1 - v0) / cell))
    xs, ys = np.meshgrid(np.arange(width), np.arange(height))
    cu, cv = u0 + (xs + 0.5) * cell, v0 + (ys + 0.5) * cell
    centre_in = shapely.contains_xy(ag, cu, cv)
    boxes = shapely.box(cu - cell / 2, cv - cell / 2, cu + cell / 2, cv + cell / 2)
    on_land = shapely.intersects(lg, boxes) if not lg.is_empty else np.zeros_like(centre_in)
    water = centre_in & ~on_land
    if not water.any():
        raise ValueError(f"the area holds no water cell at {cell:g} m cells")
    # the centre of cell (0, 0) back to WGS84
    uc, vc = u0 + 0.5 * cell, v0 + 0.5 * cell
    east, north = uc * ex[0] + vc * ey[0], uc * ex[1] + vc * ey[1]
    olat, olon, _ = pymap3d.enu2geodetic(east, north, 0.0, lat0, lon0, 0.0)
    holes = [Polygon(h) for p in area for h in p.interiors]
    datums = []
    for d in props.get("datums", []):
        e, n, _ = pymap3d.geodetic2enu(d["lat"], d["lon"], 0.0, lat0, lon0, 0.0)
        u, v = e * ex[0] + n * ex[1], e * ey[0] + n * ey[1]
        datums.append(
            Datum(
                float((u - u0) / cell - 0.5), float((v - v0) / cell - 0.5), d["sigma_m"] / cell, d["weight"]
            )
        )
    return Area(
        width=width,
        height=height,
        cell_m=cell,
        origin_lat=float(olat),
        origin_lon=float(olon),
        bearing_deg=bearing,
        rows=tuple("".join("." if w else "#" for w in row) for row in water),
        fence=tuple(_latlon_ring(p) for p in area),
        exclusions=tuple(_latlon_ring(p) for p in [*land, *holes]),
        datums=tuple(datums),
        background=float(props.get("background", DATUM_BACKGROUND if datums else 0.0)),
        name=str(name or props.get("name", "chart")),
        vehicles=int(props.get("vehicles", 3)),
        targets=int(props.get("targets", 2)),
    )


def _latlon_ring(p: Polygon) -> tuple[tuple[float, float], ...]:
    coords = list(p.exterior.coords)
    if coords and coords[0] == coords[-1]:
        coords = coords[:-1]
    return tuple((float(lat), float(lon)) for lon, lat in coords)


def compile_file(path: str | Path, cell_m: float | None = None) -> Area:
    """The compiled area of a mission file; one-line errors name the file."""
    area, land, props = read_mission(path)
    try:
        return compile_area(area, land, props, cell_m, name=props.get("name") or Path(path).stem)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None


def plan_doc(a: Area, waypoints: list[tuple[int, int]]) -> dict:
    """A QGroundControl plan: ``a``'s fences and ``waypoints`` (cells) as surface waypoints."""
    geo = Geo(a.origin_lat, a.origin_lon, a.cell_m, a.bearing_deg)
    items = []
    for i, (x, y) in enumerate(waypoints):
        lat, lon = geo.to_latlon(x, y)
        items.append(
            {
                "type": "SimpleItem",
                "autoContinue": True,
                "command": NAV_WAYPOINT,
                "doJumpId": i + 1,
                "frame": FRAME_GLOBAL_RELATIVE_ALT,
                "params": [0, 0, 0, None, lat, lon, 0],
                "Altitude": 0,
                "AltitudeMode": 1,
                "AMSLAltAboveTerrain": None,
            }
        )
    home = [*geo.to_latlon(*waypoints[0]), 0] if waypoints else [a.origin_lat, a.origin_lon, 0]
    fence = [{"inclusion": True, "polygon": [list(p) for p in r], "version": 1} for r in a.fence]
    fence += [{"inclusion": False, "polygon": [list(p) for p in r], "version": 1} for r in a.exclusions]
    return {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": fence, "version": 2},
        "groundStation": "QGroundControl",
        "mission": {
            "cruiseSpeed": 3,
            "firmwareType": FIRMWARE_ARDUPILOT,
            "globalPlanAltitudeMode": 1,
            "hoverSpeed": 3,
            "items": items,
            "plannedHomePosition": home,
            "vehicleType": MAV_TYPE_SURFACE_BOAT,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }


def area_file(mission: str | Path, out_dir: str | Path, cell_m: float | None = None) -> str:
    """The compiled area of a mission file, as a path: a compiled area as it is, a GeoJSON or
    ``.plan`` compiled into ``out_dir`` (``<stem>.area.json``, absolute, so every process of a
    swarm reads the same file)."""
    p = Path(mission)
    doc = read_json(p)
    if isinstance(doc, dict) and doc.get("format") == FORMAT:
        return str(p.resolve())
    a = compile_file(p, cell_m)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    target = (out / f"{p.stem}.area.json").resolve()
    save(a, target)
    return str(target)
