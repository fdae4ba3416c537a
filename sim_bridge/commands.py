"""The simulator's and the operator's subcommands: ``scenarios``, ``world``, ``sonar`` (the
simulated sensor beside an autopilot), ``swarm`` (the local launcher), ``station`` and ``homes``. Heavy modules are imported inside each command."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from runtime.commandline import (
    CONFIG_HELP,
    EXIT_MISSION,
    MISSION_HELP,
    MODEL_HELP,
    POLICY,
    clean_errors,
    json_out,
    label,
    load_config,
    outcome_line,
    to_stdout,
    write_json,
)
from runtime.fusion import FUSION_MODES
from runtime.policies.identity import model_identity


@click.command()
def scenarios() -> None:
    """List the named scenarios."""
    from runtime.mission import SCENARIOS

    for name, c in SCENARIOS.items():
        click.echo(
            f"{name:10s} {c.width}x{c.height}  N={c.n_vehicles} m={c.n_targets} obstacles={c.n_obstacles} "
            f"k_max={c.k_max} fusion={c.fusion}"
        )


@click.command()
@click.option(
    "--config", "config", required=True, type=click.Path(dir_okay=False, path_type=Path), help=CONFIG_HELP
)
@clean_errors
def world(config: Path) -> None:
    """The simulated world (ground truth and sensors) served over Zenoh."""
    from sim_bridge.world import World

    sys.exit(World(load_config(config)).run())


@click.command()
@click.option("--vehicle", required=True, type=click.IntRange(min=0), help="This vehicle's index.")
@click.option(
    "--config", "config", required=True, type=click.Path(dir_okay=False, path_type=Path), help=CONFIG_HELP
)
@clean_errors
def sonar(vehicle: int, config: Path) -> None:
    """The simulated sonar of one boat beside a real or SITL autopilot: its scans, answering the
    poses its bridge publishes, from the scenario episode's targets (docs/protocol.md, "Sensors")."""
    from sim_bridge.sonar import Sonar

    sys.exit(Sonar(load_config(config), vehicle).run())


@click.command()
@click.option(
    "--vehicles", default=None, type=click.IntRange(min=1), help="Swarm size (default: the scenario's)."
)
@click.option("--scenario", "scenario_name", default="small", show_default=True, help="Named scenario.")
@click.option("--mission", type=click.Path(dir_okay=False, path_type=Path), default=None, help=MISSION_HELP)
@click.option("--policy", type=POLICY, default="lawnmower", show_default=True, help="The vehicles' policy.")
@click.option("--model", type=click.Path(dir_okay=False), default=None, help=MODEL_HELP)
@click.option(
    "--seed", "episode", default=0, show_default=True, type=click.IntRange(min=0), help="Episode index."
)
@click.option(
    "--fusion", type=click.Choice(FUSION_MODES), default="evidence", show_default=True, help="Map fusion."
)
@click.option(
    "--protocol",
    type=click.Choice(["paper", "field"]),
    default=None,
    help="Termination: ground truth (paper; a scenario's default) or the swarm's own belief (field; a chart mission's).",
)
@click.option("--router", "use_router", is_flag=True, help="Start a separate Zenoh router process.")
@click.option(
    "--step-period",
    default=0.0,
    show_default=True,
    type=click.FloatRange(min=0),
    help="The world's seconds per step at least (0: as fast as the agents answer; 0.15: a pace to watch).",
)
@click.option("--secure", is_flag=True, help="mTLS with per-vehicle certificates and access control.")
@click.option(
    "--keys",
    "keys_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Secure mode: the certificates of `usv-swarm keys` (default: a test PKI made in OUT/keys).",
)
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("out/swarm"),
    show_default=True,
    help="Folder for the configs, the logs, episode.json, episode.png and result.json.",
)
@json_out()
@click.option(
    "--station", "station", default=None, metavar="HOST:PORT", help="Serve the live ground-station view here."
)
@click.option(
    "--linger",
    default=0.0,
    show_default=True,
    type=click.FloatRange(min=0),
    help="Seconds the station stays after the end.",
)
@clean_errors
def swarm(
    vehicles: int | None,
    scenario_name: str,
    mission: Path | None,
    policy: str,
    model: str | None,
    episode: int,
    fusion: str,
    protocol: str | None,
    use_router: bool,
    step_period: float,
    secure: bool,
    keys_dir: Path | None,
    out: Path,
    json_path: Path | None,
    station: str | None,
    linger: float,
) -> None:
    """World + N agents (+ router, + station) as separate processes on loopback; prints the
    outcome (exit status 3 when the mission fails)."""
    from runtime.policies.onnx import DEFAULT_MODEL
    from runtime.swarm_config import SwarmConfig
    from sim_bridge.swarm import launch

    area = ""
    if mission is not None:
        from sim_bridge.chart import area_file

        area = area_file(mission, out)
    cfg = SwarmConfig(
        mission=f"m{episode}",
        scenario=scenario_name,
        area=area,
        vehicles=vehicles,
        policy=policy,
        model=model,
        episode=episode,
        step_period=step_period,
        overrides={"fusion": fusion, "protocol": protocol or ("field" if area else "paper")},
    )
    cfg.mission_config()
    if station is not None:
        from sim_bridge.groundstation.server import parse_http

        parse_http(station, "--station")
    if keys_dir is not None and not secure:
        raise ValueError("--keys is for --secure")
    err = to_stdout(json_path)
    mc = cfg.mission_config()

    def report(res: dict) -> None:  # at the mission's end, before the station's linger
        res.update(model_identity((model or DEFAULT_MODEL) if policy == "ddqn" else None))
        res["mission_success"] = res["field_success"] if mc.protocol == "field" else res["success"]
        click.echo(
            f"{res['scenario']} / {label(res['policy'], res)} / {res['fusion']} fusion / {mc.protocol} protocol, "
            f"swarm of {len(res['agent_exit_codes'])}: {outcome_line(res, mc.protocol, mc.max_false, mc.max_missed)}; "
            f"messages dropped by the world: {res['dropped'] or 'none'}",
            err=err,
        )
        click.echo(f"episode log: {out / 'episode.json'}; picture: {out / 'episode.png'}", err=err)

    res = launch(
        cfg, use_router, out, secure=secure, station=station, linger=linger, keys=keys_dir, report=report
    )
    write_json(json_path, res)
    if not res["mission_success"]:
        sys.exit(EXIT_MISSION)


@click.command()
@click.option(
    "--config", "config", required=True, type=click.Path(dir_okay=False, path_type=Path), help=CONFIG_HELP
)
@click.option(
    "--http", "http", default="127.0.0.1:8080", show_default=True, help="HOST:PORT the page is served on."
)
@click.option(
    "--rate",
    default=4.0,
    show_default=True,
    type=click.FloatRange(min=0.1, max=50),
    help="Page updates per second.",
)
@clean_errors
def station(config: Path, http: str, rate: float) -> None:
    """The live ground-station view: joins the swarm read-only and serves a web page (Ctrl-C stops it)."""
    from sim_bridge.groundstation.server import main as serve
    from sim_bridge.groundstation.server import parse_http

    host, port = parse_http(http)
    cfg = load_config(config)
    try:
        sys.exit(serve(cfg, host, port, rate))
    except OSError as exc:  # the address is taken or not ours
        raise click.ClickException(f"cannot serve on {http}: {exc.strerror or exc}") from None


@click.command()
@click.option(
    "--config", "config", required=True, type=click.Path(dir_okay=False, path_type=Path), help=CONFIG_HELP
)
@click.option(
    "--targets", is_flag=True, help="Also the cells of the simulated sonar's targets (usv-swarm sonar)."
)
@clean_errors
def homes(config: Path, targets: bool) -> None:
    """Each SITL boat's home: the episode's start cell of every vehicle as ``HOME_LOC`` (for
    ``start.sh``; ``sim_vehicle.py -l``), so that every boat starts in its own cell; with
    ``--targets``, the flat cells (y * W + x) the simulated sonar holds targets in, to
    set beside the cells the swarm declares."""
    from sim_bridge.homes import home_loc, sonar_targets
    from sim_bridge.homes import homes as start_homes

    cfg = load_config(config)
    for v, h in enumerate(start_homes(cfg)):
        click.echo(f"vehicle {v}: HOME_LOC={home_loc(h)}")
    if targets:
        click.echo(f"targets: {' '.join(str(c) for c in sonar_targets(cfg))}")


COMMANDS = [scenarios, world, sonar, swarm, station, homes]
