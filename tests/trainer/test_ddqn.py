import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from runtime.mission import episode_seed
from runtime.multiscale import SIZE as MULTISCALE_SIZE
from runtime.observe import ObsSpec
from runtime.policies.onnx import OnnxPolicy, check_contract
from runtime.policies.registry import make_policy
from sim_bridge.batch import BatchCore
from sim_bridge.rollout import run_episodes
from trainer.checkpoint import load_checkpoint
from trainer.ddqn import TrainConfig, ddqn_target, terminal_ends, train
from trainer.export import export
from trainer.network import QPolicy, VehicleQ, masked_argmax


def test_double_dqn_target_by_hand():
    # two transitions, 3 actions shown (the rest masked out)
    q_online_next = torch.tensor([[1.0, 5.0, 2.0] + [0.0] * 5, [4.0, 1.0, 3.0] + [0.0] * 5])
    q_target_next = torch.tensor([[10.0, 20.0, 30.0] + [0.0] * 5, [7.0, 8.0, 9.0] + [0.0] * 5])
    mask = torch.zeros(2, 8, dtype=torch.bool)
    mask[:, :3] = True
    reward = torch.tensor([1.0, -1.0])
    done = torch.tensor([0.0, 1.0])
    y = ddqn_target(q_online_next, q_target_next, mask, reward, done, discount=0.5)
    # row 0: online picks action 1, target values it at 20 -> 1 + 0.5 * 20 (not max 30: double DQN)
    # row 1: terminal -> just the reward
    assert torch.allclose(y, torch.tensor([11.0, -1.0]))
    # an option's transition brings its own gamma^tau: row 0 ran 3 steps at gamma 0.5
    y = ddqn_target(q_online_next, q_target_next, mask, reward, done, discount=torch.tensor([0.125, 0.5]))
    assert torch.allclose(y, torch.tensor([1.0 + 0.125 * 20, -1.0]))


def test_a_k_max_failure_bootstraps_unless_timeout_terminal():
    ended = np.array([True, True, False])
    timed_out = np.array([False, True, True])  # a success or collision, a k_max failure, running
    assert terminal_ends(ended, timed_out, timeout_terminal=False).tolist() == [True, False, False]
    assert terminal_ends(ended, timed_out, timeout_terminal=True).tolist() == [True, True, False]


def test_masks_respected_in_choice_and_target():
    q = torch.tensor([[9.0, 1.0, 2.0, 0, 0, 0, 0, 0]])
    mask = torch.tensor([[False, True, True, False, False, False, False, False]])
    assert masked_argmax(q, mask).item() == 2
    y = ddqn_target(q, torch.arange(8.0)[None] * 10, mask, torch.zeros(1), torch.zeros(1), discount=1.0)
    assert y.item() == 20.0  # the masked best (action 0) is never the target's argmax


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("train")
    tc = TrainConfig(
        scenarios=("small",),
        total_steps=24_000,
        num_envs=8,
        learning_starts=2_000,
        eval_every=0,
        exploration_fraction=0.5,
        checkpoint_every=10_000,
        threads=1,
        seed=3,
        buffer_size=50_000,
        extra={"k_max": 200, "width": 40, "height": 40, "n_vehicles": 2},
    )
    return tc, train(tc, out, progress=False), out


# A search on which learning certainly pays: one boat, three targets, 16 x 16 cells, no obstacles.
# An untrained network's greedy moves wander (mean search time 36..53 steps over four initial
# weights); 8000 transitions of training bring it to 27.5..29.9 (training seeds 1..4 on an AMD
# EPYC, seed 1 also under ATEN_CPU_CAPABILITY=default: 27.8). With a zero learning rate the
# trained network is its initial one (41.0 steps over seeds 1 and 2) and the margin fails.
TINY = {"k_max": 120, "width": 16, "height": 16, "n_vehicles": 1, "n_targets": 3, "n_obstacles": 0}


def _tiny_config(seed: int, **changes) -> TrainConfig:
    return TrainConfig(
        scenarios=("small",),
        total_steps=8_000,
        num_envs=8,
        learning_starts=500,
        eval_every=0,
        exploration_fraction=0.5,
        threads=1,
        seed=seed,
        buffer_size=20_000,
        hidden=64,
        target_network_frequency=200,
        extra=TINY,
        **changes,
    )


def _search_time(q, tc) -> float:
    cfg = tc.mission("small")
    return float(run_episodes(cfg, QPolicy(q), list(range(900_000, 900_032)), batch=32)["search_time"].mean())


def test_training_cuts_the_search_time_of_untrained_networks_by_a_margin(tmp_path):
    tc = _tiny_config(1)
    untrained = []
    for s in range(4):
        torch.manual_seed(s)
        untrained.append(_search_time(VehicleQ(tc.mission("small").obs.size, tc.hidden, 1), tc))
    trained = []
    for seed in (1, 2):
        tc = _tiny_config(seed)
        trained.append(_search_time(load_checkpoint(train(tc, tmp_path / str(seed), progress=False))[1], tc))
    # held-out episodes, greedy, two training seeds against four initial weights: a margin of 20 %
    # of the untrained mean (the runs measured lie 35 % below it), not one run's rounding
    assert np.mean(trained) < 0.8 * np.mean(untrained), (trained, untrained)


def test_training_writes_its_log_curve_and_checkpoints(trained):
    _, _, out = trained
    assert (out / "log.csv").read_text().count("\n") >= 2
    assert (out / "training_curve.png").stat().st_size > 1000
    assert (out / "ckpt_10000.pt").exists()


def test_resume_continues_the_step_count(trained, tmp_path):
    tc, final, _ = trained
    more = dataclasses.replace(tc, total_steps=tc.total_steps + 2_000)
    ck = torch.load(train(more, tmp_path, resume=final, progress=False), weights_only=False)
    assert ck["state"]["step"] >= tc.total_steps + 2_000


def test_export_parity_metadata_and_contract(trained, tmp_path):
    tc, final, _ = trained
    path = tmp_path / "m.onnx"
    meta = export(final, path)
    assert float(meta["parity_max_abs_dq"]) <= float(meta["parity_tolerance"])
    pol = OnnxPolicy(path, spec=ObsSpec(), fusion=tc.fusion)
    assert pol.meta["heading_order"] == "E,NE,N,NW,W,SW,S,SE"
    with pytest.raises(ValueError, match="r_s"):
        OnnxPolicy(path, spec=ObsSpec(r_s=6))
    with pytest.raises(ValueError, match="r_c"):
        OnnxPolicy(path, spec=ObsSpec(r_c=8))
    with pytest.raises(ValueError, match="fusion"):
        OnnxPolicy(path, fusion="consensus" if tc.fusion == "evidence" else "evidence")
    with pytest.raises(ValueError, match="version"):
        check_contract({**pol.meta, "usv_swarm_obs_spec_version": "99"}, ObsSpec(), None, None)
    # the ONNX policy plays the same moves as the torch network it came from
    _, q, _ = load_checkpoint(final)
    cfg = tc.mission("small")
    a = run_episodes(cfg, QPolicy(q), [900_001, 900_002], batch=2)
    b = run_episodes(cfg, pol, [900_001, 900_002], batch=2)
    assert np.array_equal(a["search_time"], b["search_time"])


def test_runtime_loads_the_model_without_torch(trained, tmp_path):
    _, final, _ = trained
    path = tmp_path / "m.onnx"
    export(final, path)
    code = f"""
import sys, numpy as np
from runtime.policies.onnx import OnnxPolicy
pol = OnnxPolicy({str(path)!r})
obs = np.zeros((3, pol.spec.size), dtype=np.float32)
mask = np.zeros((3, 8), dtype=bool); mask[:, 5] = True
a = pol.session.run(["action"], {{"obs": obs, "action_mask": mask}})[0]
assert (a == 5).all(), a
assert "torch" not in sys.modules, "torch was imported"
print("ok")
"""
    r = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=Path(__file__).parents[2],
    )
    assert r.returncode == 0 and "ok" in r.stdout, r.stderr


def test_bad_checkpoint_is_a_clear_error(tmp_path):
    bad = tmp_path / "x.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a usv-swarm training checkpoint"):
        load_checkpoint(bad)


SMALL = {"k_max": 200, "width": 40, "height": 40, "n_vehicles": 2}


def test_the_uncertainty_reward_weight_reaches_the_missions_and_their_rewards():

    paid = []
    for weight in (1.0, 0.0):
        cfg = TrainConfig(scenarios=("paper-c3",), uncertainty_reward=weight).mission("paper-c3")
        assert cfg.rewards.beta_4 == weight
        core = BatchCore(cfg, 1)
        core.reset([episode_seed(cfg.name, 0)])
        # straight east for five steps: new cells every step, nothing declared yet
        paid.append(
            sum(core.step(np.zeros((1, cfg.n_vehicles), dtype=np.int64)).reward.sum() for _ in range(5))
        )
    assert paid[0] - paid[1] > 0.05, "r_g pays for sweeping new cells; without it that is gone"
    # two boats side by side in radio range: the paper's r_g pays each for the other's scans
    # too, the own-sensing r_g only for its own; apart, the two agree
    for gap, fused_pays_more in ((8, True), (30, False)):
        r = {}
        for own in (False, True):
            cfg = TrainConfig(
                scenarios=("small",),
                fusion="evidence",
                own_uncertainty_reward=own,
                extra={**SMALL, "n_obstacles": 0},
            ).mission("small")
            assert cfg.rewards.guide_own == own
            core = BatchCore(cfg, 1, compiled=False)
            core.reset([episode_seed(cfg.name, 0)])
            core.pos[0] = [[2, 5], [2, 5 + gap]]
            core.head[0] = 0
            core._update_masks(slice(None))
            r[own] = sum(core.step(np.zeros((1, 2), dtype=np.int64)).reward for _ in range(4))
        if fused_pays_more:
            assert (r[False] > 1.3 * r[True]).all() and (r[True] > 0).all(), r
        else:
            np.testing.assert_allclose(r[False], r[True], rtol=1e-9)
    with pytest.raises(ValueError, match="uncertainty_reward"):
        TrainConfig(uncertainty_reward=-1.0)


def test_the_time_reward_weight_reaches_the_final_reward_of_a_found_mission():
    from sim_bridge.batch import BatchCore
    from sim_bridge.rewards import time_reward

    last = {}
    for weight in (0.01, 0.2):
        cfg = TrainConfig(scenarios=("small",), time_reward=weight, extra=SMALL).mission("small")
        core = BatchCore(cfg, 1, compiled=False)
        core.reset([episode_seed(cfg.name, 3)])
        policy = make_policy("lawnmower")
        while not (out := core.step(policy.act(core.situation()).reshape(1, -1))).ended.any():
            pass
        assert core.found_step[0] >= 0, "the test episode must end with the targets found"
        last[weight] = (out.reward[0], core.steps[0])
    (r1, k), (r2, _) = last[0.01], last[0.2]
    # the same moves, so only r_c differs at the end: (0.2 - 0.01) x its piecewise steps left
    per_weight = time_reward(np.array([k]), cfg.k_max, dataclasses.replace(cfg.rewards, beta_3=1.0))[0]
    np.testing.assert_allclose(r2 - r1, 0.19 * per_weight, rtol=1e-6)
    assert per_weight > 0
    with pytest.raises(ValueError, match="time_reward"):
        TrainConfig(time_reward=-0.1)


def test_gamma_and_the_multiscale_view_reach_the_missions_and_bad_values_are_refused():
    cfg = TrainConfig(scenarios=("paper-c3",), multiscale=True).mission("paper-c3")
    assert cfg.obs.multiscale and not TrainConfig().mission("paper-c3").obs.multiscale
    assert cfg.obs.size == ObsSpec().size + MULTISCALE_SIZE
    with pytest.raises(ValueError, match="gamma"):
        TrainConfig(gamma=1.0)


def test_a_multiscale_model_exports_and_plays_the_same_moves_under_onnxruntime(tmp_path):
    tc = TrainConfig(
        scenarios=("small",),
        total_steps=3_000,
        num_envs=4,
        learning_starts=1_000,
        eval_every=0,
        threads=1,
        seed=4,
        buffer_size=10_000,
        multiscale=True,
        fusion="evidence",
        extra=SMALL,
    )
    final = train(tc, tmp_path / "run", progress=False)
    path = tmp_path / "p.onnx"
    export(final, path)
    pol = OnnxPolicy(path)
    assert pol.spec.multiscale and pol.spec.size == ObsSpec().size + MULTISCALE_SIZE
    with pytest.raises(ValueError, match="multiscale"):
        OnnxPolicy(path, spec=ObsSpec())  # a configuration without the view is refused
    _, q, _ = load_checkpoint(final)
    cfg = tc.mission("small")
    eps = [900_003, 900_004, 900_005]
    a = run_episodes(cfg, QPolicy(q), eps, batch=3)
    b = run_episodes(cfg, pol, eps, batch=3)
    assert np.array_equal(a["search_time"], b["search_time"]) and np.array_equal(a["steps"], b["steps"])


def test_metadata_and_checkpoints_of_features_this_version_lacks_load_only_where_the_input_fits(
    trained, tmp_path
):
    import json

    from runtime.policies.onnx import model_spec

    tc, final, _ = trained
    path = tmp_path / "m.onnx"
    export(final, path)
    meta = OnnxPolicy(path).meta
    spec = json.loads(meta["obs_spec"])
    del spec["multiscale"]  # a model from before the field existed: the old layout
    check_contract({**meta, "obs_spec": json.dumps(spec)}, ObsSpec(), None, None)
    with pytest.raises(ValueError, match="multiscale"):
        check_contract({**meta, "obs_spec": json.dumps(spec)}, ObsSpec(multiscale=True), None, None)
    # a field this version lacks is dropped; where it changed the input, the size tells
    off = {**meta, "obs_spec": json.dumps({**spec, "global_summary": False, "blocks": 8})}
    assert model_spec(off) == ObsSpec()
    check_contract(off, model_spec(off), None, None)
    on = {
        **off,
        "obs_spec": json.dumps({**spec, "global_summary": True}),
        "obs_size": str(ObsSpec().size + 128),
    }
    with pytest.raises(
        ValueError, match=f"observation size {ObsSpec().size + 128} in the model, {ObsSpec().size} here"
    ):
        check_contract(on, model_spec(on), None, None)
    ck = torch.load(final, weights_only=False)
    old = tmp_path / "old.pt"
    torch.save(
        {**ck, "config": {**ck["config"], "n_step": 1, "demo_policy": "", "global_summary": False}}, old
    )
    assert load_checkpoint(old)[0] == tc
    wide = {k: torch.cat([v, v[:, :128]], 1) if k.endswith("net.0.weight") else v for k, v in ck["q"].items()}
    torch.save({**ck, "q": wide, "config": {**ck["config"], "global_summary": True}}, old)
    with pytest.raises(ValueError, match="does not fit this version's observation"):
        load_checkpoint(old)


def test_parity_tolerance_scales_with_the_q_values_and_ties_may_break_either_way():
    from trainer.export import _same_actions, parity_tolerance

    assert parity_tolerance(np.array([[0.0, 0.0]])) == pytest.approx(1e-5)  # the absolute floor
    assert parity_tolerance(np.array([[-300.0, 2.0]])) == pytest.approx(300 * 1e-4 + 1e-5)
    q = np.array([[1.0, 1.0 + 1e-7, 0.0], [1.0, 2.0, 0.0]])
    mask = np.ones((2, 3), dtype=bool)
    # row 0 is a tie within rounding: either choice is the same model; row 1 is decided
    assert _same_actions(q, mask, np.array([0, 1]), np.array([1, 1]), 1e-5)
    assert not _same_actions(q, mask, np.array([1, 0]), np.array([1, 1]), 1e-5)


def test_export_refuses_a_graph_whose_q_values_differ_beyond_rounding(trained, tmp_path, monkeypatch):
    import onnxruntime as ort

    _, final, _ = trained
    run = ort.InferenceSession.run

    def off_by_a_percent(self, names, feeds):
        q, a = run(self, names, feeds)
        return [q * 1.01, a]

    monkeypatch.setattr(ort.InferenceSession, "run", off_by_a_percent)
    with pytest.raises(ValueError, match="parity check failed"):
        export(final, tmp_path / "w.onnx")
    assert not (tmp_path / "w.onnx").exists()


def test_a_run_shorter_than_learning_starts_warns_learns_and_checkpoints(tmp_path, capsys):
    import csv

    from trainer.checkpoint import default_checkpoint_every
    from trainer.ddqn import learning_start

    assert default_checkpoint_every(5_000) == 1_250 and default_checkpoint_every(10_000_000) == 500_000
    tc = TrainConfig(
        scenarios=("small",),
        total_steps=1_200,
        num_envs=4,
        learning_starts=20_000,
        eval_every=0,
        threads=1,
        batch_size=64,
        buffer_size=5_000,
        hidden=32,
        extra=SMALL,
        checkpoint_every=default_checkpoint_every(1_200),
    )
    assert learning_start(tc) == 300
    assert learning_start(dataclasses.replace(tc, learning_starts=100)) == 100
    final = train(tc, tmp_path, progress=False)
    assert "learning_starts 20000 >= total_steps 1200: learning starts at 300" in capsys.readouterr().err
    last = list(csv.DictReader((tmp_path / "log.csv").open()))[-1]
    assert np.isfinite(float(last["loss"])), last  # it learned: a loss, not nan
    assert final.name == "final.pt" and len(list(tmp_path.glob("ckpt_*.pt"))) >= 3
