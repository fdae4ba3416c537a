"""Chart missions: GeoJSON and .plan in, the compiled grid, the .plan out, a simulated search."""

import csv
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
import shapely
from shapely.geometry import Point, Polygon, shape

from runtime import area as areas
from runtime.mission import chart_mission, episode_seed
from runtime.policies import make_policy
from runtime.policies.lawnmower import vehicle_plan
from sim_bridge.batch import BatchCore
from sim_bridge.chart import area_file, compile_area, compile_file, plan_doc, read_geojson, read_plan
from sim_bridge.mavlink.geo import Geo, mission_geo
from sim_bridge.mavlink.safety import area_polygon

BAY = Path(__file__).resolve().parents[2] / "examples" / "bay.geojson"


def polygons(path: Path) -> tuple[list[Polygon], list[Polygon]]:
    """The area and land polygons (lon, lat), read with shapely alone, not our reader."""
    doc = json.loads(path.read_text())
    area = [shape(f["geometry"]) for f in doc["features"] if f["properties"]["role"] == "area"]
    land = [shape(f["geometry"]) for f in doc["features"] if f["properties"]["role"] == "land"]
    return area, land


@pytest.fixture(scope="module")
def bay() -> areas.Area:
    return compile_file(BAY)


def centres(a: areas.Area, water: bool) -> list[tuple[float, float]]:
    geo = Geo(a.origin_lat, a.origin_lon, a.cell_m, a.bearing_deg)
    ys, xs = np.nonzero(a.water == water)
    return [geo.to_latlon(x, y) for x, y in zip(xs, ys, strict=True)]


def test_bay_water_cells_lie_in_the_area_and_off_the_land(bay):
    area, land = polygons(BAY)
    region = shapely.union_all(area)
    ground = shapely.union_all(land)
    assert bay.cell_m == 20 and bay.name == "bay" and bay.vehicles == 3
    for lat, lon in centres(bay, True):
        p = Point(lon, lat)
        assert region.contains(p), (lat, lon)
        assert not ground.contains(p), (lat, lon)
    # the water cells cover the water: their area within 10 % of the polygons' (in metres,
    # by the cells' own count against the polygon's area on a local projection)
    lon0, lat0 = region.centroid.x, region.centroid.y
    k = np.array([111_320 * np.cos(np.radians(lat0)), 110_574.0])
    metres = shapely.transform(region.difference(ground), lambda c: (c - [lon0, lat0]) * k)
    assert bay.cells * bay.cell_m**2 == pytest.approx(metres.area, rel=0.10)


def test_bay_grid_runs_its_lanes_along_the_long_side_and_blocks_island_and_pier(bay):
    assert bay.height > bay.width  # y, the lanes' direction, is the long side
    area, land = polygons(BAY)
    geo = Geo(bay.origin_lat, bay.origin_lon, bay.cell_m, bay.bearing_deg)
    for poly in land:
        inside = shapely.intersection(poly, shapely.union_all(area))
        c = inside.representative_point()
        x, y = geo.to_cell(c.y, c.x)
        assert not bay.water[y, x]  # the island's and the pier's cells are not water
    # the fences: the area's ring as the inclusion fence, the island and the pier as exclusions
    assert len(bay.fence) == 1 and len(bay.exclusions) == 2


def test_compiled_area_round_trips_through_its_file(bay, tmp_path):
    p = tmp_path / "bay.area.json"
    areas.save(bay, p)
    back = areas.load(str(p))
    assert back == bay
    assert (back.water == bay.water).all()
    assert area_file(p, tmp_path / "x") == str(p.resolve())  # a compiled area is used as it is


def test_plan_export_has_qgc_fields_keeps_waypoints_on_water_and_round_trips(bay, tmp_path):
    mc = chart_mission(str(_saved(bay, tmp_path)))
    n, shape_ = mc.n_vehicles, (mc.width, mc.height)
    area, land = polygons(BAY)
    region, ground = shapely.union_all(area), shapely.union_all(land)
    for v in range(n):
        lanes = vehicle_plan(v, n, ((2 * v + 1) * mc.width // (2 * n), 0), {}, shape_, 7, mc.water)
        doc = json.loads(json.dumps(plan_doc(bay, lanes)))
        assert {"fileType", "geoFence", "mission", "rallyPoints", "version"} <= doc.keys()
        assert doc["fileType"] == "Plan" and doc["mission"]["items"]
        for it in doc["mission"]["items"]:
            assert it["command"] == 16 and it["type"] == "SimpleItem"
            lat, lon = it["params"][4:6]
            assert region.contains(Point(lon, lat)) and not ground.contains(Point(lon, lat))
        fences = doc["geoFence"]["polygons"]
        assert [f["inclusion"] for f in fences] == [True, False, False]
        # the plan's fences compile back to the same grid
        again = compile_area(*read_plan(doc), cell_m=bay.cell_m)
        assert (again.width, again.height) == (bay.width, bay.height)
        assert (again.water != bay.water).mean() < 0.005


def _saved(a: areas.Area, d: Path) -> Path:
    p = d / f"{a.name}.area.json"
    areas.save(a, p)
    return p


@pytest.mark.parametrize(
    ("doc", "words"),
    [
        ({"type": "Feature"}, "FeatureCollection"),
        ({"type": "FeatureCollection", "features": []}, "no feature has role 'area'"),
        (
            {
                "type": "FeatureCollection",
                "features": [{"type": "Feature", "properties": {"role": "sea"}, "geometry": None}],
            },
            "bad geometry",
        ),
        (
            {
                "type": "FeatureCollection",
                "features": [
                    {
                        "type": "Feature",
                        "properties": {"role": "area"},
                        "geometry": {"type": "LineString", "coordinates": [[0, 0], [1, 1]]},
                    }
                ],
            },
            "Polygon or MultiPolygon",
        ),
    ],
)
def test_bad_mission_files_fail_with_one_line(tmp_path, doc, words):
    with pytest.raises(ValueError, match=words):
        read_geojson(doc)
    p = tmp_path / "bad.geojson"
    p.write_text(json.dumps(doc))
    r = subprocess.run(
        [sys.executable, "-m", "usv_swarm", "chart", str(p)], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "bad.geojson" in r.stderr


def test_bad_compiled_area_is_refused(tmp_path):
    p = tmp_path / "a.area.json"
    p.write_text(json.dumps({"format": areas.FORMAT, "width": 5, "height": 4, "rows": ["....."]}))
    with pytest.raises(ValueError, match=r"a\.area\.json"):
        areas.load(str(p))


def small_chart(tmp_path: Path) -> Path:
    """A 400 m x 300 m lagoon with an island across the middle, 20 m cells (20 x 15)."""
    geo = Geo(-35.0, 150.0, 1.0, 90.0)

    def ring(points):
        return [list(reversed(geo.to_latlon(e, -n))) for e, n in points]

    doc = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"role": "area", "name": "lagoon", "cell_m": 20, "vehicles": 2, "targets": 2},
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [ring([(0, 0), (300, 0), (300, 400), (0, 400)])],
                },
            },
            {
                "type": "Feature",
                "properties": {"role": "land"},
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [ring([(60, 180), (300, 180), (300, 220), (60, 220)])],
                },
            },
        ],
    }
    src = tmp_path / "lagoon.geojson"
    src.write_text(json.dumps(doc))
    return Path(area_file(src, tmp_path))


def test_simulated_search_of_a_chart_stays_on_water_and_ends_by_the_field_rule(tmp_path):
    mc = chart_mission(str(small_chart(tmp_path)), protocol="field", k_max=600)
    land = ~mc.water
    assert land.any() and mc.cells == int(mc.water.sum())
    pol = make_policy("finish")
    core = BatchCore(mc, 2)
    core.reset([episode_seed(mc.name, e) for e in (0, 1)], index=range(2))
    assert not land[core.targets[..., 1], core.targets[..., 0]].any()
    seen = np.zeros_like(land)
    while not core.done.all():
        core.step(pol.act(core.situation()).reshape(core.B, core.N))
        x, y = core.pos[..., 0], core.pos[..., 1]
        assert not land[y, x].any()  # no boat ever on the island
        seen[y, x] = True
    out = core.outcomes()
    assert out["complete"].all() and out["field_success"].all()
    # both sides of the island were searched: boats went around it
    rows = np.flatnonzero(land.any(axis=1))
    assert seen[: rows.min()].any() and seen[rows.max() + 1 :].any()


def test_a_chart_missions_autopilot_fence_is_its_polygon_widened(bay, tmp_path):
    mc = chart_mission(str(_saved(bay, tmp_path)))
    geo = mission_geo(None, mc)  # the chart's own origin, cell and bearing, not the bridge's
    assert (geo.lat, geo.bearing_deg) == (bay.origin_lat, bay.bearing_deg)
    fence = Polygon([(lon / 1e7, lat / 1e7) for lat, lon in area_polygon(geo, mc, 10.0)])
    area, _ = polygons(BAY)
    assert fence.contains(area[0])  # widened: the whole area inside it
    assert fence.area < area[0].area * 1.05  # by about 10 m, not a rectangle around it
    for lat, lon in centres(bay, True):
        assert fence.contains(Point(lon, lat))


def test_swarm_of_processes_searches_the_bay_as_the_simulator_does(tmp_path):
    """World and agents as real processes over Zenoh on the bundled chart mission: the same
    episode, step for step, as the in-process simulator (both read the same compiled area), and
    its report names exactly the true targets."""
    src = BAY
    out = tmp_path / "run"
    r = subprocess.run(
        [
            *(sys.executable, "-m", "usv_swarm", "swarm", "--mission", str(src), "--policy", "finish"),
            *("--seed", "0", "--out", str(out), "--json", str(tmp_path / "res.json")),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads((tmp_path / "res.json").read_text())
    mc = chart_mission(str(out / "bay.area.json"), protocol="field")
    core = BatchCore(mc, 1)
    core.reset([episode_seed(mc.name, 0)], index=range(1))
    pol = make_policy("finish")
    while not core.done.all():
        core.step(pol.act(core.situation()).reshape(core.B, core.N))
    assert res["field_success"] and res["field_time"] == int(core.outcomes()["field_time"][0])

    # the report, read back with shapely and the csv module: the contacts are the targets
    r = subprocess.run(
        [sys.executable, "-m", "usv_swarm", "report", str(out)], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "contacts.geojson").read_text())
    kinds = [f["properties"]["kind"] for f in doc["features"]]
    assert kinds.count("track") == mc.n_vehicles and kinds.count("cleared") == 1
    geo = mission_geo(None, mc)
    truth = {tuple(c) for c in json.loads((out / "episode.json").read_text())["targets"]}
    found = set()
    for f in doc["features"]:
        g = shape(f["geometry"])
        assert g.is_valid
        if f["properties"]["kind"] == "contact":
            x, y = geo.to_cell(g.y, g.x)
            found.add((x, y))
            assert f["properties"]["probability"] > 0.99 and f["properties"]["looks"] >= 5
            assert f["properties"]["boats"]
    assert found == truth
    with (out / "contacts.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert {(int(r["x"]), int(r["y"])) for r in rows} == truth


def test_the_bay_datum_is_the_prior_the_simulator_draws_targets_from(bay):
    assert len(bay.datums) == 1 and bay.background == pytest.approx(0.1)
    d = bay.density()
    assert d.sum() == pytest.approx(1.0) and (d[~bay.water] == 0).all()
    dat = bay.datums[0]
    y, x = np.unravel_index(np.argmax(d), d.shape)
    assert abs(x - dat.x) <= 1.5 and abs(y - dat.y) <= 1.5
    # the datum lies where the file put it: its lat/lon back through the grid
    doc = json.loads(BAY.read_text())
    lon, lat = next(f for f in doc["features"] if f["properties"]["role"] == "datum")["geometry"][
        "coordinates"
    ]
    gx, gy = Geo(bay.origin_lat, bay.origin_lon, bay.cell_m, bay.bearing_deg).to_grid(lat, lon)
    # within a metre: the grid is fitted in an ENU frame at the area's centre, Geo works in one at
    # cell (0, 0), and the two tangent planes part by centimetres over 2 km
    assert (gx, gy) == pytest.approx((dat.x, dat.y), abs=0.05)
    assert dat.sigma == pytest.approx(150 / 20)
    # targets drawn from it: most within two sigma of the datum, where uniform draws put ~11 %
    from sim_bridge.world_model import sample_world

    mc = chart_mission(str(_saved(bay, Path(tempfile.mkdtemp()))))
    rng = np.random.default_rng(0)
    tg = np.concatenate([sample_world(mc, rng).targets for _ in range(200)])
    near = np.hypot(tg[:, 0] - dat.x, tg[:, 1] - dat.y) <= 2 * dat.sigma
    assert near.mean() > 0.6
    assert mc.water[tg[:, 1], tg[:, 0]].all()


def test_the_probability_ordered_sweep_finds_the_datum_targets_sooner(bay, tmp_path):
    mc = chart_mission(str(_saved(bay, tmp_path)), protocol="paper", k_max=400)
    times = {}
    for policy in ("probsweep", "lawnmower"):
        core = BatchCore(mc, 4)
        core.reset([episode_seed(mc.name, e) for e in range(4)], index=range(4))
        pol = make_policy(policy)
        while not core.done.all():
            core.step(pol.act(core.situation()).reshape(core.B, core.N))
        times[policy] = core.outcomes()["search_time"]
    assert times["probsweep"].mean() < times["lawnmower"].mean()


def test_bad_datums_are_refused():
    base = json.loads(BAY.read_text())
    for props, geom, words in [
        ({"role": "datum"}, {"type": "Point", "coordinates": [150.75, -35.09]}, "sigma_m"),
        (
            {"role": "datum", "sigma_m": 100},
            {"type": "Polygon", "coordinates": [[[0, 0], [1, 0], [1, 1], [0, 0]]]},
            "Point",
        ),
        ({"role": "datum", "sigma_m": -5}, {"type": "Point", "coordinates": [150.75, -35.09]}, "positive"),
    ]:
        doc = {
            **base,
            "features": [*base["features"], {"type": "Feature", "properties": props, "geometry": geom}],
        }
        with pytest.raises(ValueError, match=words):
            read_geojson(doc)


def test_an_invalid_or_tiny_area_is_refused():
    bow = {  # a self-intersecting ring
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"role": "area"},
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [
                        [[150.0, -35.0], [150.01, -35.01], [150.01, -35.0], [150.0, -35.01], [150.0, -35.0]]
                    ],
                },
            }
        ],
    }
    with pytest.raises(ValueError, match="invalid"):
        compile_area(*read_geojson(bow))
    tiny = json.loads(json.dumps(bow))
    tiny["features"][0]["geometry"]["coordinates"] = [
        [[150.0, -35.0], [150.0002, -35.0], [150.0002, -35.0002], [150.0, -35.0002], [150.0, -35.0]]
    ]
    with pytest.raises(ValueError, match="no water cell"):
        compile_area(*read_geojson(tiny), cell_m=50.0)
    # water, but too little of it for the boats and the targets
    with pytest.raises(ValueError, match="too many targets and vehicles"):
        chart_mission_of(compile_area(*read_geojson(tiny), cell_m=5.0))


def chart_mission_of(a: areas.Area):
    d = Path(tempfile.mkdtemp())
    return chart_mission(str(_saved(a, d)))
