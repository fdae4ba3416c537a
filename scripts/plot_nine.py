"""Mean search time on the nine paper scenarios: policies from ``paired_eval.py`` JSON files beside
the lawnmower they were paired with and the paper's CSBDRL (docs/results.md).

    python scripts/plot_nine.py docs/img/nine_scenarios.png "DDQN (shipped)=out/paired_ddqn_fewest.json" \
        "revisit rule=out/paired_revisit_fewest.json"

Each bar is a policy's mean over the file's episodes, with the standard error of its paired
difference to the lawnmower as the error bar; a grey bar is the lawnmower (from the first file);
a black tick is the paper's CSBDRL figure. The labels above the bars are the policy's accuracy
where it is below 99.5 %.
"""

from __future__ import annotations

import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from paired_eval import SCENARIOS  # the files' own scenario list (scripts/ is on sys.path)

from trainer.reproduce import PAPER_T1, PAPER_T2


def csbdrl(name: str) -> float:
    return float(PAPER_T2[name]["CSBDRL"][0] if name in PAPER_T2 else PAPER_T1[name][0])


def main(out: str, runs: list[str]) -> None:
    series = []
    for arg in runs:
        label, _, path = arg.partition("=")
        if not path:
            sys.exit(f"expected LABEL=FILE.json, got {arg!r}")
        try:
            with open(path) as f:
                rows = json.load(f)
        except (OSError, ValueError) as e:
            sys.exit(f"{path}: {e}")
        missing = [s for s in SCENARIOS if s not in rows]
        if missing:
            sys.exit(f"{path}: no rows for {', '.join(missing)}")
        series.append((label, rows))
    x = np.arange(len(SCENARIOS))
    width = 0.8 / (len(series) + 1)
    fig, ax = plt.subplots(figsize=(10, 4.5))
    lawn = [series[0][1][s]["lawnmower"] for s in SCENARIOS]
    ax.bar(x - 0.4 + width / 2, lawn, width, color="0.75", label="lawnmower")
    for k, (label, rows) in enumerate(series, start=1):
        mean = [rows[s]["policy"] for s in SCENARIOS]
        se = [rows[s]["se"] for s in SCENARIOS]
        pos = x - 0.4 + (k + 0.5) * width
        ax.bar(pos, mean, width, yerr=se, capsize=2, label=label)
        for p, m, s in zip(pos, mean, SCENARIOS, strict=True):
            acc = 100 * rows[s]["policy_accuracy"]
            if acc < 99.5:
                ax.text(p, m + 8, f"{acc:.1f}%", ha="center", va="bottom", fontsize=6, rotation=90)
    ax.scatter(
        x, [csbdrl(s) for s in SCENARIOS], marker="_", s=600, color="k", zorder=3, label="paper CSBDRL"
    )
    ax.set_xticks(x, [s.removeprefix("paper-") for s in SCENARIOS])
    ax.set_ylabel("mean search time (steps)")
    ax.set_title(
        "paper protocol, evidence fusion; error bars: s.e. of the paired difference to the lawnmower"
    )
    ax.legend(loc="upper left", fontsize=8, ncol=2)
    ax.set_ylim(0, max(lawn) * 1.25)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(out)


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit("usage: plot_nine.py OUT.png LABEL=paired.json [LABEL=paired.json ...]")
    main(sys.argv[1], sys.argv[2:])
