"""What the revisit rule's pass back has to find, and how often it does (docs/results.md, "paper-t1").

    python scripts/pass_back_classes.py paper-t1 910000 4000

Plays episodes START..START+K-1 of the scenario (paper protocol, evidence fusion) with the revisit
rule, on both cores. At the first step at which every vehicle of an unfinished episode is in its
pass back, it looks at the targets no vehicle has declared yet, each in the map of the vehicle
whose strip holds it, and files the episode by the least target-like of them: *strong* (its owner
holds it as a suspect, ``T < -REVISIT_TAU``), *weak* (``-REVISIT_TAU <= T < REVISIT_WEAK``: a weak
suspect, chased only once the strip has no suspect left) or *beyond* (``T >= REVISIT_WEAK``: the
rule never goes back for it; only the shifted sweep can). It prints each class's episode count,
how many of them failed, and the mean number of the owner's suspects and weak suspects at that
step (the competition the missed target has).
"""

from __future__ import annotations

import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from runtime.policies.revisit import REVISIT_TAU, REVISIT_WEAK, RevisitPolicy
from sim_bridge.batch import BatchCore
from sim_bridge.scenarios import episode_seed, scenario

BATCH = 50
CLASSES = ("strong", "weak", "beyond")


def _chunk(args: tuple[str, list[int]]) -> list[tuple[int, int, int, bool]]:
    """(class, suspects, weak suspects, success) of each episode that reached the pass back."""
    name, episodes = args
    cfg = scenario(name, fusion="evidence", protocol="paper")
    core, n, pad = BatchCore(cfg, len(episodes)), cfg.n_vehicles, cfg.obs.pad
    core.reset([episode_seed(cfg.name, e) for e in episodes])
    policy, thr = RevisitPolicy(), float(core.thr)
    tx, ty = core.targets[..., 0], core.targets[..., 1]
    flat = (ty + pad) * core.Wp + tx + pad  # (B, m)
    found: dict[int, tuple[int, int, int]] = {}
    while not core.done.all():
        actions = policy.act(core.situation()).reshape(core.B, n)
        back = (policy.index >= policy.pass_end).reshape(core.B, n).all(1) & ~core.done
        for b in np.flatnonzero(back):
            if b in found:
                continue
            strips = policy.strip[b * n : (b + 1) * n]
            t_all = core.T[b][:, flat[b]]  # (N, m)
            owner = np.argmax((strips[:, :1] <= tx[b]) & (tx[b] < strips[:, 1:]), axis=0)
            t_own = t_all[owner, np.arange(cfg.n_targets)]
            undeclared = t_all.min(0) > -thr
            worst = float(t_own[undeclared].max())
            cls = 0 if worst < -REVISIT_TAU else 1 if worst < REVISIT_WEAK else 2
            i = int(owner[undeclared][np.argmax(t_own[undeclared])])
            x0, x1 = strips[i]
            mine = core.T[b, i].reshape(core.Hp, core.Wp)[pad:-pad, pad + x0 : pad + x1]
            undecided = np.abs(mine) < thr
            strong = int((undecided & (mine < -REVISIT_TAU)).sum())
            weak = int((undecided & (mine >= -REVISIT_TAU) & (mine < REVISIT_WEAK)).sum())
            found[int(b)] = (cls, strong, weak)
        core.step(actions)
    ok = core.found_step >= 0
    return [(*found[b], bool(ok[b])) for b in sorted(found)]


def main(name: str, start: int, k: int) -> None:
    episodes = list(range(start, start + k))
    chunks = [(name, episodes[i : i + BATCH]) for i in range(0, k, BATCH)]
    with ProcessPoolExecutor(max_workers=2) as pool:
        rows = np.array([r for part in pool.map(_chunk, chunks) for r in part], dtype=np.int64)
    print(f"{name}, episodes {start}..{start + k - 1}: {len(rows)} reached the pass back unfinished")
    for c, label in enumerate(CLASSES):
        sel = rows[rows[:, 0] == c] if len(rows) else rows
        if len(sel) == 0:
            print(f"  {label:7s}:    0 episodes")
            continue
        print(
            f"  {label:7s}: {len(sel):4d} episodes, {int((sel[:, 3] == 0).sum()):3d} failed; the owner's "
            f"suspects {sel[:, 1].mean():.1f}, weak suspects {sel[:, 2].mean():.1f}"
        )


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]))
