"""The paper's tables and figures, reproduced on the same episodes for every policy.

The paper: Liu, Peng, Wang, Xie, Zhou, "Multi-USV System Cooperative Underwater Target Search
Based on Reinforcement Learning and Probability Map", Mathematical Problems in Engineering,
vol. 2020, article 7842768; its method is CSBDRL (docs/model.md).

Table 1 (paper-t1..t6) and Table 2 (paper-c2..c4) with the paper's own figures beside ours;
Fig. 9 (uncertainty convergence of every policy) and Fig. 8 (one episode's map and tracks).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from runtime.mission import MissionConfig, scenario
from runtime.policies import make_policy
from trainer.evaluate import for_policy, run, summarize

TABLES = {
    1: ["paper-t1", "paper-t2", "paper-t3", "paper-t4", "paper-t5", "paper-t6"],
    2: ["paper-c2", "paper-c3", "paper-c4"],
}
# The paper's figures: (search time, accuracy %) for Table 2; (time, accuracy %, collision %) for Table 1.
PAPER_T2 = {
    "paper-c2": {"CSBDRL": (131, 100.0), "coverage": (235, 98.3), "random": (410, 79.4)},
    "paper-c3": {"CSBDRL": (144, 99.6), "coverage": (243, 96.3), "random": (456, 73.3)},
    "paper-c4": {"CSBDRL": (161, 99.7), "coverage": (265, 94.0), "random": (790, 67.2)},
}
PAPER_T1 = {
    "paper-t1": (198, 99.2, 0.0),
    "paper-t2": (180, 99.3, 0.0),
    "paper-t3": (142, 99.5, 0.0),
    "paper-t4": (155, 99.5, 0.0),
    "paper-t5": (159, 99.4, 0.0),
    "paper-t6": (166, 99.5, 0.2),
}
RULE = "paper"  # the tables run the paper's collision rule (eq. 8-9), as the paper's did


def table_policies(
    table: int, policies: list[str], fusion: str, protocol: str, model: str | None = None
) -> dict[str, tuple[MissionConfig, dict]]:
    """Every policy's mission and arguments on the table's first scenario, checked before any
    episode runs: a ``ddqn`` model must have been trained with the table's ``fusion`` (the table
    says which fusion ran), else one clear error names the fusion to run it at."""
    first = scenario(TABLES[table][0], fusion=fusion, protocol=protocol, collision_rule=RULE)
    out = {}
    for pol in policies:
        try:
            out[pol] = for_policy(first, pol, model if pol == "ddqn" else None, True)
            make_policy(pol, **out[pol][1])  # an unknown name, a model that does not fit: here
        except ValueError as exc:
            if "fusion" not in str(exc):
                raise
            from runtime.policies.onnx import DEFAULT_MODEL, OnnxPolicy

            path = model or str(DEFAULT_MODEL)
            theirs = OnnxPolicy(path).meta.get("fusion")
            raise ValueError(
                f"ddqn: the model {path} was trained with {theirs} fusion and this table runs {fusion}: "
                f"run it with --fusion {theirs}, or give a --model trained under {fusion}"
            ) from None
    return out


def evaluate_table(
    table: int,
    policies: list[str],
    episodes: int,
    fusion: str,
    protocol: str,
    workers: int,
    model: str | None = None,
) -> tuple[list[dict[str, Any]], dict[tuple[str, str], np.ndarray]]:
    """Summaries for every (scenario, policy) of ``table`` and their mean uncertainty curves,
    every cell at ``fusion`` (``ddqn`` runs the ONNX ``model``, default the shipped one, which
    must have been trained with that fusion: :func:`table_policies`)."""
    table_policies(table, policies, fusion, protocol, model)
    rows, curves = [], {}
    for name in TABLES[table]:
        for pol in policies:
            cfg, kwargs = for_policy(
                scenario(name, fusion=fusion, protocol=protocol, collision_rule=RULE),
                pol,
                model if pol == "ddqn" else None,
                True,
            )
            res = run(cfg, pol, range(episodes), workers=workers, policy_kwargs=kwargs)
            row = summarize(res, cfg, pol)
            if pol == "ddqn":
                row["model"] = kwargs["model"]
            rows.append(row)
            curves[(name, pol)] = res["eta_curve"].mean(0)
    return rows, curves


def _cell(s: dict[str, Any]) -> str:
    return f"{s['search_time_mean']:.0f} ({100 * s['accuracy']:.1f}%)"


def markdown(table: int, rows: list[dict[str, Any]], policies: list[str]) -> str:
    """A Markdown table in the paper's layout, the paper's figures beside ours."""
    by = {(r["scenario"], r["policy"]): r for r in rows}
    fusion, protocol, episodes = rows[0]["fusion"], rows[0]["protocol"], rows[0]["episodes"]
    what = (
        "time = mean search time in steps (accuracy)"
        if protocol == "paper"
        else f"time = mean completion time in steps (success) at <= {100 * rows[0]['max_false']:g} % false "
        f"declaration and <= {100 * rows[0]['max_missed']:g} % missed target, k_max {rows[0]['k_max']}; "
        f"the paper's figures are its own protocol's"
    )
    head = f"*{episodes} episodes per cell, fusion {fusion}, {protocol} protocol; {what}.*\n\n"
    if table == 2:
        lines = [
            "| USVs | targets | obstacles | "
            + " | ".join(f"ours: {p}" for p in policies)
            + " | paper: CSBDRL | paper: coverage | paper: random |",
            "|---|---|---|" + "---|" * (len(policies) + 3),
        ]
        for name in TABLES[2]:
            cfg = scenario(name)
            paper = PAPER_T2[name]
            ours = " | ".join(_cell(by[(name, p)]) for p in policies)
            theirs = " | ".join(
                f"{t} ({a}%)" for t, a in (paper["CSBDRL"], paper["coverage"], paper["random"])
            )
            lines.append(f"| {cfg.n_vehicles} | {cfg.n_targets} | {cfg.n_obstacles} | {ours} | {theirs} |")
    else:
        lines = [
            "| test | USVs | targets | obstacles | "
            + " | ".join(f"ours: {p} time / acc % / coll %" for p in policies)
            + " | paper: CSBDRL time / acc % / coll % |",
            "|---|---|---|---|" + "---|" * (len(policies) + 1),
        ]
        for k, name in enumerate(TABLES[1], start=1):
            cfg = scenario(name)
            ours = " | ".join(
                f"{by[(name, p)]['search_time_mean']:.0f} / {100 * by[(name, p)]['accuracy']:.1f} / "
                f"{100 * by[(name, p)]['collision_rate']:.1f}"
                for p in policies
            )
            t, a, c = PAPER_T1[name]
            lines.append(
                f"| {k} | {cfg.n_vehicles} | {cfg.n_targets} | {cfg.n_obstacles} | {ours} | {t} / {a} / {c} |"
            )
    return head + "\n".join(lines) + "\n"


def plot_curves(curves: dict[tuple[str, str], np.ndarray], path: Path) -> Path:
    """Fig. 9: mean global uncertainty against step, one panel per scenario, a line per policy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted({n for n, _ in curves}, key=lambda n: list(dict.fromkeys(n for n, _ in curves)).index(n))
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.6), dpi=110, squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        for (n, pol), c in curves.items():
            if n == name:
                ax.plot(np.arange(len(c)), c, label=pol)
        ax.set_title(name)
        ax.set_xlabel("step")
        ax.set_ylabel("mean uncertainty (eta)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_episode(
    cfg: MissionConfig, policy: str, episode: int, path: Path, kwargs: dict | None = None
) -> Path:
    """Fig. 8: one episode's map and trajectories."""
    from sim_bridge.batch import BatchCore
    from sim_bridge.render import episode_figure, save
    from sim_bridge.rollout import run_batch

    core = BatchCore(cfg, 1)
    run_batch(core, make_policy(policy, **(kwargs or {})), [episode])
    return save(
        episode_figure(core, 0, title=f"{cfg.name} / {policy} / {cfg.fusion}: episode {episode}"), path
    )


def reproduce(
    table: int,
    policies: list[str],
    episodes: int,
    fusion: str,
    protocol: str,
    workers: int,
    out: Path,
    model: str | None = None,
) -> str:
    """Run a table; write table.md, results.json and the figures under ``out``; return the table."""
    table_policies(table, policies, fusion, protocol, model)  # before any episode or any file
    rows, curves = evaluate_table(table, policies, episodes, fusion, protocol, workers, model)
    md = markdown(table, rows, policies)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.md").write_text(md)
    (out / "results.json").write_text(json.dumps(rows, indent=2))
    plot_curves(curves, out / f"fig9_uncertainty_table{table}.png")
    for pol, (cfg, kwargs) in table_policies(table, policies, fusion, protocol, model).items():
        plot_episode(cfg, pol, 0, out / f"fig8_{cfg.name}_{pol}.png", kwargs)
    return md
