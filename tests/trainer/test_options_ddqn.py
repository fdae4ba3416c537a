import numpy as np
import pytest
import torch

from runtime.mission import episode_seed
from runtime.option_input import input_parts, option_input_size
from runtime.options import OPTIONS, RULE_OPTION
from runtime.policies.finish import FinishPolicy
from sim_bridge.batch import BatchCore
from sim_bridge.rollout import run_batch
from trainer.network import masked_argmax
from trainer.options_config import OptionTrainConfig
from trainer.options_ddqn import (
    Collector,
    LearnedOptionPolicy,
    Replay,
    new_network,
    potential,
    prefer_rule,
    train,
    update,
)


def _seeds():
    e = 0
    while True:
        e += 1
        yield episode_seed("small", 5_000_000 + e)


def _collector(**kw):
    tc = OptionTrainConfig(scenarios=("small",), num_envs=2, **kw)
    return tc, Collector(tc.mission("small"), tc, _seeds())


def test_transitions_run_from_decision_to_decision():
    tc, col = _collector(gamma=0.9)
    q = new_network(tc)
    rb = Replay(5000, q.net[0].in_features)
    rng = np.random.default_rng(0)
    for _ in range(400):
        col.collect(q, 1.0, rng, rb)
    n = rb.n
    assert n > 50
    # each transition's discount is gamma ** tau for the option's tau >= 1 steps
    tau = np.log(rb.discount[:n]) / np.log(0.9)
    assert np.allclose(tau, np.rint(tau), atol=1e-3) and (np.rint(tau) >= 1).all()
    # the reward is the discounted team reward over tau steps: a step costs step_cost and the
    # potential (at most 0.5 x 4 orders of magnitude of each sum over its budget) changes
    phi_max = tc.shaping * 2 * 4
    bound = np.rint(tau) * (tc.step_cost + phi_max) + tc.wrong_cost + tc.collision_cost
    assert np.isfinite(rb.reward[:n]).all() and (np.abs(rb.reward[:n]) <= bound).all()
    assert rb.mask[:n].any(1).all() and (rb.action[:n] >= 0).all() and (rb.action[:n] < OPTIONS).all()
    # every chosen option was offered at the decision that chose it: the next row's mask is
    # the next decision's, so check against the input's own availability block
    dim = rb.obs.shape[1]
    avail = rb.obs[:n, input_parts(dim - option_input_size(0))["available"]]
    assert (avail[np.arange(n), rb.action[:n]] == 1).all()
    ended = rb.done[:n] == 1
    assert (rb.next[:n][ended] == 0).all()


def test_the_potential_is_zero_once_the_test_holds_and_negative_before():
    tc, col = _collector()
    phi = potential(col.core, tc)
    assert (phi < 0).all()  # nothing seen: a target may be anywhere
    col.core.station.missed_sum[:] = 0.5 * col.core.cfg.completion.missed_budget
    col.core.station.false_sum[:] = 0.0
    assert (potential(col.core, tc) == 0).all()


def test_an_update_moves_q_towards_the_double_dqn_target():
    tc = OptionTrainConfig(scenarios=("small",))
    torch.manual_seed(0)
    q, target = new_network(tc), new_network(tc)
    target.load_state_dict(q.state_dict())
    dim = q.net[0].in_features
    batch = {
        "obs": torch.randn(64, dim),
        "action": torch.randint(0, OPTIONS, (64,)),
        "reward": torch.full((64,), -1.0),
        "discount": torch.full((64,), 0.5),
        "next": torch.randn(64, dim),
        "mask": torch.ones(64, OPTIONS, dtype=torch.bool),
        "done": torch.ones(64),  # terminal: the target is the reward alone
    }
    opt = torch.optim.Adam(q.parameters(), lr=1e-2)
    before = q(batch["obs"]).gather(1, batch["action"][:, None]).mean().item()
    for _ in range(50):
        update(q, target, opt, batch)
    after = q(batch["obs"]).gather(1, batch["action"][:, None]).mean().item()
    assert abs(after + 1.0) < abs(before + 1.0) and abs(after + 1.0) < 0.2


def test_a_tiny_run_writes_its_checkpoint_and_resumes(tmp_path):
    tc = OptionTrainConfig(
        scenarios=("small",),
        num_envs=2,
        total_decisions=300,
        learning_starts=100,
        batch_size=32,
        eval_every=200,
        eval_episodes=2,
    )
    path = train(tc, tmp_path, progress=False)
    ck = torch.load(path, weights_only=False)
    assert ck["state"]["decisions"] >= 300 and ck["state"]["grad_steps"] > 0
    assert (tmp_path / "log.jsonl").read_text().count("\n") == 1
    # the replay buffer is not saved: a resumed run refills learning_starts before it updates
    more = OptionTrainConfig(**{**ck["config"], "scenarios": ("small",), "total_decisions": 500})
    ck2 = torch.load(train(more, tmp_path, resume=path, progress=False), weights_only=False)
    assert ck2["state"]["decisions"] >= 500 and ck2["state"]["grad_steps"] > ck["state"]["grad_steps"]
    assert ck2["state"]["episode"] > ck["state"]["episode"]  # new training episodes, not the same again


def test_a_bad_config_is_refused():
    for bad in [
        {"scenarios": ()},
        {"scenarios": ("nowhere",)},
        {"gamma": 0.0},
        {"num_envs": 0},
        {"shaping": -1},
    ]:
        with pytest.raises(ValueError):
            OptionTrainConfig(**bad)


def test_the_policy_leaves_the_rule_only_for_a_goal_better_by_the_margin():
    qv = torch.full((2, OPTIONS), -2.0)
    qv[:, RULE_OPTION] = -1.0
    qv[0, 3] = -0.96  # better than the rule by less than the margin
    qv[1, 3] = -0.90  # by more
    pick = masked_argmax(prefer_rule(qv, 0.05), torch.ones(2, OPTIONS, dtype=torch.bool))
    assert pick.tolist() == [RULE_OPTION, 3]


def test_the_untrained_network_flies_the_finish_rule():
    tc = OptionTrainConfig(scenarios=("small",))
    cfg = tc.mission("small")
    a = run_batch(BatchCore(cfg, 3), LearnedOptionPolicy(new_network(tc), tc.deviation_margin), [0, 1, 2])
    b = run_batch(BatchCore(cfg, 3), FinishPolicy(), [0, 1, 2])
    assert (a["field_time"] == b["field_time"]).all() and np.array_equal(a["eta_curve"], b["eta_curve"])
