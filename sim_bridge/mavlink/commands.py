"""The boat's MAVLink subcommand, ``bridge``: it imports nothing but ``runtime/`` and
``sim_bridge/mavlink/`` (numpy, eclipse-zenoh, pymavlink, pymap3d)."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from runtime.commandline import CONFIG_HELP, clean_errors, load_config


@click.command()
@click.option("--vehicle", required=True, type=click.IntRange(min=0), help="This vehicle's index.")
@click.option(
    "--mavlink",
    "url",
    required=True,
    help="pymavlink connection string: udp:, udpin:, udpout:, tcp:, or a serial device.",
)
@click.option(
    "--config", "config", required=True, type=click.Path(dir_okay=False, path_type=Path), help=CONFIG_HELP
)
@clean_errors
def bridge(vehicle: int, url: str, config: Path) -> None:
    """MAVLink bridge between this vehicle's agent and an ArduPilot Rover (boat) autopilot."""
    from sim_bridge.mavlink.bridge import Bridge

    try:
        sys.exit(Bridge(load_config(config), vehicle, url).run())
    except RuntimeError as exc:
        raise click.ClickException(str(exc)) from None


COMMANDS = [bridge]
