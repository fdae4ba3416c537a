"""Paired comparison of a ddqn model with the lawnmower, episode by episode (docs/results.md).

    python scripts/paired_eval.py models/ddqn.onnx 500 out/paired.json

For each of the nine paper scenarios, episodes 0..K-1 under evidence fusion: both policies'
mean search time, the mean of the per-episode difference with its standard error, accuracies,
the model's collision rate and the share of episodes that end at the same step.
"""

from __future__ import annotations

import json
import sys

import numpy as np

from sim_bridge.scenarios import scenario
from trainer.evaluate import for_policy, run

SCENARIOS = ["paper-c2", "paper-c3", "paper-c4"] + [f"paper-t{i}" for i in range(1, 7)]


def main(model: str, k: int, out: str) -> None:
    rows = {}
    for name in SCENARIOS:
        base = scenario(name, fusion="evidence")
        cfg, kw = for_policy(base, "ddqn", model, fusion_given=True)
        a = run(cfg, "ddqn", range(k), workers=2, progress=False, policy_kwargs=kw)
        b = run(base, "lawnmower", range(k), workers=2, progress=False)
        d = (a["search_time"] - b["search_time"]).astype(np.float64)
        rows[name] = {
            "ddqn": float(a["search_time"].mean()),
            "lawnmower": float(b["search_time"].mean()),
            "diff": float(d.mean()),
            "se": float(d.std(ddof=1) / np.sqrt(k)),
            "ddqn_accuracy": float(a["success"].mean()),
            "lawnmower_accuracy": float(b["success"].mean()),
            "ddqn_collisions": float(a["collided"].mean()),
            "same_end": float((d == 0).mean()),
        }
        print(name, {key: round(v, 3) for key, v in rows[name].items()}, flush=True)
    with open(out, "w") as f:
        json.dump(rows, f, indent=1)


if __name__ == "__main__":
    if len(sys.argv) != 4:
        sys.exit("usage: paired_eval.py MODEL EPISODES OUT.json")
    main(sys.argv[1], int(sys.argv[2]), sys.argv[3])
