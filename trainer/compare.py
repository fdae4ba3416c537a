"""Paired comparison of two policies on the same episodes.

Episode ``e`` of a scenario is seeded from the scenario's name and ``e``, so two policies run on
the same episodes meet the same starts, targets, obstacles and sensor draws. The mean of the
per-episode difference of their search times then carries none of the spread between episodes,
and a difference of a few steps is measurable: on 500 episodes of a paper scenario its standard
error is 1.3-4.9 steps (docs/results.md, "The nine scenarios").
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from runtime.commandline import given
from runtime.mission import scenario
from runtime.policies.identity import model_identity
from trainer.evaluate import for_policy, run
from trainer.reproduce import PAPER_T1, PAPER_T2, TABLES

PAPER_SCENARIOS = (*TABLES[2], *TABLES[1])
"""The nine paper scenarios in the paper's order: Table 2 (c2..c4), then Table 1 (t1..t6)."""


def scenario_names(arg: str) -> list[str]:
    """``paper`` for the nine paper scenarios, else a comma-separated list of named scenarios."""
    names = list(PAPER_SCENARIOS) if arg == "paper" else [s.strip() for s in arg.split(",") if s.strip()]
    if not names:
        raise ValueError("--scenario names no scenario")
    return names


def paired(a: dict[str, np.ndarray], b: dict[str, np.ndarray], protocol: str) -> dict[str, Any]:
    """Per-episode outcomes ``a`` and ``b`` of two policies on the same episodes, compared:
    both means, the mean difference ``a - b`` and its standard error, accuracies, collision
    rates and the share of episodes that end at the same step."""
    if not np.array_equal(a["episode"], b["episode"]):
        raise ValueError("a paired comparison needs both policies on the same episodes")
    key, ok = ("search_time", "success") if protocol == "paper" else ("field_time", "field_success")
    ta, tb = np.asarray(a[key], np.float64), np.asarray(b[key], np.float64)
    d = ta - tb
    n = len(d)
    return {
        "episodes": n,
        "first_episode": int(a["episode"][0]),
        "policy_mean": float(ta.mean()),
        "against_mean": float(tb.mean()),
        "diff": float(d.mean()),
        "se": float(d.std(ddof=1) / np.sqrt(n)) if n > 1 else float("nan"),
        "policy_accuracy": float(np.mean(a[ok])),
        "against_accuracy": float(np.mean(b[ok])),
        "policy_collisions": float(np.mean(a["collided"])),
        "against_collisions": float(np.mean(b["collided"])),
        "same_end": float(np.mean(d == 0)),
    }


def compare(
    scenarios: Sequence[str],
    policy: str,
    against: str,
    episodes: Sequence[int],
    fusion: str | None = None,
    protocol: str | None = None,
    model: str | None = None,
    against_model: str | None = None,
    collision_rule: str | None = None,
    workers: int = 2,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """One :func:`paired` row per scenario: ``policy`` against ``against`` on ``episodes``.

    Both sides run under one fusion mode: ``fusion`` if given, else a ``ddqn`` side's model's
    (the first side's where both are ``ddqn``; a second model of another mode is refused)."""
    if against_model is not None and against != "ddqn":
        raise ValueError("--against-model applies to --against ddqn only")
    overrides = given(fusion=fusion, protocol=protocol, collision_rule=collision_rule)
    rows = []
    for name in scenarios:
        base = scenario(name, **overrides)
        mode = fusion
        for side, side_model in ((policy, model), (against, against_model)):
            if mode is None and side == "ddqn":  # a model brings its own fusion mode
                mode = for_policy(base, side, side_model, False)[0].fusion
        one = base.replace(fusion=mode) if mode is not None else base
        cfg_a, kw_a = for_policy(one, policy, model, True)
        cfg_b, kw_b = for_policy(one, against, against_model, True)
        a = run(cfg_a, policy, episodes, workers=workers, progress=progress, policy_kwargs=kw_a)
        b = run(cfg_b, against, episodes, workers=workers, progress=progress, policy_kwargs=kw_b)
        rows.append(
            {
                "scenario": name,
                "policy": policy,
                "against": against,
                "policy_fusion": cfg_a.fusion,
                "against_fusion": cfg_b.fusion,
                "protocol": base.protocol,
                **(_named("model", kw_a)),
                **(_named("against_model", kw_b)),
                **paired(a, b, base.protocol),
            }
        )
    return rows


def _named(key: str, kw: dict) -> dict:
    """``{key: path, key_sha256: hash}`` of the model a policy ran, none without one."""
    if "model" not in kw:
        return {}
    ident = model_identity(kw["model"])
    return {key: ident["model"], f"{key}_sha256": ident["model_sha256"]}


def format_rows(rows: Sequence[dict[str, Any]], policy: str, against: str) -> str:
    """The comparison as a plain-text table, one line per scenario."""
    head = (
        f"{'scenario':10s} {policy:>14s} {against:>14s}   {'difference ± s.e.':>18s} {'success %':>13s} "
        f"{'same time':>9s}"
    )
    lines = [head]
    for r in rows:
        lines.append(
            f"{r['scenario']:10s} {r['policy_mean']:14.1f} {r['against_mean']:14.1f}   "
            f"{r['diff']:+9.1f} ± {r['se']:<6.1f} "
            f"{100 * r['policy_accuracy']:5.1f} / {100 * r['against_accuracy']:5.1f} "
            f"{100 * r['same_end']:8.0f}%"
        )
    if rows:
        r = rows[0]
        for side, name in (("model", policy), ("against_model", against)):
            if r.get(side):
                lines.append(f"{name}: model {r[side]} (sha256 {r[side + '_sha256']})")
        last = r["first_episode"] + r["episodes"] - 1
        lines.append(
            f"episodes {r['first_episode']}..{last} of each scenario, {r['protocol']} protocol; "
            f"difference = {policy} - {against} search time, per episode, then averaged; success % = "
            f"{policy} / {against}; same time = episodes both end at the same step"
        )
    return "\n".join(lines)


def _csbdrl(name: str) -> float | None:
    if name in PAPER_T2:
        return float(PAPER_T2[name]["CSBDRL"][0])
    return float(PAPER_T1[name][0]) if name in PAPER_T1 else None


def plot(rows: Sequence[dict[str, Any]], path: Path, policy: str, against: str) -> Path:
    """Bars of both policies' mean search times per scenario (the first with the standard error
    of the paired difference as its error bar), the paper's CSBDRL figure as a black tick where
    the scenario is the paper's, and the first policy's accuracy over its bar where it is below
    99.5 %."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if "model" in rows[0]:
        policy = f"{policy} ({Path(rows[0]['model']).name})"
    x = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(max(4.0, 1.1 * len(rows)), 4.5))
    ax.bar(x - 0.2, [r["against_mean"] for r in rows], 0.4, color="0.75", label=against)
    mean = [r["policy_mean"] for r in rows]
    ax.bar(x + 0.2, mean, 0.4, yerr=[r["se"] for r in rows], capsize=2, label=policy)
    for xi, m, r in zip(x, mean, rows, strict=True):
        if r["policy_accuracy"] < 0.995:
            ax.text(
                xi + 0.2, m + 8, f"{100 * r['policy_accuracy']:.1f}%", ha="center", fontsize=6, rotation=90
            )
    paper = [(xi, _csbdrl(r["scenario"])) for xi, r in zip(x, rows, strict=True)]
    paper = [(xi, v) for xi, v in paper if v is not None]
    if paper:
        ax.scatter(*zip(*paper, strict=True), marker="_", s=600, color="k", zorder=3, label="paper CSBDRL")
    ax.set_xticks(x, [r["scenario"].removeprefix("paper-") for r in rows])
    ax.set_ylabel("mean search time (steps)")
    r0 = rows[0]
    ax.set_title(
        f"episodes {r0['first_episode']}..{r0['first_episode'] + r0['episodes'] - 1}, {r0['protocol']} protocol, "
        f"{r0['policy_fusion']} fusion; error bars: s.e. of the paired difference",
        fontsize=9,
    )
    ax.legend(loc="upper left", fontsize=8, ncol=3)
    ax.set_ylim(0, max(max(mean), max(r["against_mean"] for r in rows)) * 1.25)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
