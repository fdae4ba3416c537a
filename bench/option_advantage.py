"""What leaving the finish rule for one option is worth: paired counterfactual rollouts.

A learned choice among the options (``trainer/options_ddqn.py``) can beat the finish rule only
where some option, flown once and followed by the rule, ends the mission sooner than the rule
itself. This measures that worth directly, with no network: for a state reached by the rule
(episode ``e`` of the scenario, the rule flown to step ``k``), one vehicle takes each of the 24
goal options in turn (every other vehicle, and that vehicle after its option, fly the rule) and
the mission runs to the field protocol's end. The branches share their random numbers: every
slot of the batch replays the same episode to step ``k`` (same seed, same episode), and at ``k``
the sensing noise of all branches of one *stream* is reseeded alike, so that the branches differ
only by the option taken (common random numbers). Streams differ in the noise after ``k``.

Per state, per option: the advantage ``A = T(rule) - T(option, then rule)`` in steps of the field
completion time (positive: the option ends the mission sooner), its mean over the streams; per
state, the noise a single return carries (the standard deviation of ``T(rule)`` over the
streams). Printed: the distribution of the best option's advantage, of its paired standard
error, the best option chosen on half the streams measured on the other half (the best of 24
noisy means is biased upwards; the held-out figure is not), the share of states where an option
beats the rule by more than 2 s.e., and the noise. Figures and the machine; nothing passes or
fails. docs/results.md ("Over options") reports this run:

    python bench/option_advantage.py --scenario paper-c2 --first-episode 900200 --episodes 6 \
        --steps 100,200,260 --streams 8
"""

from __future__ import annotations

import argparse  # a benchmark script, not the product CLI
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import machine

from runtime.mission import episode_seed
from runtime.options import GOAL_OPTIONS, RULE_OPTION
from runtime.policies.base import Situation
from runtime.policies.options import OptionPolicy
from sim_bridge.batch import BatchCore
from trainer.options_config import OptionTrainConfig


class BranchPolicy(OptionPolicy):
    """The rule everywhere, except that at step ``k`` vehicle ``v`` of slot ``b`` takes goal
    option ``branch[b]`` (the rule option where that one is not offered, or for ``branch < 0``)."""

    def __init__(self, k: int, v: int, branch: np.ndarray) -> None:
        super().__init__()
        self.k, self.v, self.branch = k, v, branch
        self.offered = np.ones(len(branch), dtype=bool)

    def due(self, s: Situation) -> np.ndarray:
        self.force = (s.step == self.k) & (s.vehicle == self.v)
        return super().due(s) | self.force

    def choose(self, s: Situation, rows: np.ndarray, goals: np.ndarray, available: np.ndarray) -> np.ndarray:
        pick = np.full(rows.size, RULE_OPTION)
        for i in np.flatnonzero(self.force[rows]):
            slot = rows[i] // s.n_vehicles
            j = self.branch[slot]
            if j >= 0:
                self.offered[slot] = bool(available[i, j])
                pick[i] = j if available[i, j] else RULE_OPTION
        return pick


def branch_times(core: BatchCore, e: int, k: int, v: int, streams: int) -> tuple[np.ndarray, np.ndarray]:
    """(streams, 1 + GOAL_OPTIONS) field times from state (``e``, ``k``): column 0 the rule,
    column ``1 + j`` goal option ``j`` (NaN where it is not offered); and whether each ended right."""
    cfg, width = core.cfg, 1 + GOAL_OPTIONS
    branch = np.tile(np.arange(-1, GOAL_OPTIONS), streams)
    core.reset([episode_seed(cfg.name, e)] * core.B)
    policy = BranchPolicy(k, v, branch)
    while not core.done.all():
        if core.steps[0] == k:  # the same noise for every branch of a stream from here on
            for b in range(core.B):
                core.rngs[b] = np.random.default_rng([e, k, b // width])
        core.step(policy.act(core.situation()).reshape(core.B, core.N))
    out = core.outcomes()
    t = out["field_time"].astype(np.float64)
    t[~policy.offered] = np.nan
    return t.reshape(streams, width), out["field_success"].reshape(streams, width)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-c2")
    ap.add_argument("--first-episode", type=int, default=900_200)
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--steps", default="0,100,200,260", help="branch steps k, comma-separated")
    ap.add_argument("--streams", type=int, default=4)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    cfg = OptionTrainConfig().mission(a.scenario)
    steps = [int(x) for x in a.steps.split(",")]
    core = BatchCore(cfg, a.streams * (1 + GOAL_OPTIONS))
    print(f"{a.scenario}, field protocol, {a.streams} noise streams a state; {machine()}", flush=True)
    rows = []
    for e in range(a.first_episode, a.first_episode + a.episodes):
        for k in steps:
            t0 = time.perf_counter()
            v = e % core.N
            t, ok = branch_times(core, e, k, v, a.streams)
            adv = t[:, :1] - t[:, 1:]  # (streams, 24)
            mean = np.nanmean(adv, axis=0)
            se = np.nanstd(adv, axis=0, ddof=1) / np.sqrt(a.streams)
            best = int(np.nanargmax(mean))
            half = a.streams // 2  # the best of 24 noisy means is biased up: choose on half,
            pick = int(np.nanargmax(np.nanmean(adv[:half], axis=0)))  # measure on the rest
            row = {
                "episode": e,
                "k": k,
                "vehicle": v,
                "rule_mean": float(t[:, 0].mean()),
                "rule_sd": float(t[:, 0].std(ddof=1)),
                "best_option": best,
                "best_adv": float(mean[best]),
                "best_se": float(se[best]),
                "picked_adv": float(np.nanmean(adv[half:, pick])),
                "median_adv": float(np.nanmedian(mean)),
                "worst_adv": float(np.nanmin(mean)),
                "wrong": int((~ok).sum()),
                "wall_s": time.perf_counter() - t0,
            }
            rows.append(row)
            print(
                f"e {e} k {k:3d} v {v}: rule {row['rule_mean']:6.1f} (sd {row['rule_sd']:5.1f}); best option "
                f"{best:2d} {row['best_adv']:+6.1f} +- {row['best_se']:4.1f} (held out {row['picked_adv']:+6.1f}); median {row['median_adv']:+6.1f}, "
                f"worst {row['worst_adv']:+6.1f}  ({row['wall_s']:.0f} s)",
                flush=True,
            )
    for k in steps:
        sub = [r for r in rows if r["k"] == k]
        best = np.array([r["best_adv"] for r in sub])
        se = np.array([r["best_se"] for r in sub])
        print(
            f"k {k:3d}: best option's advantage mean {best.mean():+.1f} (median {np.median(best):+.1f}, "
            f"max {best.max():+.1f}); chosen on half the streams, on the rest "
            f"{np.mean([r['picked_adv'] for r in sub]):+.1f}; > 2 s.e. in {int((best > 2 * se).sum())}/{len(sub)} states; "
            f"median option {np.mean([r['median_adv'] for r in sub]):+.1f}; "
            f"noise sd of T(rule) {np.mean([r['rule_sd'] for r in sub]):.1f}"
        )
    if a.json:
        a.json.write_text(json.dumps({"scenario": a.scenario, "streams": a.streams, "rows": rows}))


if __name__ == "__main__":
    main()
