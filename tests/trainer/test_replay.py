import numpy as np

from trainer.replay import FIELDS, ReplayBuffer, transitions

MASK = np.array([True, True] + [False] * 6)


def _step(t, reward, chosen=True, stepped=True, terminal=False, taken=1, rows=1):
    one = np.ones(rows, dtype=bool)
    return transitions(
        obs=np.full((rows, 2), t, dtype=np.float32),
        mask=np.tile(MASK, (rows, 1)),
        taken=np.full(rows, taken),
        chosen=one & chosen,
        reward=np.full(rows, reward),
        stepped=one & stepped,
        next_obs=np.full((rows, 2), t + 1, dtype=np.float32),
        next_mask=np.tile(MASK, (rows, 1)),
        terminal=np.full(rows, float(terminal)),
        vehicle=np.arange(rows),
    )


def test_a_chosen_step_is_one_transition_and_an_overridden_or_idle_one_none():
    out = _step(4, 2.0, taken=3, terminal=True)
    assert out["action"].tolist() == [3] and out["obs"][0, 0] == 4 and out["next_obs"][0, 0] == 5
    assert out["reward"].dtype == np.float32 and np.isclose(out["reward"][0], 2.0) and out["done"][0] == 1
    assert len(_step(0, 1.0, chosen=False)["action"]) == 0  # the collision rule chose
    assert len(_step(0, 1.0, stepped=False)["action"]) == 0  # the episode had ended


def test_replay_buffer_ring_keeps_the_newest():
    rb = ReplayBuffer(3, 2)
    for t in range(5):
        rb.add(_step(t, float(t)))
    assert rb.size == 3 and sorted(rb.reward.tolist()) == [2.0, 3.0, 4.0]
    rb.add(_step(9, 9.0, rows=2))
    assert rb.size == 3 and sorted(rb.reward.tolist()) == [4.0, 9.0, 9.0]
    b = rb.sample(16, np.random.default_rng(0))
    assert set(b) == set(FIELDS) and b["obs"].shape == (16, 2)
