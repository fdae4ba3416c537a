"""Training subcommands: ``train`` and ``export``. torch is imported inside them, so the rest of
the command line runs where torch is not installed."""

from __future__ import annotations

import ast
import dataclasses
import inspect
import itertools
import json
import textwrap
from collections.abc import Callable
from pathlib import Path

import click

from runtime.commandline import (
    clean_errors,
)
from runtime.fusion import FUSION_MODES
from trainer.options_config import OptionTrainConfig


def resume_option(text: str) -> Callable:
    """The ``--resume CKPT`` option of a training command."""
    return click.option(
        "--resume", type=click.Path(dir_okay=False, exists=True, path_type=Path), default=None, help=text
    )


@click.command()
@click.option(
    "--scenario",
    "scenarios",
    default="paper-t4",
    show_default=True,
    help="Comma-separated training scenarios.",
)
@click.option(
    "--steps", default=2_000_000, show_default=True, type=click.IntRange(min=1), help="Vehicle transitions."
)
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), required=True, help="Run folder.")
@click.option(
    "--fusion",
    type=click.Choice(FUSION_MODES),
    default="evidence",
    show_default=True,
    help="Fusion of the training missions (the model carries it; the runtime must match).",
)
@click.option(
    "--multiscale/--no-multiscale",
    default=False,
    show_default=True,
    help="Add the multi-scale egocentric view of the whole map, the neighbours' offsets and k/k_max.",
)
@click.option(
    "--true-target-reward/--paper-target-reward",
    default=False,
    show_default=True,
    help="r_t1 pays only for declared cells that hold a target (the paper's also pays for false alarms).",
)
@click.option(
    "--uncertainty-reward",
    default=1.0,
    show_default=True,
    type=click.FloatRange(min=0),
    help="Weight of r_g, the drop of the vehicle's global uncertainty (the paper's beta_4 = 1).",
)
@click.option(
    "--own-uncertainty-reward/--fused-uncertainty-reward",
    default=False,
    show_default=True,
    help="r_g on the drop the vehicle's own sensing makes, not what fusion brings (the paper's: fused).",
)
@click.option(
    "--time-reward",
    default=0.01,
    show_default=True,
    type=click.FloatRange(min=0),
    help="Weight of r_c, the end-of-mission reward for the steps left (the paper's 0.01).",
)
@click.option(
    "--start-e", default=1.0, show_default=True, type=click.FloatRange(0, 1), help="Initial epsilon."
)
@click.option("--end-e", default=0.05, show_default=True, type=click.FloatRange(0, 1), help="Final epsilon.")
@click.option(
    "--exploration-fraction",
    default=0.4,
    show_default=True,
    type=click.FloatRange(0, 1),
    help="Share of --steps over which epsilon falls linearly to --end-e.",
)
@click.option(
    "--gradient-steps",
    default=2,
    show_default=True,
    type=click.IntRange(min=1),
    help="Gradient steps of 256 transitions after each batched environment step.",
)
@click.option(
    "--gamma",
    default=0.98,
    show_default=True,
    type=click.FloatRange(0, 1, max_open=True),
    help="Discount factor.",
)
@click.option(
    "--timeout-terminal",
    is_flag=True,
    help="A mission that reaches k_max unfinished ends as a failure (no bootstrap), not a truncation.",
)
@click.option(
    "--learning-starts",
    default=20_000,
    show_default=True,
    type=click.IntRange(min=1),
    help="Transitions in the replay buffer before learning starts (a run shorter than that learns "
    "from a quarter of its steps, with a warning).",
)
@click.option(
    "--train-frequency",
    default=1,
    show_default=True,
    type=click.IntRange(min=1),
    help="Batched environment steps between gradient updates.",
)
@click.option("--per-vehicle", is_flag=True, help="One network per vehicle (paper Algorithm 1).")
@click.option(
    "--num-envs",
    default=16,
    show_default=True,
    type=click.IntRange(min=1),
    help="Episodes per scenario stepped at once.",
)
@click.option("--seed", default=1, show_default=True, type=int, help="Seeds torch, exploration and episodes.")
@click.option(
    "--eval-every",
    default=200_000,
    show_default=True,
    type=click.IntRange(min=0),
    help="Transitions between held-out evaluations (0 = never).",
)
@click.option(
    "--eval-episodes",
    default=32,
    show_default=True,
    type=click.IntRange(min=1),
    help="Held-out episodes per evaluation.",
)
@click.option(
    "--checkpoint-every",
    default=None,
    type=click.IntRange(min=1),
    help="Transitions between checkpoints ckpt_<step>.pt (default: a quarter of --steps, at most 500000).",
)
@click.option(
    "--threads", default=2, show_default=True, type=click.IntRange(min=1), help="torch CPU threads."
)
@resume_option("Continue from this checkpoint to --steps in all.")
@clean_errors
def train(
    scenarios: str,
    steps: int,
    out: Path,
    fusion: str,
    multiscale: bool,
    true_target_reward: bool,
    uncertainty_reward: float,
    own_uncertainty_reward: bool,
    time_reward: float,
    start_e: float,
    end_e: float,
    exploration_fraction: float,
    gradient_steps: int,
    gamma: float,
    timeout_terminal: bool,
    learning_starts: int,
    train_frequency: int,
    per_vehicle: bool,
    num_envs: int,
    seed: int,
    eval_every: int,
    eval_episodes: int,
    checkpoint_every: int | None,
    threads: int,
    resume: Path | None,
) -> None:
    """Train the Double-DQN policy on the batched simulator (needs the [train] extra)."""
    try:
        from trainer.checkpoint import default_checkpoint_every, load_checkpoint
        from trainer.ddqn import TrainConfig
        from trainer.ddqn import train as run_training
    except ModuleNotFoundError as exc:
        raise click.ClickException(f"training needs torch: pip install -e '.[train]' ({exc})") from None

    names = tuple(n.strip() for n in scenarios.split(",") if n.strip())
    if resume is not None:
        tc = dataclasses.replace(load_checkpoint(resume)[0], total_steps=steps)
    else:
        tc = TrainConfig(
            scenarios=names,
            total_steps=steps,
            fusion=fusion,
            multiscale=multiscale,
            true_target_reward=true_target_reward,
            uncertainty_reward=uncertainty_reward,
            own_uncertainty_reward=own_uncertainty_reward,
            time_reward=time_reward,
            start_e=start_e,
            end_e=end_e,
            exploration_fraction=exploration_fraction,
            gradient_steps=gradient_steps,
            gamma=gamma,
            timeout_terminal=timeout_terminal,
            learning_starts=learning_starts,
            train_frequency=train_frequency,
            shared=not per_vehicle,
            num_envs=num_envs,
            seed=seed,
            eval_every=eval_every,
            eval_episodes=eval_episodes,
            threads=threads,
            checkpoint_every=checkpoint_every or default_checkpoint_every(steps),
        )
    for n in tc.scenarios:
        tc.mission(n)  # unknown scenario names fail here
    final = run_training(tc, out, resume=resume)
    click.echo(f"checkpoint: {final}; log: {out / 'log.csv'}; curve: {out / 'training_curve.png'}")


@click.command()
@click.argument("ckpt", type=click.Path(dir_okay=False, path_type=Path))
@click.argument("onnx_out", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--vehicle",
    default=0,
    show_default=True,
    type=click.IntRange(min=0),
    help="Network to export (per-vehicle runs).",
)
@clean_errors
def export(ckpt: Path, onnx_out: Path, vehicle: int) -> None:
    """Export a checkpoint to ONNX, checking parity with torch."""
    from trainer.export import export as run_export

    meta = run_export(ckpt, onnx_out, vehicle=vehicle)
    onnx_out.with_suffix(".json").write_text(json.dumps(meta, indent=2))
    click.echo(
        f"{onnx_out}: obs {meta['obs_size']}, fusion {meta['fusion']}, parity max |dQ| {meta['parity_max_abs_dq']}"
    )


def field_help(cls: type) -> dict[str, str]:
    """Each field of dataclass ``cls`` -> its docstring (the string under it in the source)."""
    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
    out = {}
    for a, b in itertools.pairwise(body):
        if (
            isinstance(a, ast.AnnAssign)
            and isinstance(a.target, ast.Name)
            and isinstance(b, ast.Expr)
            and isinstance(b.value, ast.Constant)
            and isinstance(b.value.value, str)
        ):
            out[a.target.id] = " ".join(b.value.value.split())
    return out


def config_options(cls: type) -> Callable:
    """A click decorator with one option per field of dataclass ``cls``: its default, its
    docstring as help; a tuple of strings is one comma-separated option."""
    helps = field_help(cls)

    def decorate(f: Callable) -> Callable:
        for fl in reversed(dataclasses.fields(cls)):
            name, default = "--" + fl.name.replace("_", "-"), fl.default
            if isinstance(default, tuple):
                opt = click.option(name, default=",".join(default), show_default=True, help=helps[fl.name])
            elif isinstance(default, bool):
                opt = click.option(
                    f"{name}/--no-{name[2:]}", default=default, show_default=True, help=helps[fl.name]
                )
            else:
                opt = click.option(
                    name, type=type(default), default=default, show_default=True, help=helps[fl.name]
                )
            f = opt(f)
        return f

    return decorate


@click.command("train-options")
@config_options(OptionTrainConfig)
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), required=True, help="Run folder.")
@resume_option("Continue from this checkpoint (its config) to --total-decisions in all.")
@clean_errors
def train_options(out: Path, resume: Path | None, **fields: object) -> None:
    """Train the Double DQN over options (needs the [train] extra); the options are the
    config's fields (trainer/options_config.py), their defaults the recipe."""
    try:
        import torch

        from trainer.options_ddqn import train as run_training
    except ModuleNotFoundError as exc:
        raise click.ClickException(f"training needs torch: pip install -e '.[train]' ({exc})") from None
    fields["scenarios"] = tuple(n.strip() for n in str(fields["scenarios"]).split(",") if n.strip())
    if resume is not None:
        saved = torch.load(resume, weights_only=False)["config"]
        saved["scenarios"] = tuple(saved["scenarios"])
        tc = OptionTrainConfig(**{**saved, "total_decisions": fields["total_decisions"]})
    else:
        tc = OptionTrainConfig(**fields)
    final = run_training(tc, out, resume=resume)
    click.echo(f"checkpoint: {final}; log: {out / 'log.jsonl'}")


COMMANDS = [train, export, train_options]
