"""The ``usv-swarm`` console script: one click group over the subcommands each package keeps
beside what it runs. A subcommand's module is imported only when that subcommand runs (or when
``--help`` lists them all), so ``usv-swarm agent`` on a boat loads ``runtime/`` and nothing of
the simulator, the trainer or the station; and a package that is not installed (the boat's image
has only ``runtime/`` and ``sim_bridge/mavlink/``) leaves its subcommands out of the list."""

from __future__ import annotations

import importlib
import importlib.util

import click

from runtime.commandline import EXIT_CODES

SUBCOMMANDS = {
    "runtime.commands": ("agent", "router", "keys", "config"),
    "sim_bridge.mavlink.commands": ("bridge",),
    "sim_bridge.commands": ("scenarios", "world", "sonar", "swarm", "station", "homes"),
    "sim_bridge.chart_commands": ("chart", "report"),
    "trainer.commands": ("sim", "eval", "compare", "reproduce"),
    "trainer.train_commands": ("train", "export", "train-options"),
}
"""Which module holds each subcommand (its ``COMMANDS`` list), the boat's first."""


def installed(module: str) -> bool:
    """Whether ``module`` is there to import (its package installed), without importing it."""
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


class LazyGroup(click.Group):
    """A group whose subcommands are imported on first use."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return [name for module, names in SUBCOMMANDS.items() if installed(module) for name in names]

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        module = next((m for m, names in SUBCOMMANDS.items() if name in names), None)
        if module is None or not installed(module):
            return None
        return next(c for c in importlib.import_module(module).COMMANDS if c.name == name)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]}, epilog=EXIT_CODES)
@click.version_option(package_name="usv-swarm")
def main() -> None:
    """usv-swarm: a USV swarm that searches a sea area for underwater targets."""
