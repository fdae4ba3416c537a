"""Vehicle-steps per second: our ParallelEnv beside DSSE's, the batched core and the vector env.

One run measures, on one core (the process is pinned to CPU 0 where the OS allows, BLAS
threads set to 1), with random allowed headings and episodes restarted as they end:

* ParallelEnv vs DSSE (``DroneSwarmSearch``, the PettingZoo drone-swarm search environment,
  from the optional ``bench`` extra; skipped with a message where it is not installed) at the
  same grid size and number of agents: 40 x 40 and 100 x 100, 5 agents, our evidence fusion,
  DSSE with one person and a 500-step limit (our ``k_max``), uniformly random DSSE actions
  (it has no mask: every action is allowed), each side's actions drawn in one call per step so
  that the policy's own cost stays small beside the env's. The two alternate ``--repeats`` times; the
  figures are medians and the ratio is the median of the per-repeat ratios, so a load that
  changes during the run touches both sides alike.
* the batched core (``paper-c2``, 100 x 100, 5 vehicles, ``--batch`` episodes): the step alone
  ("core") and with every vehicle's policy input built each step ("core+obs", as training
  does), for both fusion modes, and the vector env (``sim_bridge.vector``: step, observations,
  masks and autoresets).

The evidence-fusion step is the compiled one (``sim_bridge.kernel``) where numba is installed;
``USV_SWARM_JIT=0`` measures the numpy path. Prints figures, ratios and the machine; never fails
on time.

    python bench/env_throughput.py [--steps 300] [--batch 128] [--repeats 3] [--json out.json]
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
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import machine  # noqa: E402

from runtime.mission import episode_seed, scenario  # noqa: E402
from sim_bridge import kernel  # noqa: E402
from sim_bridge.batch import BatchCore  # noqa: E402
from sim_bridge.env import parallel_env  # noqa: E402
from sim_bridge.vector import vector_env  # noqa: E402

AGENTS = 5
K_MAX = 500


def bench_core(fusion: str, batch: int, steps: int, with_obs: bool) -> float:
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
    env = vector_env("paper-c2", num_episodes=batch, fusion="evidence")
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for _ in range(steps):
        obs, *_ = env.step(np.argmax(rng.random(obs["action_mask"].shape) * obs["action_mask"], -1))
    return steps * env.num_envs / (time.perf_counter() - t0)


class OursRunner:
    """Our ParallelEnv on a size x size area, 5 agents, random allowed headings."""

    def __init__(self, size: int) -> None:
        self.env = parallel_env("paper-c2", fusion="evidence", width=size, height=size, k_max=K_MAX)
        self.obs, _ = self.env.reset(seed=0)
        self.rng = np.random.default_rng(0)

    def run(self, steps: int) -> float:
        env, rng, obs = self.env, self.rng, self.obs
        done = 0
        t0 = time.perf_counter()
        for _ in range(steps):
            if not env.agents:
                obs, _ = env.reset()
            agents = env.agents
            masks = np.stack([obs[a]["action_mask"] for a in agents])
            acts = dict(zip(agents, np.argmax(rng.random(masks.shape) * masks, -1).tolist(), strict=True))
            obs, *_ = env.step(acts)
            done += len(acts)
        self.obs = obs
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
        self.run(50)  # numba compiles its probability update on first use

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


def dsse_version() -> str | None:
    try:
        from importlib.metadata import version

        import DSSE  # noqa: F401
    except ImportError:
        return None
    return version("dsse")


def compare(size: int, steps: int, repeats: int, with_dsse: bool) -> dict:
    ours = OursRunner(size)
    ours.run(20)
    dsse = DsseRunner(size) if with_dsse else None
    rows = []
    for _ in range(repeats):
        row = {"ours": ours.run(steps)}
        if dsse is not None:
            row["dsse"] = dsse.run(steps)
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
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {0})
    print(f"machine: {machine()}")
    step_path = (
        f"compiled (numba {kernel.numba.__version__})"
        if kernel.ENABLED
        else "numpy (USV_SWARM_JIT=0 or no numba)"
    )
    print(f"evidence-fusion step: {step_path}")
    dsse = dsse_version()
    if dsse is None:
        print("DSSE not installed (pip install '.[bench]' or pip install dsse): ParallelEnv alone")
    result: dict = {
        "machine": machine(),
        "step_path": step_path,
        "dsse": dsse,
        "batch": args.batch,
        "compare": {},
        "core": [],
    }

    print(
        f"\nParallelEnv (evidence) vs DSSE {dsse or '-'}: {AGENTS} agents, random allowed actions, "
        f"{args.env_steps} env steps x {args.repeats} alternating repeats, medians"
    )
    print(f"{'grid':>9s} {'ParallelEnv':>14s} {'DSSE':>14s} {'ratio':>7s}   (vehicle-steps/s)")
    for size in (40, 100):
        r = compare(size, args.env_steps, args.repeats, dsse is not None)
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
