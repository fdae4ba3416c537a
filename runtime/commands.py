"""The boat's subcommands: ``agent``, ``router``, ``keys`` and ``config``. They import nothing above
``runtime/`` (numpy, eclipse-zenoh, onnxruntime; never the simulator or torch)."""

from __future__ import annotations

import contextlib
import dataclasses
import sys
from pathlib import Path

import click

from runtime.commandline import (
    CONFIG_HELP,
    POLICY,
    clean_errors,
    load_config,
    one_line,
)
from runtime.fusion import FUSION_MODES


@click.command()
@click.option("--vehicle", required=True, type=click.IntRange(min=0), help="This vehicle's index.")
@click.option(
    "--config", "config", required=True, type=click.Path(dir_okay=False, path_type=Path), help=CONFIG_HELP
)
@clean_errors
def agent(vehicle: int, config: Path) -> None:
    """One vehicle's agent process (numpy, eclipse-zenoh, onnxruntime; never torch)."""
    import faulthandler
    import signal

    from runtime.agent import Agent

    # SIGUSR1 writes every thread's stack to the log and carries on: LocalSwarm sends it to an
    # agent still running when it stops the swarm, so a hang says where it is
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    sys.exit(Agent(load_config(config), vehicle).run())


@click.command()
@click.option(
    "--listen", default="tcp/127.0.0.1:7447", show_default=True, help="Zenoh endpoint to listen on."
)
@click.option(
    "--config",
    "config",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Swarm config: with net.tls_ca set, a secure router (mTLS + access control).",
)
@clean_errors
def router(listen: str, config: Path | None) -> None:
    """A Zenoh router (a Python process in router mode: no zenohd needed). Ctrl-C stops it;
    SIGHUP re-reads the config's ``net.revoked`` and reopens the router under the new access
    control (a secure router's revocation in a running swarm: the members reconnect by
    themselves)."""
    import signal
    import threading

    from runtime.net import session
    from runtime.pki import access_control
    from runtime.swarm_config import NetConfig

    def settings() -> tuple[NetConfig, dict | None]:
        if config is None:
            return NetConfig(mode="router", listen=[listen]), None
        cfg = load_config(config)
        net = dataclasses.replace(cfg.net, mode="router", listen=[listen], connect=[])
        acl = (
            access_control(cfg.mission, cfg.mission_config().n_vehicles, net.revoked) if net.tls_ca else None
        )
        return net, acl

    net, acl = settings()
    stop, reload = threading.Event(), threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGHUP, lambda *_: reload.set())
    with contextlib.suppress(KeyboardInterrupt):
        while not stop.is_set():
            with session(net, name="router", acl=acl):
                revoked = f"; revoked: {', '.join(net.revoked)}" if acl and net.revoked else ""
                click.echo(
                    f"router listening on {listen}{f' (mTLS, access control{revoked})' if acl else ''}"
                )
                while not stop.wait(0.1):
                    if reload.is_set():
                        reload.clear()
                        try:
                            net, acl = settings()
                            break
                        except (ValueError, FileNotFoundError) as exc:  # a bad edit: the rules in force stay
                            click.echo(
                                f"router: config not reloaded ({one_line(exc)}); the rules in force stay"
                            )


@click.command()
@click.option(
    "--out", type=click.Path(file_okay=False, path_type=Path), required=True, help="Folder for the keys."
)
@click.option("--vehicles", required=True, type=click.IntRange(min=1), help="One certificate per vehicle.")
@click.option(
    "--host",
    "hosts",
    multiple=True,
    default=("localhost", "127.0.0.1"),
    show_default=True,
    help="Names and addresses the certificates are valid for.",
)
@clean_errors
def keys(out: Path, vehicles: int, hosts: tuple[str, ...]) -> None:
    """A test CA and certificates for router, world, station, usv-0..N-1, bridge-0..N-1 and sonar-0..N-1 (never
    commit them)."""
    from runtime.pki import make_keys

    try:
        names = make_keys(out, vehicles, tuple(hosts))
    except ModuleNotFoundError as exc:
        raise click.ClickException(
            f"keys need the cryptography package: pip install -e '.[secure]' ({exc})"
        ) from None
    click.echo(f"{out}: {', '.join(n + '.pem' for n in names)} (+ .key)")


@click.command(name="config")
@click.option("--scenario", "scenario_name", default="small", show_default=True, help="Named scenario.")
@click.option(
    "--vehicles", default=None, type=click.IntRange(min=1), help="Swarm size (default: the scenario's)."
)
@click.option("--policy", type=POLICY, default="lawnmower", show_default=True, help="The vehicles' policy.")
@click.option(
    "--fusion", type=click.Choice(FUSION_MODES), default="evidence", show_default=True, help="Map fusion."
)
@click.option(
    "--protocol",
    type=click.Choice(["paper", "field"]),
    default="field",
    show_default=True,
    help="Termination: the swarm's own completion test (field) or ground truth (paper).",
)
@click.option("--mission", default="demo", show_default=True, help="Mission name (letters, digits, _ and -).")
@click.option(
    "--area",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="A compiled chart area (`usv-swarm chart`, docs/missions.md) to search instead of --scenario.",
)
@click.option(
    "--connect", default="tcp/127.0.0.1:7447", show_default=True, help="The router's Zenoh endpoint."
)
@click.option(
    "--keys",
    "keys_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Secure mode: the folder of `usv-swarm keys` (the endpoint becomes tls/).",
)
@click.option(
    "--out",
    "out",
    type=click.Path(dir_okay=False, allow_dash=True, path_type=Path),
    default=Path("-"),
    show_default=True,
    help="Write the config here ('-': stdout).",
)
@clean_errors
def config(
    scenario_name: str,
    vehicles: int | None,
    policy: str,
    fusion: str,
    protocol: str,
    mission: str,
    area: Path | None,
    connect: str,
    keys_dir: Path | None,
    out: Path,
) -> None:
    """A swarm config for the per-process commands (router, world, agent, bridge, station), every
    process a client of one router; validated as they will load it."""
    from runtime.pki import tls_paths
    from runtime.swarm_config import NetConfig, SwarmConfig

    net = NetConfig(mode="client", connect=[connect])
    if keys_dir is not None:
        if not (keys_dir / "ca.pem").is_file():
            raise ValueError(f"{keys_dir}: no ca.pem (make the keys with `usv-swarm keys --out {keys_dir}`)")
        net = NetConfig(mode="client", connect=[connect.replace("tcp/", "tls/", 1)], **tls_paths(keys_dir))
    cfg = SwarmConfig(
        mission=mission,
        scenario=scenario_name,
        area=str(area.resolve()) if area else "",
        vehicles=vehicles,
        policy=policy,
        net=net,
        overrides={"fusion": fusion, "protocol": protocol},
    )
    mc = cfg.mission_config()  # the scenario or area, the size and the overrides, checked now
    text = cfg.to_json() + "\n"
    if str(out) == "-":
        click.echo(text, nl=False)
    else:
        out.write_text(text)
        click.echo(
            f"{out}: mission {mission}, {mc.name}, {policy}, {fusion} fusion, {protocol} protocol, "
            f"router {net.connect[0]}",
            err=True,
        )


COMMANDS = [agent, router, keys, config]
