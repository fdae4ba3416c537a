"""The chart subcommands: ``chart``, a mission drawn on a chart (GeoJSON, QGroundControl .plan) compiled
to the grid the swarm searches, and the boats' lanes written back for QGroundControl; ``report``, a run's results for a GIS."""

from __future__ import annotations

import json
from pathlib import Path

import click

from runtime.commandline import clean_errors


@click.command()
@click.argument("mission", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="The compiled area file (default: MISSION's name with .area.json, beside it).",
)
@click.option(
    "--cell-m",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="Cell side in metres (default: the file's cell_m, else 20).",
)
@click.option(
    "--plans",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Also write boat-<i>.plan here for QGroundControl: the area's fences and boat i's lanes.",
)
@click.option(
    "--vehicles",
    type=click.IntRange(min=1),
    default=None,
    help="Boats to plan lanes for (default: the file's).",
)
@clean_errors
def chart(
    mission: Path, out: Path | None, cell_m: float | None, plans: Path | None, vehicles: int | None
) -> None:
    """Compile a chart mission (GeoJSON area and land, or a QGroundControl .plan's fences) to the
    grid the swarm searches (docs/missions.md)."""
    from runtime.area import save
    from runtime.mission import chart_mission
    from runtime.policies.lawnmower import vehicle_plan
    from sim_bridge.chart import compile_file, plan_doc

    a = compile_file(mission, cell_m)
    target = out or mission.with_name(mission.name.split(".")[0] + ".area.json")
    save(a, target)
    click.echo(
        f"{a.name}: {a.width} x {a.height} cells of {a.cell_m:g} m, {a.cells} of them water; "
        f"x axis at {a.bearing_deg:.1f} deg from north; cell (0, 0) at {a.origin_lat:.6f}, "
        f"{a.origin_lon:.6f} -> {target}"
    )
    if plans is None:
        return
    mc = chart_mission(str(target), **({"n_vehicles": vehicles} if vehicles else {}))
    plans.mkdir(parents=True, exist_ok=True)
    n, shape = mc.n_vehicles, (mc.width, mc.height)
    for v in range(n):
        start = ((2 * v + 1) * mc.width // (2 * n), 0)
        lanes = vehicle_plan(v, n, start, {}, shape, mc.obs.r_s, mc.water)
        path = plans / f"boat-{v}.plan"
        path.write_text(json.dumps(plan_doc(a, lanes), indent=1) + "\n")
        click.echo(f"boat {v}: {len(lanes)} waypoints -> {path}")


@click.command()
@click.argument("run", type=click.Path(file_okay=False, path_type=Path))
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Folder for contacts.geojson and contacts.csv (default: RUN itself).",
)
@clean_errors
def report(run: Path, out: Path | None) -> None:
    """A run's results for a GIS: the declared contacts, the area cleared at the mission's
    confidence and every boat's track as GeoJSON, the contacts as CSV (docs/missions.md)."""
    from sim_bridge.report import write_report

    gj, cv, n = write_report(run, out or run)
    click.echo(f"{n} contacts: {gj}, {cv}")


COMMANDS = [chart, report]
