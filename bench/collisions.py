"""Collisions and search time under the two collision rules, every policy, the nine paper
scenarios (docs/results.md, "Collision rule").

Evidence fusion, the paper protocol by default (``--protocol field`` for the field's). For each
(rule, scenario, policy) cell one JSON line goes to ``--out`` as it ends (so a long run can be
read part way), with every episode's search time; ``--table`` prints the Markdown table of a
finished file: per policy the episodes with a collision, the sum of the nine mean times and the
paired change (joint minus paper, same episodes) with its standard error. Figures and the
machine; nothing passes or fails here.

    python bench/collisions.py --first-episode 100000 --episodes 500
    python bench/collisions.py --table out/collisions.jsonl
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from field_completion import ORDER, SCENARIOS, read_rows
from machine import machine

from runtime.mission import COLLISION_RULES, scenario
from trainer.evaluate import for_policy, run, summarize


def table(rows: list[dict]) -> str:
    """Markdown: one row per (policy, protocol, episode set)."""
    order = {p: i for i, p in enumerate(ORDER)}
    by = {(r["policy"], r["protocol"], r["first_episode"], r["rule"], r["scenario"]): r for r in rows}
    sets = sorted(
        {(r["policy"], r["protocol"], r["first_episode"], r["episodes"]) for r in rows},
        key=lambda k: (k[1], order.get(k[0], len(order)), -k[2]),
    )
    out = [
        "| policy | protocol | episodes | collision episodes, paper rule | joint rule "
        "| sum of nine mean times, paper rule | joint rule | paired change (joint - paper) "
        "| failures, paper rule | joint rule |",
        "|" + "---|" * 10,
    ]
    for pol, protocol, first, n in sets:
        cells = {
            rule: [by.get((pol, protocol, first, rule, s)) for s in SCENARIOS] for rule in COLLISION_RULES
        }
        if any(c is None for rs in cells.values() for c in rs):
            continue  # an unfinished set
        coll = {rule: sum(c["collisions"] for c in rs) for rule, rs in cells.items()}
        total = {rule: sum(c["search_time_mean"] for c in rs) for rule, rs in cells.items()}
        fail = {rule: sum(c["failures"] for c in rs) for rule, rs in cells.items()}
        # the sum of nine paired means; its variance is the sum of the nine variances
        diffs = [
            np.subtract(j["times"], p["times"]) for j, p in zip(cells["joint"], cells["paper"], strict=True)
        ]
        change = sum(float(d.mean()) for d in diffs)
        se = float(np.sqrt(sum(d.var(ddof=1) / d.size for d in diffs)))
        out.append(
            f"| {pol} | {protocol} | {first}..{first + n - 1} | {coll['paper']} of {9 * n} | "
            f"{coll['joint']} | {total['paper']:.1f} | {total['joint']:.1f} | {change:+.1f} ± {se:.1f} | "
            f"{fail['paper']} | {fail['joint']} |"
        )
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policies", default=",".join(ORDER))
    ap.add_argument("--rules", default=",".join(COLLISION_RULES))
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--protocol", choices=["paper", "field"], default="paper")
    ap.add_argument("--first-episode", type=int, default=100000)
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("out/collisions.jsonl"))
    ap.add_argument("--table", type=Path, default=None, help="print the table of this JSON-lines file")
    a = ap.parse_args()
    if a.table is not None:
        print(table(read_rows(a.table)))
        return
    print(machine())
    a.out.parent.mkdir(parents=True, exist_ok=True)
    episodes = range(a.first_episode, a.first_episode + a.episodes)
    for pol in a.policies.split(","):
        for name in a.scenarios.split(","):
            for rule in a.rules.split(","):
                base = scenario(name, fusion="evidence", protocol=a.protocol, collision_rule=rule)
                cfg, kwargs = for_policy(base, pol, None, True)
                res = run(cfg, pol, episodes, workers=a.workers, policy_kwargs=kwargs, progress=False)
                row = summarize(res, cfg, pol)
                times = res["search_time"] if a.protocol == "paper" else res["field_time"]
                row.update(
                    rule=rule,
                    first_episode=a.first_episode,
                    collisions=int(res["collided"].sum()),
                    collided_episodes=[int(e) for e in res["episode"][res["collided"]]],
                    times=[int(t) for t in times],
                )
                with a.out.open("a") as f:
                    f.write(json.dumps(row) + "\n")
                print(
                    f"{pol} {name} {rule}: mean {row['search_time_mean']:.1f} failures {row['failures']} "
                    f"collisions {row['collisions']}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
