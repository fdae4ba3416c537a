"""Training throughput: transitions/s and gradient steps/s of ``trainer.ddqn.train`` (vehicle
steps) or, with ``--options``, of ``trainer.options_ddqn.train`` (decisions over options).

Two runs of the real training loop on one configuration, each in a fresh temporary folder:

* rollouts alone (no gradient step): what the batched core, the policy's forward pass and the
  replay buffer cost per transition;
* the full loop (learning from the first ``--learning-starts`` transitions on,
  ``gradient_steps`` updates of ``batch_size`` every core step), the rate a long run sees.

It prints both rates, gradient steps/s, the hours 1e7 transitions would take at the full rate,
and the machine. With ``--options`` the transitions are option decisions of the run's
``OptionTrainConfig`` defaults (``--steps`` of them; rollouts alone: no update before the end),
and the hours are those of the config's ``total_decisions``. The batched core's step is compiled where numba is installed;
``USV_SWARM_JIT=0`` measures the numpy path. Never fails on time.

    python bench/train_throughput.py [--steps 60000] [--scenario paper-c3,paper-t5,paper-t1]
        [--paper-windows] [--threads 2] [--json out.json]
    python bench/train_throughput.py --options [--steps 20000] [--scenario paper-c2]
"""

from __future__ import annotations

import argparse  # a benchmark script, not the product CLI
import dataclasses
import json
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import machine

from sim_bridge import kernel
from trainer.checkpoint import read_checkpoint
from trainer.ddqn import TrainConfig, train

SCENARIOS = "paper-c3,paper-t5,paper-t1"


def run(tc: object, train_fn: Callable = train, counter: str = "step") -> dict:
    """One run of ``train_fn`` on ``tc`` in a fresh folder: its transitions (the checkpoint's
    ``counter``), gradient steps and wall time."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        final = train_fn(tc, Path(tmp), progress=False)
        wall = time.perf_counter() - t0
        state = read_checkpoint(final)["state"]
    return {"transitions": state[counter], "grad_steps": state["grad_steps"], "wall_s": wall}


def print_rates(rows: dict[str, dict], unit: str, total: int) -> None:
    """Each run's ``unit``/s (stored in its row as ``<unit>_per_s``), gradient steps/s and the
    hours ``total`` of them would take at that rate."""
    print(f"{'loop':10s} {unit + '/s':>14s} {'grad steps/s':>13s} {f'{total:,} {unit}':>20s}")
    for name, r in rows.items():
        rate = r["transitions"] / r["wall_s"]
        r[f"{unit}_per_s"], r["grad_steps_per_s"] = rate, r["grad_steps"] / r["wall_s"]
        print(f"{name:10s} {rate:14,.0f} {r['grad_steps_per_s']:13,.0f} {total / rate / 3600:18.1f} h")


def options_main(args: argparse.Namespace) -> None:
    from runtime.option_input import option_input_size
    from trainer.options_config import OptionTrainConfig
    from trainer.options_ddqn import train as train_options

    names = tuple(args.scenario.split(",")) if args.scenario != SCENARIOS else ("paper-c2",)
    base = OptionTrainConfig(
        scenarios=names,
        total_decisions=args.steps,
        num_envs=args.num_envs,
        threads=args.threads,
        eval_every=0,
    )

    def run_options(otc: OptionTrainConfig) -> dict:
        return run(otc, train_options, "decisions")

    run_options(dataclasses.replace(base, total_decisions=1_000, learning_starts=500))  # warm-up
    recipe = OptionTrainConfig().total_decisions  # the hours are the recipe's run
    rows = {
        "rollouts": run_options(dataclasses.replace(base, learning_starts=10**12)),
        "full": run_options(base),
    }
    print(
        f"\n{','.join(names)}, options, input {option_input_size(base.mission(names[0]).obs.size)}, {args.num_envs} episodes "
        f"per core, {args.steps} decisions, batch {base.batch_size} every {base.decisions_per_update} decisions"
    )
    print_rates(rows, "decisions", recipe)
    if args.json:
        args.json.write_text(json.dumps({"machine": machine(), "options": True, **rows}, indent=2))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--steps", type=int, default=60_000, help="vehicle transitions (--options: decisions) per run"
    )
    ap.add_argument("--scenario", default=SCENARIOS, help="comma-separated, as train's (--options: paper-c2)")
    ap.add_argument("--options", action="store_true", help="the Double DQN over options (train-options)")
    ap.add_argument(
        "--paper-windows", action="store_true", help="the paper's windows only (no multi-scale view)"
    )
    ap.add_argument("--num-envs", type=int, default=16)
    ap.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    ap.add_argument("--learning-starts", type=int, default=5_000)
    ap.add_argument("--gradient-steps", type=int, default=1, help="per core step (the shipped recipe's 1)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    step_path = f"compiled (numba {kernel.numba.__version__})" if kernel.ENABLED else "numpy"
    print(f"machine: {machine()}\nbatched-core step: {step_path}; torch threads {args.threads}")
    if args.options:
        return options_main(args)
    base = TrainConfig(
        scenarios=tuple(args.scenario.split(",")),
        fusion="evidence",
        multiscale=not args.paper_windows,
        total_steps=args.steps,
        num_envs=args.num_envs,
        threads=args.threads,
        eval_every=0,
        checkpoint_every=10**12,
        learning_starts=args.learning_starts,
        gradient_steps=args.gradient_steps,
    )
    # a first short run compiles the core and warms torch, so neither counts below
    run(dataclasses.replace(base, total_steps=2_000, learning_starts=1_000))
    rows = {
        "rollouts": run(dataclasses.replace(base, gradient_steps=0)),
        "full": run(base),
    }
    view = "paper windows" if args.paper_windows else "multi-scale view"
    print(
        f"\n{args.scenario}, evidence fusion, {view}, obs {base.mission(base.scenarios[0]).obs.size}, {args.num_envs} episodes per core step, {args.steps} transitions, "
        f"batch {base.batch_size} x {base.gradient_steps} gradient steps per core step"
    )
    print_rates(rows, "transitions", 10_000_000)
    if args.json:
        args.json.write_text(json.dumps({"machine": machine(), "step_path": step_path, **rows}, indent=2))


if __name__ == "__main__":
    main()
