"""Double DQN for the USV swarm, shaped like CleanRL's ``dqn.py``: a config, a network, one loop.

Rollouts run on the batched core (``sim_bridge.batch``): ``num_envs`` episodes of every training
scenario step together and each vehicle's step is one transition. Parameters are shared by all
vehicles (``shared=True``, the default) or each vehicle has its own network (the paper's
Algorithm 1). Actions are masked everywhere: in epsilon-greedy choice (random actions are
uniform over the allowed headings) and in the Double-DQN target's argmax. Steps the collision
rule took over are not stored: the policy did not choose them. Time-limit ends bootstrap
(truncation is not termination) unless ``timeout_terminal``; success and collision ends do
not. Each step is one transition (``trainer.replay``); decisions over longer spans are the
options trainer's (``trainer.options_ddqn``).

The network and its greedy policy live in ``trainer.network``, checkpoints and resume in
``trainer.checkpoint``, ``log.csv`` and its curve in ``trainer.training_log``; this module holds
the config, the Double-DQN target and the loop.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from runtime.mission import MissionConfig, episode_seed, scenario
from sim_bridge.batch import BatchCore
from trainer.checkpoint import restore, save_checkpoint
from trainer.network import QPolicy, VehicleQ, masked_argmax
from trainer.replay import ReplayBuffer, transitions
from trainer.training_log import open_log, plot_training_curve

TRAIN_EPISODES_FROM = 1_000_000  # training episodes never overlap evaluation's 0..K-1
HELD_OUT_FROM = 900_000  # held-out episodes for the evaluations during training


@dataclass
class TrainConfig:
    """Everything a training run depends on; saved in every checkpoint."""

    scenarios: tuple[str, ...] = ("paper-t4",)
    """Training scenarios, stepped in turn (a mix generalises across N, m and obstacles)."""
    fusion: str = "evidence"
    """Fusion mode of the training missions."""
    multiscale: bool = False
    """Add the multi-scale egocentric view, neighbours' offsets and k / k_max (runtime.multiscale)."""
    true_target_reward: bool = False
    """r_t1 pays only for declared cells that hold a target, not for false alarms
    (``RewardConfig.true_targets_only``; the paper's r_t1 pays for both)."""
    uncertainty_reward: float = 1.0
    """Weight of r_g, the relative drop of the vehicle's global uncertainty
    (``RewardConfig.beta_4``; the paper's 1): it pays every step for sweeping new cells and
    nothing for a revisit."""
    own_uncertainty_reward: bool = False
    """r_g on the drop of the vehicle's own sensing only, not what fusion brings
    (``RewardConfig.guide_own``): the paper's r_g pays every step for staying near others."""
    time_reward: float = 0.01
    """Weight of r_c, the end-of-mission reward for the steps left (``RewardConfig.beta_3``; the
    paper's 0.01): the only term that pays for finishing sooner."""
    total_steps: int = 2_000_000
    """Vehicle transitions to collect."""
    num_envs: int = 16
    """Episodes per scenario stepped at once on the batched core."""
    learning_rate: float = 3e-4
    """Adam learning rate."""
    buffer_size: int = 300_000
    """Replay buffer capacity (transitions)."""
    gamma: float = 0.98
    """Discount factor."""
    timeout_terminal: bool = False
    """End a mission that reaches k_max with targets left as a termination (no bootstrap): the
    mission does end there, a failure. Off = a time-limit truncation, which bootstraps, as the
    observation holds no clock (the paper's k_max then costs the policy nothing)."""
    tau: float = 1.0
    """Target network update rate (1 = hard copy)."""
    target_network_frequency: int = 1_000
    """Gradient steps between target network updates."""
    batch_size: int = 256
    """Transitions per gradient step."""
    gradient_steps: int = 2
    """Gradient steps per update."""
    train_frequency: int = 1
    """Batched environment steps (of one core) between updates."""
    start_e: float = 1.0
    """Initial exploration rate."""
    end_e: float = 0.05
    """Final exploration rate."""
    exploration_fraction: float = 0.4
    """Fraction of total_steps over which epsilon decays linearly."""
    learning_starts: int = 20_000
    """Transitions in the buffer before learning starts; a run shorter than that starts
    learning after a quarter of its steps instead, with a warning (:func:`learning_start`)."""
    hidden: int = 256
    """Width of the two hidden layers."""
    shared: bool = True
    """One network for all vehicles; False gives each vehicle its own (paper Algorithm 1)."""
    eval_every: int = 200_000
    """Transitions between held-out evaluations (0 = never)."""
    eval_episodes: int = 32
    """Held-out episodes per evaluation, on the first training scenario."""
    checkpoint_every: int = 500_000
    """Transitions between checkpoints ``ckpt_<step>.pt`` (``final.pt`` is always written at the
    end); the CLI's default scales with the run (``trainer.checkpoint.default_checkpoint_every``)."""
    seed: int = 1
    """Seeds torch, the exploration and the training episodes."""
    threads: int = 2
    """torch CPU threads."""
    extra: dict = field(default_factory=dict)
    """MissionConfig overrides for the training missions (e.g. {"k_max": 300})."""

    def __post_init__(self) -> None:
        if min(self.total_steps, self.num_envs, self.batch_size, self.train_frequency) < 1:
            raise ValueError("total_steps, num_envs, batch_size and train_frequency must be >= 1")
        if not 0 <= self.end_e <= self.start_e <= 1:
            raise ValueError("need 0 <= end_e <= start_e <= 1")
        if not self.scenarios:
            raise ValueError("at least one training scenario")
        if not 0 <= self.gamma < 1:
            raise ValueError(f"gamma must be in [0, 1), got {self.gamma}")
        if min(self.uncertainty_reward, self.time_reward) < 0:
            raise ValueError("uncertainty_reward and time_reward must be >= 0")

    def mission(self, name: str) -> MissionConfig:
        base = scenario(name, fusion=self.fusion, **self.extra)
        obs = dataclasses.replace(base.obs, multiscale=self.multiscale)
        rewards = dataclasses.replace(
            base.rewards,
            true_targets_only=self.true_target_reward,
            beta_4=self.uncertainty_reward,
            guide_own=self.own_uncertainty_reward,
            beta_3=self.time_reward,
        )
        return base.replace(obs=obs, rewards=rewards)

    def q_network(self) -> VehicleQ:
        """A freshly initialised network of this run's shape: one shared, or one per vehicle of
        the largest training mission; input the first training scenario's observation."""
        n_nets = 1 if self.shared else max(self.mission(n).n_vehicles for n in self.scenarios)
        obs_dim = self.mission(self.scenarios[0]).obs.size
        return VehicleQ(obs_dim, self.hidden, n_nets)


def ddqn_target(
    q_online_next: torch.Tensor,
    q_target_next: torch.Tensor,
    next_mask: torch.Tensor,
    reward: torch.Tensor,
    done: torch.Tensor,
    discount: float | torch.Tensor,
) -> torch.Tensor:
    """Double DQN: the online network picks the next action, the target network values it.
    ``discount`` is gamma, or each transition's gamma^tau (an option's, ``trainer.options_ddqn``)."""
    return (
        reward
        + discount
        * (1.0 - done)
        * q_target_next.gather(1, masked_argmax(q_online_next, next_mask)[:, None])[:, 0]
    )


def terminal_ends(ended: np.ndarray, timed_out: np.ndarray, timeout_terminal: bool) -> np.ndarray:
    """Which ended episodes stop the bootstrap: success and collision ends always; an end at
    k_max with targets left only with ``timeout_terminal`` (otherwise a truncation)."""
    return ended & (timeout_terminal | ~timed_out)


def vehicle_rows(core: BatchCore) -> tuple[np.ndarray, np.ndarray]:
    """Every vehicle's observation (B*N, D) and action mask (B*N, 8) of a batched core, one row
    per vehicle, as the network and the replay buffer take them."""
    return core.observations().reshape(core.B * core.N, -1), core.mask.reshape(-1, 8).copy()


def linear_schedule(start_e: float, end_e: float, duration: float, t: int) -> float:
    return max(end_e, start_e + (end_e - start_e) * t / max(duration, 1.0))


def learning_start(tc: TrainConfig) -> int:
    """The buffer size at which learning starts: ``tc.learning_starts``, or for a run too short
    for it a quarter of the run (at least one batch): a run that never learns would write an
    untrained network as ``final.pt``, its loss ``nan`` throughout."""
    if tc.learning_starts < tc.total_steps:
        return tc.learning_starts
    return max(tc.batch_size, tc.total_steps // 4)


def train(tc: TrainConfig, out: Path, resume: Path | None = None, progress: bool = True) -> Path:
    """Train; write checkpoints, ``log.csv`` and ``training_curve.png`` under ``out``; return
    the final checkpoint's path."""
    from tqdm import tqdm

    from sim_bridge.rollout import run_episodes

    out.mkdir(parents=True, exist_ok=True)
    starts = learning_start(tc)
    if starts != tc.learning_starts:
        print(
            f"warning: learning_starts {tc.learning_starts} >= total_steps {tc.total_steps}: learning starts "
            f"at {starts} transitions instead"
            + ("" if starts < tc.total_steps else " (too late: no learning)"),
            file=sys.stderr,
            flush=True,
        )
    torch.set_num_threads(tc.threads)
    torch.manual_seed(tc.seed)
    rng = np.random.default_rng(tc.seed)
    cfgs = [tc.mission(n) for n in tc.scenarios]
    obs_dim = cfgs[0].obs.size
    q, target = tc.q_network(), tc.q_network()
    target.load_state_dict(q.state_dict())
    opt = torch.optim.Adam(q.parameters(), lr=tc.learning_rate)
    state = {
        "step": 0,
        "grad_steps": 0,
        "core_steps": 0,
        "episode": TRAIN_EPISODES_FROM + 10_000_000 * tc.seed,
    }
    if resume is not None:
        state = restore(resume, q, target, opt)
        rng = np.random.default_rng([tc.seed, state["step"]])

    def new_episodes(k: int) -> list[np.random.SeedSequence]:
        first = state["episode"]
        state["episode"] += k
        return [episode_seed("train", e) for e in range(first, first + k)]

    cores = [BatchCore(c, tc.num_envs) for c in cfgs]
    # each core's next (obs, mask), built once when no episode of it ended (then the next state
    # is the next decision's state); None after a reset
    ahead: list[tuple[np.ndarray, np.ndarray] | None] = [None] * len(cores)
    for core in cores:
        core.reset(new_episodes(core.B))
    returns = [np.zeros((core.B, core.N)) for core in cores]
    finished: list[float] = []
    rb = ReplayBuffer(tc.buffer_size, obs_dim)
    log_path = out / "log.csv"
    log, writer = open_log(log_path, append=resume is not None)
    bar = tqdm(total=tc.total_steps, initial=state["step"], unit="step", disable=not progress, smoothing=0.05)
    t0, s0, loss_v = time.perf_counter(), state["step"], float("nan")
    next_eval = (state["step"] // tc.eval_every + 1) * tc.eval_every if tc.eval_every else None
    next_ckpt = (state["step"] // tc.checkpoint_every + 1) * tc.checkpoint_every
    while state["step"] < tc.total_steps:
        for c, core in enumerate(cores):
            eps = linear_schedule(
                tc.start_e, tc.end_e, tc.exploration_fraction * tc.total_steps, state["step"]
            )
            if ahead[c] is None:
                obs, mask = vehicle_rows(core)
            else:
                obs, mask = ahead[c]
            vid = np.tile(np.arange(core.N), core.B)
            with torch.no_grad():
                greedy = masked_argmax(
                    q(torch.from_numpy(obs), torch.from_numpy(vid)), torch.from_numpy(mask)
                ).numpy()
            explore = rng.random(len(obs)) < eps
            rand = np.argmax(rng.random(mask.shape) * mask, axis=1)
            action = np.where(explore, rand, greedy)
            step_out = core.step(action.reshape(core.B, core.N))
            reset = bool(step_out.ended.any())
            next_obs, next_mask = vehicle_rows(core)
            ahead[c] = None if reset else (next_obs, next_mask)
            stepped = np.repeat(step_out.stepped, core.N)
            timed_out = (core.steps >= core.cfg.k_max) & (core.found_step < 0) & ~core.collided
            terminal = np.repeat(terminal_ends(step_out.ended, timed_out, tc.timeout_terminal), core.N)
            rb.add(
                transitions(
                    obs,
                    mask,
                    step_out.taken.ravel(),
                    ~step_out.overridden.ravel(),
                    step_out.reward.ravel(),
                    stepped,
                    next_obs,
                    next_mask,
                    terminal,
                    vid,
                )
            )
            returns[c] += step_out.reward
            ended = np.flatnonzero(step_out.ended)
            finished += returns[c][ended].mean(1).tolist()
            returns[c][ended] = 0.0
            if ended.size:
                core.reset(new_episodes(ended.size), index=ended)
            n_new = int(stepped.sum())
            state["step"] += n_new
            bar.update(n_new)
            state["core_steps"] += 1
            if rb.size >= starts and state["core_steps"] % tc.train_frequency == 0:
                for _ in range(tc.gradient_steps):
                    b = rb.sample(tc.batch_size, rng)
                    with torch.no_grad():
                        y = ddqn_target(
                            q(b["next_obs"], b["vehicle"]),
                            target(b["next_obs"], b["vehicle"]),
                            b["next_mask"],
                            b["reward"],
                            b["done"],
                            tc.gamma,
                        )
                    q_taken = q(b["obs"], b["vehicle"]).gather(1, b["action"][:, None])[:, 0]
                    loss = F.smooth_l1_loss(q_taken, y)
                    opt.zero_grad()
                    loss.backward()
                    nn.utils.clip_grad_norm_(q.parameters(), 10.0)
                    opt.step()
                    loss_v = loss.item()
                    state["grad_steps"] += 1
                    if state["grad_steps"] % tc.target_network_frequency == 0:
                        for tp, p in zip(target.parameters(), q.parameters(), strict=True):
                            tp.data.copy_(tc.tau * p.data + (1.0 - tc.tau) * tp.data)
        sps = (state["step"] - s0) / max(time.perf_counter() - t0, 1e-9)
        ret = float(np.mean(finished[-200:])) if finished else float("nan")
        bar.set_postfix(
            eps=f"{eps:.2f}", ret=f"{ret:.2f}", loss=f"{loss_v:.3f}", sps=f"{sps:.0f}", refresh=False
        )
        ev_time = ev_acc = ""
        if next_eval is not None and state["step"] >= next_eval:
            next_eval += tc.eval_every
            res = run_episodes(
                cfgs[0], QPolicy(q), list(range(HELD_OUT_FROM, HELD_OUT_FROM + tc.eval_episodes))
            )
            ev_time, ev_acc = float(res["search_time"].mean()), float(res["success"].mean())
            bar.write(
                f"step {state['step']}: held-out {cfgs[0].name} search time {ev_time:.1f}, accuracy {100 * ev_acc:.1f}%"
            )
        if ev_time != "" or state["step"] >= tc.total_steps or len(finished) % 50 == 0:
            writer.writerow(
                [
                    state["step"],
                    len(finished),
                    f"{eps:.4f}",
                    f"{ret:.4f}",
                    f"{loss_v:.5f}",
                    f"{sps:.0f}",
                    ev_time,
                    ev_acc,
                    rb.size,
                ]
            )
            log.flush()
        if state["step"] >= next_ckpt:
            next_ckpt += tc.checkpoint_every
            save_checkpoint(out / f"ckpt_{state['step']}.pt", tc, q, target, opt, state)
    bar.close()
    log.close()
    final = out / "final.pt"
    save_checkpoint(final, tc, q, target, opt, state)
    plot_training_curve(log_path, out / "training_curve.png")
    return final
