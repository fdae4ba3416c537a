"""Double DQN over options, shaped like CleanRL's ``dqn.py``: a config, a network, one loop.

A vehicle decides only when its option ends (``runtime.options``): the network maps its input
(``runtime.option_input``) to one Q value per option, and the vehicle flies the chosen goal
until it is reached or its deadline passes. A transition runs from one decision to the next
(a semi-MDP): its reward is the discounted sum of the team's rewards over the option's
``tau`` steps, its discount ``gamma ** tau``; the Double-DQN target is
:func:`trainer.ddqn.ddqn_target` on those (``update``).

The team's reward is the field mission's objective: ``-step_cost`` a step until the completion
test on the station map says done (``runtime.completion``), plus potential-based shaping
``gamma Phi(s') - Phi(s)`` (Ng, Harada and Russell 1999: the best policy is unchanged) with
``Phi = -shaping (log10 max(1, missed_sum / budget) + log10 max(1, false_sum / budget))``, what
the test still needs; ``-wrong_cost`` when the swarm completes with a wrong declared set and
``-collision_cost`` on a collision (both end the episode). An episode cut at the step limit is a
truncation: its last options bootstrap. Every vehicle's transitions carry the same team reward;
training may use the station's map in the reward, the input never does.

The loop's parts: :func:`collect` (one step of every core: decide where options ended, fly,
reward, store), :func:`update` (one gradient step), :func:`evaluate` (greedy, field protocol,
tuning episodes) and the checkpoint (:func:`save`): the networks, the optimiser and the
counters; a resumed run refills ``learning_starts`` transitions before it updates again (the
replay buffer, gigabytes at full size, is not saved).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from runtime.mission import MissionConfig, episode_seed
from runtime.option_input import option_input, option_input_size
from runtime.options import OPTIONS, RULE_OPTION, OptionState, option_available, option_goals
from runtime.policies.base import Situation
from runtime.policies.finish import FinishPolicy
from runtime.policies.options import OptionPolicy, OthersLooks, fly, with_goals
from sim_bridge.batch import BatchCore
from trainer.checkpoint import read_checkpoint
from trainer.ddqn import ddqn_target
from trainer.network import QNetwork, masked_argmax
from trainer.options_config import OptionTrainConfig

TRAIN_EPISODES_FROM = 2_000_000
"""Training episodes: never the reported sets (0..499, 100000..) nor the tuning set (900000..)."""
TUNING_FROM = 900_000
"""The evaluations during training: tuning episodes, never reported."""


def new_network(tc: OptionTrainConfig) -> QNetwork:
    """A freshly initialised network of ``tc``'s shape (the goal options' output bias
    ``rule_margin`` below the rule option's)."""
    obs = tc.mission(tc.scenarios[0]).obs.size
    q = QNetwork(option_input_size(obs), tc.hidden, OPTIONS)
    with torch.no_grad():
        goal = torch.arange(OPTIONS) != RULE_OPTION
        q.net[-1].bias[goal] -= tc.rule_margin
    return q


def prefer_rule(qv: torch.Tensor, margin: float) -> torch.Tensor:
    """Q values (..., K) as the policy ranks them: every goal option's lowered by ``margin``, so
    a vehicle leaves the rule only where the network holds a goal option better by more than
    ``margin`` (the config's ``deviation_margin``)."""
    penalty = torch.full((OPTIONS,), float(margin), dtype=qv.dtype)
    penalty[RULE_OPTION] = 0.0
    return qv - penalty


def greedy_options(q: QNetwork, x: np.ndarray, available: np.ndarray, margin: float) -> np.ndarray:
    """(R,) the policy's option for input rows ``x`` (R, D) among the ``available`` (R, K)."""
    with torch.no_grad():
        return masked_argmax(prefer_rule(q(torch.from_numpy(x)), margin), torch.from_numpy(available)).numpy()


class LearnedOptionPolicy(OptionPolicy):
    """A Q-network's greedy choice among the offered options (:func:`greedy_options`; a torch
    network, for training's evaluations and the ablations)."""

    name = "ddqn-options"

    def __init__(self, q: QNetwork, margin: float = 0.0) -> None:
        super().__init__()
        self.q, self.margin = q, margin

    def choose(self, s: Situation, rows: np.ndarray, goals: np.ndarray, available: np.ndarray) -> np.ndarray:
        x = option_input(s, rows, s.policy_input()[rows], goals, available)
        return greedy_options(self.q, x, available, self.margin)


def potential(core: BatchCore, tc: OptionTrainConfig) -> np.ndarray:
    """(B,) ``Phi``: minus what the station map's completion test still needs (module docstring)."""
    st, c = core.station, core.cfg.completion
    missed = np.log10(np.maximum(st.missed_sum / c.missed_budget, 1.0))
    false = np.log10(np.maximum(st.false_sum / c.false_budget, 1.0))
    return -tc.shaping * (missed + false)


class Replay:
    """Uniform replay of option transitions, numpy arrays."""

    def __init__(self, size: int, dim: int) -> None:
        self.obs = np.zeros((size, dim), dtype=np.float32)
        self.next = np.zeros((size, dim), dtype=np.float32)
        self.mask = np.zeros((size, OPTIONS), dtype=bool)
        self.action = np.zeros(size, dtype=np.int64)
        self.reward = np.zeros(size, dtype=np.float32)
        self.discount = np.zeros(size, dtype=np.float32)
        self.done = np.zeros(size, dtype=np.float32)
        self.size, self.n, self.at = size, 0, 0

    def add(self, obs, action, reward, discount, nxt, mask, done) -> None:
        for i in range(len(obs)):
            j = self.at
            self.obs[j], self.action[j], self.reward[j] = obs[i], action[i], reward[i]
            self.discount[j], self.next[j], self.mask[j], self.done[j] = discount[i], nxt[i], mask[i], done[i]
            self.at, self.n = (self.at + 1) % self.size, min(self.n + 1, self.size)

    def sample(self, k: int, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        j = rng.integers(0, self.n, k)
        return {
            "obs": torch.from_numpy(self.obs[j]),
            "action": torch.from_numpy(self.action[j]),
            "reward": torch.from_numpy(self.reward[j]),
            "discount": torch.from_numpy(self.discount[j]),
            "next": torch.from_numpy(self.next[j]),
            "mask": torch.from_numpy(self.mask[j]),
            "done": torch.from_numpy(self.done[j]),
        }


class Collector:
    """One batched core of a training scenario and the open transition of each of its vehicles."""

    def __init__(self, cfg: MissionConfig, tc: OptionTrainConfig, seeds) -> None:
        self.core, self.tc, self.seeds = BatchCore(cfg, tc.num_envs), tc, seeds
        self.core.reset([next(seeds) for _ in range(self.core.B)])
        v = self.core.B * self.core.N
        self.state = OptionState.empty(v)
        self.rule = FinishPolicy()
        self.looks = OthersLooks()
        dim = option_input_size(cfg.obs.size)
        self.obs = np.zeros((v, dim), dtype=np.float32)
        self.acc = np.zeros(v)
        self.disc = np.ones(v)
        self.open = np.zeros(v, dtype=bool)
        self.returns: list[float] = []
        self.times: list[int] = []
        self.success: list[bool] = []

    def _obs(self, rows: np.ndarray) -> np.ndarray:
        """(R, obs_size) the policy observations of vehicle rows ``rows`` only."""
        n = self.core.N
        envs, inverse = np.unique(rows // n, return_inverse=True)
        return self.core.observations(index=envs)[inverse, rows % n]

    def _decide(self, s: Situation, rows: np.ndarray, q: QNetwork, eps: float, rng) -> tuple:
        goals = option_goals(s.pos[rows], s.shape, s.spec.r_s)
        available = option_available(s.pos[rows], goals, s.water)
        x = option_input(s, rows, self._obs(rows), goals, available)
        pick = greedy_options(q, x, available, self.tc.deviation_margin)
        for i in np.flatnonzero(rng.random(rows.size) < eps):
            pick[i] = rng.choice(np.flatnonzero(available[i]))
        return goals, available, x, pick

    def collect(self, q: QNetwork, eps: float, rng: np.random.Generator, rb: Replay) -> int:
        """One step of every episode of the core; returns the transitions stored."""
        core, tc, n = self.core, self.tc, self.core.N
        s = core.situation()
        rule = self.rule.act(s)  # every step, so that its plan follows the vehicle
        s = self.looks.add(with_goals(s, self.state))  # the goals heard before this step's decisions
        rows = np.flatnonzero(self.state.ended(s.pos, s.step))
        stored = 0
        if rows.size:
            goals, available, x, pick = self._decide(s, rows, q, eps, rng)
            closing = rows[self.open[rows]]
            if closing.size:
                at = np.searchsorted(rows, closing)
                rb.add(
                    self.obs[closing],
                    self.state.option[closing],
                    self.acc[closing],
                    self.disc[closing],
                    x[at],
                    available[at],
                    np.zeros(closing.size),
                )
                stored += closing.size
            self.state.begin(rows, pick, goals, s.pos[rows], s.step[rows], s.spec.r_s)
            self.obs[rows], self.acc[rows], self.disc[rows], self.open[rows] = x, 0.0, 1.0, True
        phi = potential(core, tc)
        out = core.step(fly(s, self.state, rule).reshape(core.B, n))
        r = -tc.step_cost + tc.gamma * potential(core, tc) - phi  # (B,) the team's
        ended = np.flatnonzero(out.ended)
        complete, collided = core.complete_step >= 0, core.collided
        for b in ended[complete[ended] | collided[ended]]:  # a terminal end: its Phi counts 0
            wrong = complete[b] and not core.field_success[b]
            r[b] = -tc.step_cost - phi[b] - tc.wrong_cost * wrong - tc.collision_cost * collided[b]
        rv = np.repeat(r, n)
        self.acc += self.disc * rv
        self.disc *= tc.gamma
        if ended.size:
            s_end = dataclasses.replace(
                with_goals(core.situation(), self.state), others_looked=self.looks.count
            )
            for b in ended:
                vr = np.arange(b * n, (b + 1) * n)
                terminal = bool(complete[b] or collided[b])
                if terminal:
                    nxt, mask = np.zeros_like(self.obs[vr]), np.ones((n, OPTIONS), dtype=bool)
                else:  # cut at the step limit: the next decision's input, bootstrapped
                    goals = option_goals(s_end.pos[vr], s_end.shape, s_end.spec.r_s)
                    mask = option_available(s_end.pos[vr], goals, s_end.water)
                    nxt = option_input(s_end, vr, self._obs(vr), goals, mask)
                rb.add(
                    self.obs[vr],
                    self.state.option[vr],
                    self.acc[vr],
                    self.disc[vr],
                    nxt,
                    mask,
                    np.full(n, float(terminal)),
                )
                stored += n
                self.open[vr] = False
                self.state.option[vr] = -1
                self.times.append(int(core.complete_step[b]) if complete[b] else int(core.cfg.k_max))
                self.success.append(bool(core.field_success[b]))
            core.reset([next(self.seeds) for _ in ended], index=ended)
        return stored


def update(
    q: QNetwork,
    target: QNetwork,
    opt: torch.optim.Optimizer,
    batch: dict[str, torch.Tensor],
    margin: float = 0.0,
) -> float:
    """One gradient step on a batch of option transitions; the loss. The Double-DQN target's
    next option is the policy's (the online network's ranking with the ``margin``)."""
    with torch.no_grad():
        y = ddqn_target(
            prefer_rule(q(batch["next"]), margin),
            target(batch["next"]),
            batch["mask"],
            batch["reward"],
            batch["done"],
            batch["discount"],
        )
    pred = q(batch["obs"]).gather(1, batch["action"][:, None])[:, 0]
    loss = F.smooth_l1_loss(pred, y)
    opt.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(q.parameters(), 10.0)
    opt.step()
    return loss.item()


def evaluate(q: QNetwork, tc: OptionTrainConfig, episodes: int, first: int = TUNING_FROM) -> dict:
    """The greedy network on ``episodes`` tuning episodes of the first scenario, field protocol."""
    from sim_bridge.rollout import run_episodes

    cfg = tc.mission(tc.scenarios[0])
    res = run_episodes(
        cfg,
        LearnedOptionPolicy(q, tc.deviation_margin),
        list(range(first, first + episodes)),
        batch=min(16, episodes),
    )
    return {
        "field_time": float(res["field_time"].mean()),
        "success": float(res["field_success"].mean()),
        "collisions": int(res["collided"].sum()),
    }


def save(path: Path, q: QNetwork, target: QNetwork, opt, tc: OptionTrainConfig, state: dict) -> None:
    """A checkpoint: the networks, the optimiser, the config and the counters."""
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(
        {
            "q": q.state_dict(),
            "target": target.state_dict(),
            "opt": opt.state_dict(),
            "config": dataclasses.asdict(tc),
            "state": state,
        },
        path,
    )


def is_option_checkpoint(ck: dict) -> bool:
    """Whether the checkpoint ``ck`` (``trainer.checkpoint.read_checkpoint``) is this trainer's:
    its config has ``total_decisions``."""
    return "total_decisions" in ck["config"]


def load_options(path: Path, ck: dict | None = None) -> tuple[OptionTrainConfig, QNetwork]:
    """(config, online network in eval mode) of a checkpoint of this trainer (``ck``: the file
    as read, where the caller has it)."""
    ck = read_checkpoint(path) if ck is None else ck
    tc = OptionTrainConfig(**{**ck["config"], "scenarios": tuple(ck["config"]["scenarios"])})
    q = new_network(tc)
    q.load_state_dict(ck["q"])
    return tc, q.eval()


def train(tc: OptionTrainConfig, out: Path, resume: Path | None = None, progress: bool = True) -> Path:
    """Train; write ``log.jsonl`` and checkpoints under ``out``; return the last checkpoint."""
    from tqdm import tqdm

    torch.set_num_threads(tc.threads)
    torch.manual_seed(tc.seed)
    q, target = new_network(tc), new_network(tc)
    target.load_state_dict(q.state_dict())
    opt = torch.optim.Adam(q.parameters(), lr=tc.learning_rate)
    state = {"decisions": 0, "grad_steps": 0, "episode": TRAIN_EPISODES_FROM + 10_000_000 * tc.seed}
    if resume is not None:
        ck = torch.load(resume, weights_only=False)
        q.load_state_dict(ck["q"])
        target.load_state_dict(ck["target"])
        opt.load_state_dict(ck["opt"])
        state = ck["state"]
    rng = np.random.default_rng([tc.seed, state["decisions"]])

    def seeds(name: str):
        while True:
            state["episode"] += 1
            yield episode_seed(name, state["episode"])

    collectors = [Collector(tc.mission(name), tc, seeds(name)) for name in tc.scenarios]
    rb = Replay(tc.buffer_size, option_input_size(collectors[0].core.cfg.obs.size))
    out.mkdir(parents=True, exist_ok=True)
    log = (out / "log.jsonl").open("a")
    bar = tqdm(total=tc.total_decisions, initial=state["decisions"], unit="dec", disable=not progress)
    t0, loss, credit = time.perf_counter(), float("nan"), 0.0
    next_eval = (state["decisions"] // tc.eval_every + 1) * tc.eval_every if tc.eval_every else None
    while state["decisions"] < tc.total_decisions:
        frac = state["decisions"] / max(tc.exploration_fraction * tc.total_decisions, 1)
        eps = max(tc.end_e, tc.start_e + (tc.end_e - tc.start_e) * frac)
        got = sum(c.collect(q, eps, rng, rb) for c in collectors)
        state["decisions"] += got
        bar.update(got)
        if rb.n >= tc.learning_starts:
            credit += got / tc.decisions_per_update
            while credit >= 1:
                loss = update(q, target, opt, rb.sample(tc.batch_size, rng), tc.deviation_margin)
                state["grad_steps"] += 1
                credit -= 1
                if state["grad_steps"] % tc.target_every == 0:
                    target.load_state_dict(q.state_dict())
        if next_eval is not None and state["decisions"] >= next_eval:
            next_eval += tc.eval_every
            times = [t for c in collectors for t in c.times[-50:]]
            row = {
                **state,
                "eps": eps,
                "loss": loss,
                "wall_s": time.perf_counter() - t0,
                "train_time": float(np.mean(times)) if times else None,
                **evaluate(q, tc, tc.eval_episodes),
            }
            log.write(json.dumps(row) + "\n")
            log.flush()
            bar.write(json.dumps(row))
            save(out / "last.pt", q, target, opt, tc, state)
    bar.close()
    save(out / "last.pt", q, target, opt, tc, state)
    return out / "last.pt"
