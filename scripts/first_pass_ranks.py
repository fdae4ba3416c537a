"""Where a target missed on the first pass ranks in its finder's map (docs/results.md, "The revisit
rule").

    python scripts/first_pass_ranks.py paper-c3 200

Plays episodes 900000..900000+K-1 of the scenario (evidence fusion) with the look-again rule.
When a vehicle finishes its first pass, it prints the undecided cells of its own strip below a few
thresholds of ``T`` (its own map) and, for each target of the strip that no vehicle has declared,
the target's ``T`` and rank: how many undecided cells of the strip have a lower ``T``.
"""

from __future__ import annotations

import sys

import numpy as np

from runtime.policies.lookagain import LookAgainPolicy
from sim_bridge.batch import BatchCore
from sim_bridge.scenarios import episode_seed, scenario

START, BATCH = 900000, 50


def main(name: str, k: int) -> None:
    cfg = scenario(name, fusion="evidence")
    core, n = BatchCore(cfg, BATCH), cfg.n_vehicles
    thr = float(core.thr)
    below: dict[int, list[int]] = {x: [] for x in (-3, -2, -1, 0, 1, 2)}
    ranks, ends = [], []
    for start in range(START, START + k, BATCH):
        episodes = list(range(start, start + BATCH))
        core.reset([episode_seed(cfg.name, e) for e in episodes], index=range(BATCH))
        policy, seen = LookAgainPolicy(), np.zeros((BATCH, n), dtype=bool)
        while not core.done.all():
            actions = policy.act(core.situation()).reshape(BATCH, n)
            first_done = (policy.index >= policy.pass_end).reshape(BATCH, n) & ~core.done[:, None]
            for b, i in zip(*np.nonzero(first_done & ~seen), strict=True):
                seen[b, i] = True
                x0, x1 = policy.strip[b * n + i]
                maps = core.belief(b)
                t = maps[i][:, x0:x1]
                undecided = t > -thr
                ends.append(int(core.t[b]))
                for x, counts in below.items():
                    counts.append(int((undecided & (t < x)).sum()))
                for tx, ty in core.targets[b]:
                    if x0 <= tx < x1 and not (maps[:, ty, tx] <= -thr).any():
                        tt = t[ty, tx - x0]
                        ranks.append(
                            (
                                episodes[b],
                                int(core.t[b]),
                                round(float(tt), 2),
                                int((undecided & (t < tt)).sum()),
                            )
                        )
            core.step(actions)
    print(f"{name}: first passes end at step {np.mean(ends):.1f} on average ({min(ends)}..{max(ends)})")
    for x, counts in below.items():
        print(f"  undecided cells of the own strip with T < {x}: mean {np.mean(counts):.1f}")
    print(f"  targets undeclared when their strip's first pass ended: {len(ranks)} (episode, step, T, rank)")
    for r in ranks:
        print("   ", r)


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]))
