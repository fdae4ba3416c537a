import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from runtime.mission import episode_seed
from sim_bridge.batch import BatchCore
from sim_bridge.env import parallel_env
from sim_bridge.vector import vector_env


def random_heads(rng, mask):
    return np.argmax(rng.random(mask.shape) * mask, -1)


@pytest.mark.parametrize("fusion", ["evidence", "consensus"])
def test_vector_env_equals_the_batched_core_through_autoresets(fusion):
    env = vector_env("small", num_episodes=4, fusion=fusion, k_max=40)
    assert env.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert env.num_envs == 4 * env.N
    obs, _ = env.reset(seed=9)
    core = BatchCore(env.cfg, 4)
    seq = np.random.SeedSequence(9)
    core.reset(seq.spawn(4))
    rng = np.random.default_rng(0)
    restarts = 0
    for _ in range(100):
        want = np.minimum(core.observations(), 1.0).reshape(env.num_envs, -1)
        assert np.array_equal(obs["observation"], want)
        assert np.array_equal(obs["action_mask"], core.mask.reshape(env.num_envs, 8))
        assert env.observation_space.contains(obs)
        heads = random_heads(rng, obs["action_mask"])
        obs, rew, term, trunc, infos = env.step(heads)
        out = core.step(heads.reshape(4, env.N))
        assert np.array_equal(rew, out.reward.ravel())
        assert np.array_equal(term | trunc, np.repeat(out.ended, env.N))
        assert np.array_equal(infos["taken"], out.taken.ravel())
        if out.ended.any():
            rows = infos["_final_obs"]
            assert np.array_equal(rows, np.repeat(out.ended, env.N))
            final = np.minimum(core.observations(), 1.0).reshape(env.num_envs, -1)
            assert np.array_equal(infos["final_obs"]["observation"][rows], final[rows])
            outcome = core.outcomes()
            for key, val in infos["outcome"].items():
                assert np.array_equal(val[rows], np.repeat(outcome[key], env.N)[rows]), key
            done = np.flatnonzero(out.ended)
            core.reset(seq.spawn(done.size), index=done)
            restarts += done.size
            assert (core.steps[done] == 0).all() and (env.core.steps[done] == 0).all()
    assert restarts >= 4  # k_max = 40: every slot restarted at least once


def test_scenario_episodes_match_the_parallel_env():
    venv = vector_env("small", num_episodes=3)
    obs, _ = venv.reset(options={"episodes": [4, 0, 7]})
    penv = parallel_env("small")
    pobs, _ = penv.reset(options={"episode": 7})
    n = venv.N
    for i, a in enumerate(penv.agents):
        assert np.array_equal(obs["observation"][2 * n + i], pobs[a]["observation"])
    core = BatchCore(venv.cfg, 1)
    core.reset([episode_seed("small", 4)])
    assert np.array_equal(venv.core.pos[0], core.pos[0])


def test_same_seed_same_run_and_bad_actions_rejected():
    def run(seed):
        env = vector_env("small", num_episodes=2, k_max=30)
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(1)
        total = 0.0
        for _ in range(70):
            obs, rew, *_ = env.step(random_heads(rng, obs["action_mask"]))
            total += rew.sum()
        return total, env.core.pos.copy()

    a, b, c = run(3), run(3), run(4)
    assert a[0] == b[0] and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[1], c[1])
    env = vector_env("small", num_episodes=2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(env.num_envs + 1, dtype=np.int64))
    with pytest.raises(ValueError, match="episodes"):
        env.reset(options={"episodes": [1]})
