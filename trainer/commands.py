"""Evaluation subcommands: ``sim``, ``eval``, ``compare`` and ``reproduce``. The simulator and
matplotlib are imported inside each command."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import click

from runtime.commandline import (
    EXIT_MISSION,
    MISSION_HELP,
    MODEL_HELP,
    POLICY,
    clean_errors,
    json_out,
    label,
    mission_overrides,
    named_mission,
    outcome_line,
    to_stdout,
    write_json,
)
from runtime.fusion import FUSION_MODES
from runtime.policies.base import POLICY_NAMES
from runtime.policies.identity import model_identity


def mission_of(
    scenario_name: str,
    mission: Path | None,
    fusion: str | None,
    protocol: str | None,
    collision_rule: str | None,
    out: Path,
) -> Any:
    """The mission a command runs: the named scenario, or the chart ``mission`` compiled into
    ``out`` (under the field protocol unless ``protocol`` says otherwise)."""
    if mission is None:
        return named_mission(scenario_name, fusion, protocol, collision_rule)
    from sim_bridge.chart import area_file

    return named_mission(scenario_name, fusion, protocol or "field", collision_rule, area_file(mission, out))


@click.command()
@click.option("--scenario", "scenario_name", default="small", show_default=True, help="Named scenario.")
@click.option("--mission", type=click.Path(dir_okay=False, path_type=Path), default=None, help=MISSION_HELP)
@click.option("--policy", type=POLICY, default="random", show_default=True, help="The vehicles' policy.")
@click.option(
    "--episode", default=0, show_default=True, type=click.IntRange(min=0), help="Episode index (seeds it)."
)
@mission_overrides
@click.option(
    "--png",
    type=click.Path(dir_okay=False, path_type=Path),
    default=Path("out/episode.png"),
    show_default=True,
    help="Picture of the map, the tracks and the beliefs.",
)
@json_out()
@click.option("--model", type=click.Path(dir_okay=False), default=None, help=MODEL_HELP)
@clean_errors
def sim(
    scenario_name: str,
    mission: Path | None,
    policy: str,
    episode: int,
    fusion: str | None,
    protocol: str | None,
    collision_rule: str | None,
    png: Path,
    json_path: Path | None,
    model: str | None,
) -> None:
    """Run one simulated episode in-process; print the outcome and draw map and tracks
    (exit status 3 when the mission fails)."""
    from runtime.policies import make_policy
    from sim_bridge.batch import BatchCore
    from sim_bridge.render import episode_figure, risk_figure, save
    from sim_bridge.rollout import run_batch
    from trainer.evaluate import for_policy

    base = mission_of(scenario_name, mission, fusion, protocol, collision_rule, png.parent)
    cfg, kwargs = for_policy(base, policy, model, fusion is not None)
    pol = make_policy(policy, **kwargs)
    core = BatchCore(cfg, 1)
    res = run_batch(core, pol, [episode])
    outcome = {k: v[0].item() for k, v in res.items() if v.ndim == 1}
    outcome.update(scenario=cfg.name, policy=policy, fusion=cfg.fusion, protocol=cfg.protocol)
    outcome.update(model_identity(kwargs.get("model")))
    outcome["final_uncertainty"] = float(res["eta_curve"][0, -1])
    if cfg.protocol == "field":  # the stated confidence beside the achieved p_false, p_missed
        outcome.update(max_false=cfg.max_false, max_missed=cfg.max_missed)
    outcome["mission_success"] = outcome["success"] if cfg.protocol == "paper" else outcome["field_success"]
    err = to_stdout(json_path)
    click.echo(
        f"{cfg.name} / {label(policy, outcome)} / {cfg.fusion} fusion / {cfg.protocol} protocol: "
        f"episode {episode}: {outcome_line(outcome, cfg.protocol, cfg.max_false, cfg.max_missed)}",
        err=err,
    )
    verdict = "success" if outcome["mission_success"] else "failure"
    when = (
        (f"found in {outcome['search_time']} steps" if outcome["found"] else "not found")
        if cfg.protocol == "paper"
        else (f"done at step {outcome['field_time']}" if outcome["complete"] else "not done")
    )
    title = f"{cfg.name} / {policy}: episode {episode}, {cfg.protocol} protocol\n{when}: {verdict}"
    path = save(episode_figure(core, 0, title=title), png)
    click.echo(f"map and trajectories: {path}", err=err)
    if "risk_curve" in res:  # the completion test's two probabilities over the episode
        k = int(outcome["steps"]) + 1
        fig = risk_figure(
            res["risk_curve"][0, :k],
            cfg.max_false,
            cfg.max_missed,
            f"{cfg.name} / {policy}: episode {episode}, field completion",
        )
        path = save(fig, png.with_name(png.stem + "-completion.png"))
        click.echo(f"completion test over time: {path}", err=err)
    write_json(json_path, outcome)
    if not outcome["mission_success"]:
        sys.exit(EXIT_MISSION)


@click.command(name="eval")
@click.option("--scenario", "scenario_name", default="paper-c2", show_default=True, help="Named scenario.")
@click.option("--mission", type=click.Path(dir_okay=False, path_type=Path), default=None, help=MISSION_HELP)
@click.option("--policy", type=POLICY, default="coverage", show_default=True, help="The vehicles' policy.")
@click.option(
    "--episodes", default=100, show_default=True, type=click.IntRange(min=1), help="K episodes to run."
)
@click.option(
    "--first-episode",
    default=0,
    show_default=True,
    type=click.IntRange(min=0),
    help="Run episodes E..E+K-1 (a held-out set: the same E gives the same episodes to every policy).",
)
@mission_overrides
@click.option("--workers", default=2, show_default=True, type=click.IntRange(min=1), help="Processes.")
@json_out("Write the summary, the failures and every episode's outcome as JSON ('-': stdout).")
@click.option(
    "--plots", type=click.Path(file_okay=False, path_type=Path), default=None, help="Write PNGs here."
)
@click.option("--model", type=click.Path(dir_okay=False), default=None, help=MODEL_HELP)
@clean_errors
def evaluate(
    scenario_name: str,
    mission: Path | None,
    policy: str,
    episodes: int,
    first_episode: int,
    fusion: str | None,
    protocol: str | None,
    collision_rule: str | None,
    workers: int,
    json_path: Path | None,
    plots: Path | None,
    model: str | None,
) -> None:
    """Evaluate a policy on seeded episodes E..E+K-1 of a scenario (search time, accuracy,
    collisions; exit status 3 when an episode failed)."""
    from trainer.evaluate import episode_rows, for_policy, format_summary, run, summarize

    base = mission_of(scenario_name, mission, fusion, protocol, collision_rule, Path("out"))
    cfg, kwargs = for_policy(base, policy, model, fusion is not None)
    res = run(
        cfg, policy, range(first_episode, first_episode + episodes), workers=workers, policy_kwargs=kwargs
    )
    summary = {
        **summarize(res, cfg, policy),
        "first_episode": first_episode,
        **model_identity(kwargs.get("model")),
    }
    err = to_stdout(json_path)
    click.echo(format_summary(summary), err=err)
    write_json(json_path, {**summary, "per_episode": episode_rows(res, cfg)})
    if plots is not None:
        from trainer.reproduce import plot_curves, plot_episode

        plot_curves({(cfg.name, policy): res["eta_curve"].mean(0)}, plots / "uncertainty.png")
        plot_episode(cfg, policy, 0, plots / "episode0.png", kwargs)
        click.echo(f"plots: {plots}/uncertainty.png, {plots}/episode0.png", err=err)
    if summary["failures"]:
        sys.exit(EXIT_MISSION)


@click.command()
@click.option("--policy", required=True, type=POLICY, help="The policy measured.")
@click.option(
    "--against",
    default="lawnmower",
    show_default=True,
    type=POLICY,
    help="The policy it is measured against, on the same episodes.",
)
@click.option(
    "--scenario",
    "scenario_arg",
    default="paper",
    show_default=True,
    help="Comma-separated named scenarios, or 'paper' for the nine paper scenarios.",
)
@click.option("--episodes", default=100, show_default=True, type=click.IntRange(min=2), help="K episodes.")
@click.option(
    "--first-episode", default=0, show_default=True, type=click.IntRange(min=0), help="Episodes E..E+K-1."
)
@mission_overrides
@click.option("--workers", default=2, show_default=True, type=click.IntRange(min=1), help="Processes.")
@click.option("--model", type=click.Path(dir_okay=False), default=None, help=MODEL_HELP)
@click.option(
    "--against-model", type=click.Path(dir_okay=False), default=None, help="ONNX model for --against ddqn."
)
@json_out("Write the rows as JSON ('-': stdout).")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False, path_type=Path), help="Bar chart PNG.")
@clean_errors
def compare(
    policy: str,
    against: str,
    scenario_arg: str,
    episodes: int,
    first_episode: int,
    fusion: str | None,
    protocol: str | None,
    collision_rule: str | None,
    workers: int,
    model: str | None,
    against_model: str | None,
    json_path: Path | None,
    plot_path: Path | None,
) -> None:
    """Paired comparison: two policies on the same episodes E..E+K-1 of each scenario, with the
    mean per-episode difference of their search times and its standard error."""
    from trainer import compare as cmp

    rows = cmp.compare(
        cmp.scenario_names(scenario_arg),
        policy,
        against,
        range(first_episode, first_episode + episodes),
        fusion=fusion,
        protocol=protocol,
        collision_rule=collision_rule,
        model=model,
        against_model=against_model,
        workers=workers,
    )
    err = to_stdout(json_path)
    click.echo(cmp.format_rows(rows, policy, against), err=err)
    write_json(json_path, rows)
    if plot_path is not None:
        click.echo(f"plot: {cmp.plot(rows, plot_path, policy, against)}", err=err)


@click.command()
@click.option("--table", type=click.Choice(["1", "2"]), required=True, help="The paper's table.")
@click.option(
    "--episodes", default=500, show_default=True, type=click.IntRange(min=1), help="Episodes per cell."
)
@click.option(
    "--policies",
    default="random,coverage,lawnmower",
    show_default=True,
    help="Comma-separated, of: " + ", ".join(POLICY_NAMES) + ".",
)
@click.option(
    "--fusion",
    type=click.Choice(FUSION_MODES),
    default="consensus",
    show_default=True,
    help="Fusion of every cell (a ddqn model must have been trained with it).",
)
@click.option(
    "--protocol",
    type=click.Choice(["paper", "field"]),
    default="paper",
    show_default=True,
    help="Termination: ground truth (paper) or the swarm's own belief (field).",
)
@click.option("--workers", default=2, show_default=True, type=click.IntRange(min=1), help="Processes.")
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Default out/table<N>-<fusion>-<protocol>.",
)
@click.option("--model", type=click.Path(dir_okay=False), default=None, help=MODEL_HELP)
@clean_errors
def reproduce(
    table: str,
    episodes: int,
    policies: str,
    fusion: str,
    protocol: str,
    workers: int,
    out: Path | None,
    model: str | None = None,
) -> None:
    """Reproduce the paper's Table 1 or 2 with Fig. 8 and 9, the paper's figures beside ours."""
    from trainer.reproduce import reproduce as run_table

    names = [p.strip() for p in policies.split(",") if p.strip()]
    for p in names:
        if p not in POLICY_NAMES:
            raise ValueError(f"unknown policy {p!r} in --policies; choose from {', '.join(POLICY_NAMES)}")
    out = out or Path(f"out/table{table}-{fusion}-{protocol}")
    click.echo(run_table(int(table), names, episodes, fusion, protocol, workers, out, model))
    click.echo(f"written: {out}/table.md, results.json, fig9_*.png, fig8_*.png")


COMMANDS = [sim, evaluate, compare, reproduce]
