"""Pieces every ``usv-swarm`` subcommand shares: exit codes, one-line errors, the JSON output
option, the policy choice, the mission and config loaders. The subcommands live beside what
they run (``runtime/commands.py``, ``sim_bridge/commands.py``, ``trainer/commands.py``,
``trainer/train_commands.py``); ``usv_swarm/cli.py`` gathers them."""

from __future__ import annotations

import functools
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

from runtime.fusion import FUSION_MODES
from runtime.mission import COLLISION_RULES
from runtime.policies.base import POLICY_NAMES

POLICY = click.Choice(POLICY_NAMES)
MODEL_HELP = "ONNX model for --policy ddqn (default: $USV_SWARM_MODEL, else the shipped models/ddqn.onnx)."
EXIT_OK, EXIT_RUNTIME, EXIT_INPUT, EXIT_MISSION = 0, 1, 2, 3
EXIT_CODES = (
    "Exit status: 0 done (the mission succeeded); 1 a runtime failure (a Zenoh network that "
    "cannot be joined, a process of the swarm that died); 2 bad input (an option, the config "
    "file, a model file that does not fit); 3 the mission ran and failed (sim, swarm, world; "
    "eval: one or more of its episodes; agent: the world fell silent)."
)


class BadInput(click.ClickException):
    """Bad input found by the command, not by click's option parsing: one line, no usage banner."""

    exit_code = EXIT_INPUT


def one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or exc.__class__.__name__


def clean_errors(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Bad input (ValueError, missing files) becomes one line on stderr and exit status 2; a
    runtime failure (RuntimeError, a refused connection) one line and exit status 1."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except (ValueError, FileNotFoundError) as exc:
            raise BadInput(one_line(exc)) from None
        except (RuntimeError, OSError) as exc:
            raise click.ClickException(one_line(exc)) from None

    return wrapper


def json_out(help_text: str = "Write the outcome as JSON to this file ('-': stdout).") -> Any:
    return click.option(
        "--json",
        "json_path",
        type=click.Path(dir_okay=False, allow_dash=True, path_type=Path),
        default=None,
        help=help_text,
    )


def write_json(path: Path | None, obj: object) -> None:
    """``obj`` as JSON into ``path``; ``-`` is stdout (the summary lines then go to stderr)."""
    if path is None:
        return
    text = json.dumps(obj, indent=2)
    if str(path) == "-":
        click.echo(text)
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def to_stdout(path: Path | None) -> bool:
    return path is not None and str(path) == "-"


MISSION_HELP = (
    "A chart mission (GeoJSON, QGroundControl .plan or a compiled area; docs/missions.md) to search "
    "instead of --scenario; it runs under the field protocol unless told otherwise."
)


def named_mission(
    name: str,
    fusion: str | None,
    protocol: str | None,
    collision_rule: str | None = None,
    area: str | None = None,
) -> Any:
    """The named scenario, or the chart mission of a compiled ``area``, with the given overrides."""
    from runtime.mission import chart_mission, scenario

    over = given(fusion=fusion, protocol=protocol, collision_rule=collision_rule)
    return chart_mission(area, **over) if area else scenario(name, **over)


def given(**overrides: object) -> dict[str, object]:
    """The mission overrides a command was given (those not None)."""
    return {k: v for k, v in overrides.items() if v is not None}


def mission_overrides(fn: Callable[..., Any]) -> Callable[..., Any]:
    """The ``--fusion``, ``--protocol`` and ``--collision-rule`` options that override a scenario's."""
    fn = click.option(
        "--collision-rule",
        type=click.Choice(COLLISION_RULES),
        default=None,
        help="Override the collision rule (joint: safe, COLREGs; paper: eq. 8-9).",
    )(fn)
    fn = click.option(
        "--protocol", type=click.Choice(["paper", "field"]), default=None, help="Override the protocol."
    )(fn)
    return click.option(
        "--fusion", type=click.Choice(FUSION_MODES), default=None, help="Override the scenario's fusion mode."
    )(fn)


def load_config(path: Path) -> Any:
    from runtime.swarm_config import load

    cfg = load(path)
    cfg.mission_config()  # scenario and overrides are checked here, before any network
    return cfg


CONFIG_HELP = "The swarm config file (JSON; runtime/swarm_config.py)."


def label(policy: str, ident: dict) -> str:
    return f"{policy} (model {ident['model']})" if ident.get("model") else policy


def outcome_line(o: dict[str, Any], protocol: str, max_false: float, max_missed: float) -> str:
    """One mission's outcome (``sim``'s or ``swarm``'s JSON) in the words of its protocol: under
    the paper's the simulator's ground truth ends it when the targets are found; under the
    field's the swarm's completion test does, and success means it declared exactly the
    targets. ``o["mission_success"]`` is the protocol's success, as the exit status is."""
    ok = "success" if o["mission_success"] else "failure"
    crash = ", a collision" if o["collided"] else ""
    if protocol == "paper":
        found = (
            f"targets found in {o['search_time']} steps" if o["found"] else f"not found in {o['steps']} steps"
        )
        tail = f"; final uncertainty {o['final_uncertainty']:.3f}" if "final_uncertainty" in o else ""
        return (
            f"{found}{crash} (the simulator knows the targets and ends the mission): {ok}; every target "
            f"declared at the end: {'yes' if o['exact'] else 'no'}{tail}"
        )
    if not o["complete"]:
        verdict = f"the swarm was not done by step {o['steps']}{crash}"
    elif o["collided"]:
        verdict = f"the swarm declared itself done at step {o['field_time']}, after a collision"
    else:
        right = "exactly" if o["mission_success"] else "not exactly"
        verdict = f"the swarm declared itself done at step {o['field_time']}, its declared cells {right} the targets"
    achieved = o.get("completion") or o
    return (
        f"{verdict}: {ok}; P(a declared cell is empty) {achieved['p_false']:.2g} (stated {max_false:g}), "
        f"P(a target missed) {achieved['p_missed']:.2g} (stated {max_missed:g})"
    )
