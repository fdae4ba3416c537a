import numpy as np
import pytest

from trainer.replay import FIELDS, ReplayBuffer, Transitions

CHOICE = np.array([True, True] + [False] * 6)  # two allowed headings: the policy chooses
FORCED = np.array([True] + [False] * 7)  # one: the step is forced


def _step(tr, t, mask, next_mask, reward, chosen=True, ended=False, terminal=False, taken=1):
    one = np.ones(1, dtype=bool)
    return tr.step(
        obs=np.full((1, 2), t, dtype=np.float32),
        mask=mask[None],
        taken=np.array([taken]),
        chosen=one & chosen,
        reward=np.array([reward]),
        stepped=one,
        next_obs=np.full((1, 2), t + 1, dtype=np.float32),
        next_mask=next_mask[None],
        ended=one & ended,
        terminal=np.array([float(terminal)]),
        vehicle=np.zeros(1, dtype=np.int64),
    )


def test_decision_steps_run_from_choice_to_choice():
    tr = Transitions(1, 2, gamma=0.5, decision_steps=True)
    assert len(_step(tr, 0, CHOICE, FORCED, 1.0, taken=3)["action"]) == 0
    assert len(_step(tr, 1, FORCED, FORCED, 2.0)["action"]) == 0
    out = _step(tr, 2, FORCED, CHOICE, 4.0)
    # one transition: from the choice at t = 0 to the next at t = 3
    assert out["action"].tolist() == [3] and out["obs"][0, 0] == 0 and out["next_obs"][0, 0] == 3
    assert np.isclose(out["reward"][0], 1.0 + 0.5 * 2.0 + 0.25 * 4.0)
    assert np.isclose(out["discount"][0], 0.125) and out["done"][0] == 0
    # forced steps that follow no choice make no transition
    tr = Transitions(1, 2, gamma=0.5, decision_steps=True)
    assert len(_step(tr, 0, FORCED, CHOICE, 1.0)["action"]) == 0


def test_episode_end_closes_and_an_overridden_choice_is_dropped():
    tr = Transitions(1, 2, gamma=0.5, decision_steps=True)
    _step(tr, 0, CHOICE, FORCED, 1.0)
    out = _step(tr, 1, FORCED, FORCED, 3.0, ended=True, terminal=True)
    assert np.isclose(out["reward"][0], 2.5) and out["done"][0] == 1 and np.isclose(out["discount"][0], 0.25)
    # the collision rule took the choice: nothing is stored, the forced steps after it neither
    tr = Transitions(1, 2, gamma=0.5, decision_steps=True)
    _step(tr, 0, CHOICE, FORCED, 1.0, chosen=False)
    assert len(_step(tr, 1, FORCED, CHOICE, 1.0)["action"]) == 0


def test_every_step_mode_is_one_step_transitions():
    tr = Transitions(1, 2, gamma=0.9, decision_steps=False)
    for t, mask in enumerate([FORCED, CHOICE, FORCED]):
        out = _step(tr, t, mask, FORCED, 2.0)
        assert out["obs"][0, 0] == t and out["next_obs"][0, 0] == t + 1
        assert np.isclose(out["reward"][0], 2.0) and np.isclose(out["discount"][0], 0.9)
    assert len(_step(tr, 3, FORCED, FORCED, 2.0, chosen=False)["action"]) == 0


def test_replay_buffer_ring_keeps_the_newest():
    rb = ReplayBuffer(3, 2)
    for t in range(5):
        tr = Transitions(1, 2, gamma=0.5, decision_steps=False)
        rb.add(_step(tr, t, CHOICE, CHOICE, float(t)))
    assert rb.size == 3 and sorted(rb.reward.tolist()) == [2.0, 3.0, 4.0]
    b = rb.sample(16, np.random.default_rng(0))
    assert set(b) == set(FIELDS) and b["obs"].shape == (16, 2)


def test_n_step_transitions_sum_n_rewards_and_the_end_cuts_them_short():
    tr = Transitions(1, 2, gamma=0.5, decision_steps=False, n_step=3)
    assert len(_step(tr, 0, CHOICE, CHOICE, 1.0, taken=5)["action"]) == 0
    assert len(_step(tr, 1, CHOICE, CHOICE, 2.0, chosen=False)["action"]) == 0
    out = _step(tr, 2, CHOICE, CHOICE, 4.0)
    # the step 0 transition: three rewards, gamma^3, bootstrapping from the state after step 2
    assert out["action"].tolist() == [5] and out["obs"][0, 0] == 0 and out["next_obs"][0, 0] == 3
    assert np.isclose(out["reward"][0], 1.0 + 0.5 * 2.0 + 0.25 * 4.0) and np.isclose(
        out["discount"][0], 0.125
    )
    out = _step(tr, 3, CHOICE, CHOICE, 8.0, ended=True, terminal=True)
    # the end closes both open ones (step 1's was the collision rule's: never stored), each with
    # the rewards it saw
    assert sorted(out["obs"][:, 0].tolist()) == [2, 3] and (out["next_obs"][:, 0] == 4).all()
    by_start = {
        int(o): (r, d) for o, r, d in zip(out["obs"][:, 0], out["reward"], out["discount"], strict=True)
    }
    assert np.allclose(by_start[2], (4.0 + 0.5 * 8.0, 0.25)) and np.allclose(by_start[3], (8.0, 0.5))
    assert (out["done"] == 1).all()
    # the next episode in the row starts clean
    assert len(_step(tr, 10, CHOICE, CHOICE, 1.0)["action"]) == 0


def test_n_step_rows_are_independent_and_match_a_direct_sum():
    rng = np.random.default_rng(3)
    rows, n, gamma, steps = 4, 4, 0.9, 30
    tr = Transitions(rows, 1, gamma=gamma, decision_steps=False, n_step=n)
    rewards = rng.normal(size=(steps, rows))
    ends = rng.random((steps, rows)) < 0.1
    got = []
    for t in range(steps):
        out = tr.step(
            obs=np.full((rows, 1), t, dtype=np.float32),
            mask=np.tile(CHOICE, (rows, 1)),
            taken=np.zeros(rows, dtype=np.int64),
            chosen=np.ones(rows, dtype=bool),
            reward=rewards[t],
            stepped=np.ones(rows, dtype=bool),
            next_obs=np.full((rows, 1), t + 1, dtype=np.float32),
            next_mask=np.tile(CHOICE, (rows, 1)),
            ended=ends[t],
            terminal=ends[t].astype(np.float32),
            vehicle=np.arange(rows),
        )
        got += [
            (int(v), int(o), float(r))
            for v, o, r in zip(out["vehicle"], out["obs"][:, 0], out["reward"], strict=True)
        ]
    for v, t0, r in got:
        t1 = min([t for t in range(t0, steps) if ends[t, v]] + [t0 + n - 1])
        want = sum(gamma ** (t - t0) * rewards[t, v] for t in range(t0, t1 + 1))
        assert np.isclose(r, want, rtol=1e-5, atol=1e-5), (v, t0)
    # every step that is at least n steps from the run's end, or ended early, closed once
    assert len(got) == len(set((v, t0) for v, t0, _ in got))
    assert len(got) >= rows * (steps - n)


def test_n_step_is_refused_with_decision_steps():
    with pytest.raises(ValueError, match="n_step"):
        Transitions(1, 2, gamma=0.5, decision_steps=True, n_step=3)
