"""A datum search: the probability-ordered sweep against the uniform sweeps on a chart mission
with a datum (docs/missions.md, "What is known beforehand").

For each policy it plays episodes of the mission under the paper protocol (the episode ends
when every target is declared in some boat's map, at ``p_bar``) and records, for every target,
the step it was first declared: the mean time to find (all targets) and its paired difference
against the lawnmower, and the POD curve search planners plot (the share of targets declared by
step k). Writes ``--png`` (the POD curves) and prints a table and the machine; nothing passes or
fails here.

    python bench/datum_search.py --mission examples/bay.geojson --episodes 200 --first-episode 0
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import machine
from tqdm import tqdm

from runtime.mission import chart_mission, episode_seed
from runtime.policies import make_policy
from sim_bridge.batch import BatchCore
from sim_bridge.chart import area_file


def detection_steps(mc, policy: str, episodes: list[int], batch: int = 25) -> np.ndarray:
    """(episodes, targets): the step each target was first declared in some boat's map (k_max
    + 1 where never)."""
    out = []
    pad = mc.obs.pad
    wp = mc.width + 2 * pad
    for i in tqdm(range(0, len(episodes), batch), desc=policy, leave=False):
        eps = episodes[i : i + batch]
        core = BatchCore(mc, len(eps))
        core.reset([episode_seed(mc.name, e) for e in eps], index=range(len(eps)))
        pol = make_policy(policy)
        flat = (core.targets[..., 1] + pad) * wp + core.targets[..., 0] + pad  # (B, m)
        first = np.full(flat.shape, mc.k_max + 1)
        k = 0
        while not core.done.all():
            core.step(pol.act(core.situation()).reshape(core.B, core.N))
            k += 1
            t = np.take_along_axis(core.beliefs.logodds.min(1), flat, axis=1)  # (B, m) the most sure map
            seen = (t <= -mc.sensor.threshold) & (first > k)
            first[seen] = k
        out.append(first)
    return np.concatenate(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", default="examples/bay.geojson")
    ap.add_argument("--policies", default="probsweep,lawnmower,finish")
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--first-episode", type=int, default=0)
    ap.add_argument("--png", type=Path, default=Path("out/datum_pod.png"))
    a = ap.parse_args()
    print(machine())
    area = area_file(a.mission, tempfile.mkdtemp())
    mc = chart_mission(area, protocol="paper")
    eps = list(range(a.first_episode, a.first_episode + a.episodes))
    found = {p: detection_steps(mc, p, eps) for p in a.policies.split(",")}
    base = found.get("lawnmower")
    print(
        f"{mc.name}: {mc.cells} water cells, {mc.n_vehicles} boats, {mc.n_targets} targets, k_max {mc.k_max}, "
        f"episodes {eps[0]}..{eps[-1]}, paper protocol"
    )
    print(
        "| policy | time to find (all targets) | median | paired against the lawnmower | targets found by 100 / 200 / 400 |"
    )
    print("|---|---|---|---|---|")
    for p, f in found.items():
        t = np.minimum(f.max(1), mc.k_max)
        pair = ""
        if base is not None and p != "lawnmower":
            d = t - np.minimum(base.max(1), mc.k_max)
            pair = f"{d.mean():+.1f} ± {d.std(ddof=1) / np.sqrt(len(d)):.1f}"
        pods = " / ".join(f"{100 * (f <= k).mean():.1f} %" for k in (100, 200, 400))
        print(f"| {p} | {t.mean():.1f} | {np.median(t):.0f} | {pair} | {pods} |")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    ks = np.arange(mc.k_max + 1)
    for p, f in found.items():
        ax.plot(ks, [(f <= k).mean() for k in ks], label=p)
    ax.set_xlabel("step")
    ax.set_ylabel("targets declared (POD)")
    ax.set_title(f"{mc.name}: probability of detection over time, {len(eps)} episodes")
    ax.set_xlim(0, min(mc.k_max, int(max(np.minimum(f.max(), mc.k_max) for f in found.values())) + 20))
    ax.grid(alpha=0.3)
    ax.legend()
    a.png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.png, dpi=110, bbox_inches="tight")
    print(f"POD curves: {a.png}")


if __name__ == "__main__":
    main()
