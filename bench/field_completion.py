"""Field completion on the nine paper scenarios: the completion test's time, p90 and success for
each policy, beside the full-sweep time (docs/results.md, "Field completion").

Evidence fusion, the field protocol (``k_max`` twice the paper's), the default confidence
(<= 1 % false declaration, <= 1 % missed target). Each (scenario, policy) cell is appended to
``--out`` (JSON lines) as it ends, so a long run can be read part way; ``--table`` prints the
Markdown table of a finished file. Figures and the machine; nothing passes or fails here.

    python bench/field_completion.py --policies finish,revisit --first-episode 100000 --episodes 500
    python bench/field_completion.py --table out/field.jsonl
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import machine

from runtime.mission import COLLISION_RULES, scenario
from trainer.evaluate import for_policy, run, summarize
from trainer.reproduce import TABLES

SCENARIOS = TABLES[1] + TABLES[2]
ORDER = ("finish", "revisit", "lookagain", "lawnmower", "coverage", "ddqn", "random")
"""The table's rows: the best rule first, then the others as docs/results.md lists them."""


def read_rows(path: Path) -> list[dict]:
    """The rows of a JSON-lines file these benches write."""
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def table(rows: list[dict]) -> str:
    """Markdown: one row per (policy, episode set), one cell per scenario: mean / p90 (success)."""
    order = {p: i for i, p in enumerate(ORDER)}
    sets = sorted(
        {(r["policy"], r["first_episode"], r["episodes"]) for r in rows},
        key=lambda k: (order.get(k[0], len(order)), -k[1]),
    )
    by = {(r["policy"], r["first_episode"], r["scenario"]): r for r in rows}
    sweep = {r["scenario"]: r["full_sweep"] for r in rows}
    head = "| policy | episodes | " + " | ".join(SCENARIOS) + " |"
    out = [head, "|" + "---|" * (len(SCENARIOS) + 2)]
    out.append("| full sweep | | " + " | ".join(str(sweep.get(s, "")) for s in SCENARIOS) + " |")
    for pol, first, n in sets:
        cells = []
        for s in SCENARIOS:
            r = by.get((pol, first, s))
            cells.append(
                ""
                if r is None
                else f"{r['search_time_mean']:.0f} / {r['search_time_p90']:.0f} "
                f"({100 * r['accuracy']:.1f} %{', ' + str(r['collisions']) + ' coll.' if r['collisions'] else ''})"
            )
        out.append(f"| {pol} | {first}..{first + n - 1} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policies", default="finish")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--first-episode", type=int, default=100000)
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--collision-rule", choices=COLLISION_RULES, default="joint")
    ap.add_argument("--out", type=Path, default=Path("out/field.jsonl"))
    ap.add_argument("--table", type=Path, default=None, help="print the table of this JSON-lines file")
    a = ap.parse_args()
    if a.table is not None:
        print(table(read_rows(a.table)))
        return
    print(machine())
    a.out.parent.mkdir(parents=True, exist_ok=True)
    for name in a.scenarios.split(","):
        for pol in a.policies.split(","):
            base = scenario(name, fusion="evidence", protocol="field", collision_rule=a.collision_rule)
            cfg, kwargs = for_policy(base, pol, None, True)
            episodes = range(a.first_episode, a.first_episode + a.episodes)
            res = run(cfg, pol, episodes, workers=a.workers, policy_kwargs=kwargs, progress=False)
            row = summarize(res, cfg, pol)
            row.update(
                first_episode=a.first_episode,
                collisions=int(res["collided"].sum()),
                p_missed_mean=float(res["p_missed"].mean()),
                p_false_mean=float(res["p_false"].mean()),
            )
            with a.out.open("a") as f:
                f.write(json.dumps(row) + "\n")
            print(
                f"{name} {pol}: mean {row['search_time_mean']:.1f} p90 {row['search_time_p90']:.0f} "
                f"success {100 * row['accuracy']:.1f} % collisions {row['collisions']} "
                f"(full sweep {row['full_sweep']})",
                flush=True,
            )


if __name__ == "__main__":
    main()
