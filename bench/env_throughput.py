"""Vehicle-steps per second: our ParallelEnv beside DSSE's, the batched core and the vector env.

One run measures, on one core (the process is pinned to CPU 0 where the OS allows, BLAS
threads set to 1), with random allowed headings and episodes restarted as they end:

* ParallelEnv vs DSSE (``DroneSwarmSearch``, the PettingZoo drone-swarm search environment,
  from the optional ``bench`` extra, or another interpreter's: ``--dsse-python``; skipped with a
  message where neither has it) at the same grid size and number of agents: 40 x 40 and
  100 x 100, 5 agents, our evidence fusion, DSSE with one person and a 500-step limit (our
  ``k_max``). Each side runs in a process of its own (``--side``), the two back to back,
  ``--repeats`` times, each after a warm-up of its own (numba compiles both); both draw every
  agent's action in one call per step, uniformly over the actions (``rng.integers``: our env
  turns a forbidden heading into the nearest allowed one, DSSE has no mask). Figures are
  medians; the ratio is the median of the per-repeat ratios, so a load that changes during
  the run touches both sides alike.
* the batched core (``paper-c2``, 100 x 100, 5 vehicles, ``--batch`` episodes): the step alone
  ("core") and with every vehicle's policy input built each step ("core+obs", as training
  does), for both fusion modes, and the vector env (``sim_bridge.vector``: step, observations,
  masks and autoresets).

The evidence-fusion step is the compiled one (``sim_bridge.kernel``) where numba is installed;
``USV_SWARM_JIT=0`` measures the numpy path. Prints figures, ratios and the machine; never fails
on time.

    python bench/env_throughput.py [--steps 300] [--batch 128] [--repeats 3] [--json out.json]
        [--dsse-python /path/to/python-with-dsse]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402 -- a benchmark script, not the product CLI
import contextlib  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import machine  # noqa: E402

# our package is imported inside the functions that use it: the DSSE side runs in an
# interpreter of its own (``--dsse-python``), which has DSSE and not necessarily usv-swarm

AGENTS = 5
K_MAX = 500


def bench_core(fusion: str, batch: int, steps: int, with_obs: bool) -> float:
    from runtime.mission import episode_seed, scenario
    from sim_bridge.batch import BatchCore

    cfg = scenario("paper-c2", fusion=fusion, k_max=10_000)  # no time-outs inside the window
    core = BatchCore(cfg, batch)
    core.reset([episode_seed(cfg.name, e) for e in range(batch)])
    rng = np.random.default_rng(0)
    done = 0
    t0 = time.perf_counter()
    for _ in range(steps):
        if with_obs:
            core.observations()
        a = np.argmax(rng.random(core.mask.shape) * core.mask, -1)
        out = core.step(a)
        done += int(out.stepped.sum()) * core.N
        ended = np.flatnonzero(core.done)
        if ended.size:  # keep the batch full, as training does
            core.reset([episode_seed(cfg.name, 10_000 + int(x)) for x in ended], index=ended)
    return done / (time.perf_counter() - t0)


def bench_vector(batch: int, steps: int) -> float:
    from sim_bridge.vector import vector_env

    env = vector_env("paper-c2", num_episodes=batch, fusion="evidence")
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for _ in range(steps):
        obs, *_ = env.step(np.argmax(rng.random(obs["action_mask"].shape) * obs["action_mask"], -1))
    return steps * env.num_envs / (time.perf_counter() - t0)


class OursRunner:
    """Our ParallelEnv on a size x size area, 5 agents, uniformly random headings."""

    def __init__(self, size: int) -> None:
        from sim_bridge.env import parallel_env

        self.env = parallel_env("paper-c2", fusion="evidence", width=size, height=size, k_max=K_MAX)
        self.env.reset(seed=0)
        self.rng = np.random.default_rng(0)
        self.run(200)  # the compiled step loads (or compiles) on first use

    def run(self, steps: int) -> float:
        env, rng = self.env, self.rng
        done = 0
        t0 = time.perf_counter()
        for _ in range(steps):
            if not env.agents:
                env.reset()
            agents = env.agents
            acts = dict(zip(agents, rng.integers(8, size=len(agents)).tolist(), strict=True))
            env.step(acts)
            done += len(acts)
        return done / (time.perf_counter() - t0)


class DsseRunner:
    """DSSE's DroneSwarmSearch with the same grid and agents, random actions."""

    def __init__(self, size: int) -> None:
        from DSSE import DroneSwarmSearch

        with contextlib.redirect_stdout(io.StringIO()):  # it prints its pre-render settings
            self.env = DroneSwarmSearch(
                grid_size=size,
                drone_amount=AGENTS,
                timestep_limit=K_MAX,
                person_amount=1,
                person_initial_position=(size // 2, size // 2),
                render_mode="ansi",
            )
            self.env.reset(seed=0)
        self.rng = np.random.default_rng(0)
        self.n_actions = int(self.env.action_space(self.env.possible_agents[0]).n)
        self.run(200)  # numba compiles its probability update on first use

    def run(self, steps: int) -> float:
        env, rng = self.env, self.rng
        done = 0
        with contextlib.redirect_stdout(io.StringIO()):
            t0 = time.perf_counter()
            for _ in range(steps):
                if not env.agents:
                    env.reset()
                agents = env.agents
                acts = dict(zip(agents, rng.integers(self.n_actions, size=len(agents)).tolist(), strict=True))
                env.step(acts)
                done += len(acts)
            return done / (time.perf_counter() - t0)


def dsse_version(python: str) -> str | None:
    """DSSE's version in interpreter ``python``, None where it is not installed there."""
    probe = "from importlib.metadata import version; import DSSE; print(version('dsse'))"
    r = subprocess.run([python, "-c", probe], capture_output=True, text=True)
    return r.stdout.strip() if r.returncode == 0 else None


def side(name: str, size: int, steps: int) -> None:
    """One side of the comparison, in this process: print its rate as JSON."""
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {0})
    runner = OursRunner(size) if name == "ours" else DsseRunner(size)
    print(json.dumps({"rate": runner.run(steps)}))


def run_side(python: str, name: str, size: int, steps: int) -> float:
    script = Path(__file__).resolve()
    cmd = [python, str(script), "--side", name, "--size", str(size), "--env-steps", str(steps)]
    r = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return float(json.loads(r.stdout.strip().splitlines()[-1])["rate"])


def compare(size: int, steps: int, repeats: int, dsse_python: str | None) -> dict:
    rows = []
    for _ in range(repeats):  # back to back, each in a fresh process
        row = {"ours": run_side(sys.executable, "ours", size, steps)}
        if dsse_python is not None:
            row["dsse"] = run_side(dsse_python, "dsse", size, steps)
            row["ratio"] = row["ours"] / row["dsse"]
        rows.append(row)
    return {k: statistics.median(r[k] for r in rows) for k in rows[0]} | {"repeats": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300, help="batched steps per core measurement")
    ap.add_argument("--env-steps", type=int, default=1500, help="ParallelEnv / DSSE steps per repeat")
    ap.add_argument("--repeats", type=int, default=3, help="alternating ParallelEnv / DSSE repeats")
    ap.add_argument("--batch", type=int, default=128, help="episodes in the batched core")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--dsse-python", default=sys.executable, help="an interpreter with DSSE installed")
    ap.add_argument("--side", choices=("ours", "dsse"), default=None, help="(internal) one side, then exit")
    ap.add_argument("--size", type=int, default=40, help="(with --side) the grid's side")
    args = ap.parse_args()
    if args.side:
        side(args.side, args.size, args.env_steps)
        return
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {0})
    from sim_bridge import kernel

    print(f"machine: {machine()}")
    step_path = (
        f"compiled (numba {kernel.numba.__version__})"
        if kernel.ENABLED
        else "numpy (USV_SWARM_JIT=0 or no numba)"
    )
    print(f"evidence-fusion step: {step_path}")
    dsse = dsse_version(args.dsse_python)
    if dsse is None:
        print("DSSE not installed (pip install '.[bench]', or --dsse-python): ParallelEnv alone")
    result: dict = {
        "machine": machine(),
        "step_path": step_path,
        "dsse": dsse,
        "dsse_python": args.dsse_python if dsse else None,
        "batch": args.batch,
        "compare": {},
        "core": [],
    }

    print(
        f"\nParallelEnv (evidence) vs DSSE {dsse or '-'}: {AGENTS} agents, random actions, separate "
        f"processes, {args.env_steps} env steps x {args.repeats} back-to-back repeats, medians"
    )
    print(f"{'grid':>9s} {'ParallelEnv':>14s} {'DSSE':>14s} {'ratio':>7s}   (vehicle-steps/s)")
    for size in (40, 100):
        r = compare(size, args.env_steps, args.repeats, args.dsse_python if dsse else None)
        result["compare"][f"{size}x{size}"] = r
        dsse_col = f"{r['dsse']:14,.0f} {r['ratio']:7.2f}" if "dsse" in r else f"{'-':>14s} {'-':>7s}"
        print(f"{size:>4d}x{size:<4d} {r['ours']:14,.0f} {dsse_col}")

    print(f"\nbatched core, paper-c2 (100 x 100, N=5), batch {args.batch}, random allowed headings")
    print(f"{'fusion':10s} {'core':>14s} {'core+obs':>14s} {'vector env':>14s}   (vehicle-steps/s)")
    for fusion in ("evidence", "consensus"):
        row = {
            "fusion": fusion,
            "core": bench_core(fusion, args.batch, args.steps, with_obs=False),
            "core+obs": bench_core(fusion, args.batch, args.steps // 2, with_obs=True),
        }
        if fusion == "evidence":
            row["vector_env"] = bench_vector(args.batch, args.steps // 2)
        result["core"].append(row)
        vec = f"{row['vector_env']:14,.0f}" if "vector_env" in row else f"{'-':>14s}"
        print(f"{fusion:10s} {row['core']:14,.0f} {row['core+obs']:14,.0f} {vec}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
