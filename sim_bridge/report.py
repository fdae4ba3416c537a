"""A mission's results as a GIS reads them: ``usv-swarm report RUN_DIR`` (docs/missions.md).

From a run folder (``world.json``, the swarm's config, and ``episode.json``, the world's log)
it writes

* ``contacts.geojson``: a FeatureCollection (RFC 7946, lon/lat) of the declared contacts as
  Points (properties: cell, probability of a target under the mission's prior, looks, the boats
  that looked), the area *cleared* at the mission's confidence (the cells the completion test
  clears, as one MultiPolygon of their squares) and every boat's track (a LineString of its
  cells, step by step);
* ``contacts.csv``: one row per contact (id, lat, lon, x, y, probability, looks, boats).

A contact's looks are the (boat, step) pairs whose sensing disc held it: every step after the
start a boat scans every cell within ``R_s`` of its own (docs/protocol.md, "Sensors"), so the
tracks say who looked and how often. Nothing here uses the world's ground truth.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import mapping

from runtime.completion import posterior
from runtime.swarm_config import SwarmConfig, load
from sim_bridge.mavlink.geo import mission_geo


def read_run(run: Path) -> tuple[SwarmConfig, dict]:
    """The swarm config and the episode log of a run folder; one-line errors."""
    if not (run / "world.json").is_file():
        raise ValueError(f"{run}: not a run folder (no world.json)")
    cfg = load(run / "world.json")
    try:
        log = json.loads((run / "episode.json").read_text())
    except OSError as e:
        raise ValueError(f"{run}: not a run folder ({e.filename}: {e.strerror})") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{run}: episode.json is not JSON ({e.msg})") from None
    if not {"outcome", "trajectories", "station_belief"} <= log.keys():
        raise ValueError(f"{run}: episode.json lacks outcome, trajectories or station_belief")
    return cfg, log


def report(run: Path) -> tuple[dict, list[dict]]:
    """(the GeoJSON FeatureCollection, the contacts' CSV rows) of a run folder."""
    cfg, log = read_run(run)
    mc = cfg.mission_config()
    geo = mission_geo(cfg.bridge, mc)
    test = mc.completion
    t = np.asarray(log["station_belief"], dtype=np.float32).reshape(mc.height, mc.width)
    traj = np.asarray(log["trajectories"], dtype=np.int64).reshape(-1, mc.n_vehicles, 2)
    declared = log["outcome"].get("completion", {}).get("declared", [])
    r2 = mc.obs.r_s**2

    def lonlat(x: float, y: float) -> tuple[float, float]:
        lat, lon = geo.to_latlon(x, y)
        return (lon, lat)

    features, rows = [], []
    for i, flat in enumerate(declared):
        x, y = int(flat) % mc.width, int(flat) // mc.width
        near = ((traj[1:] - [x, y]) ** 2).sum(-1) <= r2  # (steps, N): who looked when
        p = float(posterior(t[y, x], test, None if test.prior_map is None else test.prior_map[y, x]))
        boats = [int(v) for v in np.flatnonzero(near.any(0))]
        props = {
            "kind": "contact",
            "id": i,
            "cell": [x, y],
            "probability": p,
            "looks": int(near.sum()),
            "boats": boats,
        }
        lon, lat = lonlat(x, y)
        features.append(
            {"type": "Feature", "geometry": {"type": "Point", "coordinates": [lon, lat]}, "properties": props}
        )
        rows.append(
            {
                "id": i,
                "lat": lat,
                "lon": lon,
                "x": x,
                "y": y,
                "probability": p,
                "looks": props["looks"],
                "boats": " ".join(map(str, boats)),
            }
        )
    cleared = (t >= test.thresholds(test.prior_map)[1]) & mc.water
    ys, xs = np.nonzero(cleared)
    squares = shapely.union_all(shapely.box(xs - 0.5, ys - 0.5, xs + 0.5, ys + 0.5)) if xs.size else None
    if squares is not None:
        geom = shapely.transform(squares, lambda c: np.array([lonlat(x, y) for x, y in c]))
        features.append(
            {
                "type": "Feature",
                "geometry": mapping(geom),
                "properties": {"kind": "cleared", "cells": int(cleared.sum()), "max_missed": test.max_missed},
            }
        )
    for v in range(mc.n_vehicles):
        line = [list(lonlat(int(x), int(y))) for x, y in traj[:, v]]
        features.append(
            {
                "type": "Feature",
                "geometry": {"type": "LineString", "coordinates": line},
                "properties": {"kind": "track", "vehicle": v},
            }
        )
    doc = {"type": "FeatureCollection", "name": mc.name, "features": features}
    return doc, rows


CSV_FIELDS = ("id", "lat", "lon", "x", "y", "probability", "looks", "boats")


def write_report(run: Path, out: Path) -> tuple[Path, Path, int]:
    """Write ``contacts.geojson`` and ``contacts.csv`` of ``run`` into ``out``; (paths, contacts)."""
    doc, rows = report(run)
    out.mkdir(parents=True, exist_ok=True)
    gj, cv = out / "contacts.geojson", out / "contacts.csv"
    gj.write_text(json.dumps(doc) + "\n")
    with cv.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_FIELDS)
        w.writeheader()
        w.writerows(rows)
    return gj, cv, len(rows)
