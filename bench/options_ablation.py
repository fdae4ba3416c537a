"""The option network against the rules and its ablations, on the same field episodes.

Rows, every one on the same episodes of one scenario (field protocol, evidence fusion, the
default confidence; the step limit 1000): the finish rule; ``greedy`` (the greedy
information-gain choice among the goal options); a uniform random choice among the offered
options (the rule option included); the untrained network of the checkpoint's config (by its
initial bias, the rule everywhere); the trained network; the trained network with what its
input holds of the other boats zeroed (their offsets and goals, and where they have looked).
Each row: mean field time, p90, success, collisions, and the paired difference to the finish
rule +- its standard error. Figures and the machine; nothing passes or fails.

    python bench/options_ablation.py CKPT --scenario paper-c2 --first-episode 100000 --episodes 100
"""

from __future__ import annotations

import argparse  # a benchmark script, not the product CLI
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import machine

from runtime.option_input import input_parts
from runtime.policies.finish import FinishPolicy
from runtime.policies.options import GreedyOptionPolicy, OptionPolicy
from sim_bridge.rollout import run_episodes
from trainer.options_ddqn import LearnedOptionPolicy, greedy_options, load_options, new_network


class RandomOptionPolicy(OptionPolicy):
    """Uniform over the offered options, from each row's own Generator."""

    name = "random options"

    def choose(self, s, rows, goals, available):
        return np.array([s.rngs[r].choice(np.flatnonzero(available[i])) for i, r in enumerate(rows)])


class NoOthersPolicy(LearnedOptionPolicy):
    """The network with the other boats' parts of its input zeroed."""

    name = "network, others zeroed"

    def choose(self, s, rows, goals, available):
        from runtime.option_input import option_input

        x = option_input(s, rows, s.policy_input()[rows], goals, available)
        parts = input_parts(s.spec.size)
        x[:, parts["others"]], x[:, parts["cover"]] = 0.0, 0.0
        return greedy_options(self.q, x, available, self.margin)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt", type=Path)
    ap.add_argument("--scenario", default="paper-c2")
    ap.add_argument("--first-episode", type=int, default=100_000)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    torch.set_num_threads(2)
    tc, q = load_options(a.ckpt)
    cfg = tc.mission(a.scenario)
    episodes = list(range(a.first_episode, a.first_episode + a.episodes))
    rows = [
        ("finish", FinishPolicy()),
        ("greedy", GreedyOptionPolicy()),
        ("random options", RandomOptionPolicy()),
        ("untrained network", LearnedOptionPolicy(new_network(tc).eval(), tc.deviation_margin)),
        ("network", LearnedOptionPolicy(q, tc.deviation_margin)),
        ("network, others zeroed", NoOthersPolicy(q, tc.deviation_margin)),
    ]
    out, base = [], None
    print(f"{a.scenario}, episodes {episodes[0]}..{episodes[-1]}, field protocol; {machine()}")
    for name, pol in rows:
        t0 = time.perf_counter()
        res = run_episodes(cfg, pol, episodes, batch=32)
        t = res["field_time"].astype(np.float64)
        base = t if base is None else base
        d = t - base
        row = {
            "policy": name,
            "mean": float(t.mean()),
            "p90": float(np.percentile(t, 90)),
            "success": float(res["field_success"].mean()),
            "collisions": int(res["collided"].sum()),
            "paired_vs_finish": float(d.mean()),
            "paired_se": float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else 0.0,
            "wall_s": time.perf_counter() - t0,
        }
        out.append(row)
        print(
            f"{name:24s} {row['mean']:7.1f} p90 {row['p90']:5.0f} {100 * row['success']:5.1f} % "
            f"{row['collisions']} coll.  vs finish {row['paired_vs_finish']:+7.1f} +- {row['paired_se']:.1f}"
            f"  ({row['wall_s']:.0f} s)",
            flush=True,
        )
    if a.json:
        a.json.write_text(
            json.dumps({"scenario": a.scenario, "episodes": episodes[:1] + episodes[-1:], "rows": out})
        )


if __name__ == "__main__":
    main()
