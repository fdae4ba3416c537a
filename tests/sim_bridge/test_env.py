import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from sim_bridge.batch import BatchCore
from sim_bridge.env import parallel_env


@pytest.mark.parametrize("fusion", ["consensus", "evidence"])
def test_pettingzoo_parallel_api(fusion):
    parallel_api_test(parallel_env("small", fusion=fusion), num_cycles=400)


def test_pettingzoo_parallel_api_with_the_multiscale_view():
    from runtime.observe import ObsSpec

    env = parallel_env("small", fusion="evidence", obs=ObsSpec(multiscale=True))
    parallel_api_test(env, num_cycles=200)
    obs, _ = env.reset(seed=1)
    assert obs["usv_0"]["observation"].shape == (ObsSpec(multiscale=True).size,)


def test_pettingzoo_parallel_seed():
    parallel_seed_test(lambda: parallel_env("small"), num_cycles=200)


def test_observation_dict_and_mask():
    env = parallel_env("small")
    obs, _ = env.reset(seed=3)
    assert env.agents == ["usv_0", "usv_1", "usv_2"]
    for a in env.agents:
        o = obs[a]
        assert o["observation"].shape == (env.cfg.obs.size,) and o["observation"].dtype == np.float32
        assert o["action_mask"].dtype == np.int8 and o["action_mask"].any()
        assert env.observation_space(a).contains(o)


def test_forbidden_action_is_replaced_and_reported():
    env = parallel_env("small", avoidance=False)
    obs, _ = env.reset(seed=1)
    acts = {a: int(np.flatnonzero(obs[a]["action_mask"] == 0)[0]) for a in env.agents}
    _, _, _, _, infos = env.step(acts)
    for a, act in acts.items():
        assert infos[a]["taken"] != act
        assert obs[a]["action_mask"][infos[a]["taken"]] == 1


def test_episode_runs_to_an_end_with_outcome():
    env = parallel_env("small")
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    steps = 0
    while env.agents:
        acts = {a: int(rng.choice(np.flatnonzero(obs[a]["action_mask"]))) for a in env.agents}
        obs, _, term, trunc, infos = env.step(acts)
        steps += 1
    outcome = next(iter(infos.values()))["outcome"]
    assert outcome["steps"] == steps
    assert any(term.values()) or any(trunc.values())
    env.reset(seed=0, options={"episode": 4})
    assert env.agents


@pytest.mark.parametrize(
    ("fusion", "protocol"), [("evidence", "paper"), ("consensus", "paper"), ("evidence", "field")]
)
def test_trajectories_equal_the_batched_core(fusion, protocol):
    # The env's episode run in slot 1 of a 3-episode core, beside two other episodes stepped
    # with other headings: observations, masks, rewards and the end are the same step by step.
    env = parallel_env("small", fusion=fusion, protocol=protocol, n_vehicles=4, k_max=120)
    obs, _ = env.reset(seed=11)
    core = BatchCore(env.cfg, 3)
    core.reset([np.random.SeedSequence(s) for s in (5, 11, 6)])
    rng = np.random.default_rng(2)
    steps = 0
    while env.agents:
        want = core.observations()[1]
        for i, a in enumerate(env.agents):
            assert np.array_equal(obs[a]["observation"], np.minimum(want[i], 1.0))
            assert np.array_equal(obs[a]["action_mask"], core.mask[1, i])
        heads = rng.integers(0, 8, size=(3, core.N))
        obs, rew, term, trunc, infos = env.step(
            dict(zip(env.possible_agents, heads[1].tolist(), strict=True))
        )
        out = core.step(heads)
        steps += 1
        for i, a in enumerate(env.possible_agents):
            assert rew[a] == out.reward[1, i]
            assert infos[a]["taken"] == out.taken[1, i]
            assert infos[a]["overridden"] == out.overridden[1, i]
            assert term[a] or trunc[a] if out.ended[1] else not (term[a] or trunc[a])
        assert np.array_equal(env.core.pos[0], core.pos[1])
        assert np.array_equal(env.core.beliefs.logodds[0], core.beliefs.logodds[1])
    assert steps == core.steps[1]
    assert next(iter(infos.values()))["outcome"] == {k: v[1].item() for k, v in core.outcomes().items()}
