"""Paired comparison of a ddqn model (or another policy) with the lawnmower (or the policy named
last), episode by episode (docs/results.md).

    python scripts/paired_eval.py models/ddqn.onnx 500 out/paired.json
    python scripts/paired_eval.py lookagain 500 out/paired_lookagain.json
    python scripts/paired_eval.py models/ddqn.onnx 500 out/paired_vs_la.json lookagain

For each of the nine paper scenarios, episodes 0..K-1 under evidence fusion: both policies'
mean search time, the mean of the per-episode difference with its standard error, accuracies,
the first policy's collision rate and the share of episodes that end at the same step.
"""

from __future__ import annotations

import json
import sys

import numpy as np

from sim_bridge.scenarios import scenario
from trainer.evaluate import for_policy, run

SCENARIOS = ["paper-c2", "paper-c3", "paper-c4"] + [f"paper-t{i}" for i in range(1, 7)]


def main(model: str, k: int, out: str, against: str = "lawnmower") -> None:
    policy = "ddqn" if model.endswith(".onnx") else model
    rows = {}
    for name in SCENARIOS:
        base = scenario(name, fusion="evidence")
        cfg, kw = for_policy(base, policy, model if policy == "ddqn" else None, fusion_given=True)
        a = run(cfg, policy, range(k), workers=2, progress=False, policy_kwargs=kw)
        b = run(base, against, range(k), workers=2, progress=False)
        d = (a["search_time"] - b["search_time"]).astype(np.float64)
        rows[name] = {
            "policy": float(a["search_time"].mean()),
            against: float(b["search_time"].mean()),
            "diff": float(d.mean()),
            "se": float(d.std(ddof=1) / np.sqrt(k)),
            "policy_accuracy": float(a["success"].mean()),
            f"{against}_accuracy": float(b["success"].mean()),
            "policy_collisions": float(a["collided"].mean()),
            "same_end": float((d == 0).mean()),
        }
        print(name, {key: round(v, 3) for key, v in rows[name].items()}, flush=True)
    with open(out, "w") as f:
        json.dump(rows, f, indent=1)


if __name__ == "__main__":
    if len(sys.argv) not in (4, 5):
        sys.exit("usage: paired_eval.py MODEL.onnx|POLICY EPISODES OUT.json [BASELINE]")
    main(sys.argv[1], int(sys.argv[2]), sys.argv[3], *sys.argv[4:])
