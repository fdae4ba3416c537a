import numpy as np
import pytest

from sim_bridge.rewards import (
    RewardConfig,
    guide_reward,
    obstacle_reward,
    target_reward,
    terminal_reward,
    time_reward,
)

R = RewardConfig()


def test_target_reward_counts_new_declarations():
    assert target_reward(np.array([0, 3]), R).tolist() == [0.0, 1.5]


def test_guide_reward_is_relative_uncertainty_drop():
    assert guide_reward(np.array([0.8]), np.array([0.6]), R)[0] == pytest.approx(0.25)
    assert guide_reward(np.array([0.5]), np.array([0.5]), R)[0] == 0.0


def test_obstacle_reward_is_negative_and_grows_when_closer():
    dist = np.array([1.0, 2.0, 3.0, 1.5])
    near = np.array([[True, True, True, False], [False, False, False, False], [True, False, False, False]])
    r = obstacle_reward(near, dist, 3.0, np.array([False, False, True]), R)
    # row 0: cells at 1 and 2 count (3 is not strictly within R_o): mean closeness (2 + 1) / 2
    assert r[0] == pytest.approx(-1.5 / 100)
    assert r[1] == 0.0
    assert r[2] == pytest.approx(-2.0 / 100 - 10.0)
    far = obstacle_reward(np.array([[False, True, False, False]]), dist, 3.0, np.array([False]), R)
    assert (
        r[0] < 0
        and far[0] < 0
        and abs(obstacle_reward(near[:1] & [True, False, False, False], dist, 3.0, np.array([False]), R)[0])
        > abs(far[0])
    )


def test_time_reward_piecewise():
    assert time_reward(np.array([100]), 500, R)[0] == pytest.approx(0.01 * (400 + 200 + 50))
    assert time_reward(np.array([200]), 500, R)[0] == pytest.approx(0.01 * (300 + 100))
    assert time_reward(np.array([500]), 500, R)[0] == pytest.approx(0.0)


def test_terminal_reward_only_on_end_and_time_only_on_success():
    ended = np.array([True, True, False])
    found = np.array([True, False, True])
    steps = np.array([100, 50, 10])
    r = terminal_reward(ended, found, steps, 500, R)
    assert r[0] == pytest.approx(5.0 + 6.5)
    assert r[1] == 0.0 and r[2] == 0.0
    literal = terminal_reward(ended, found, steps, 500, RewardConfig(time_reward_on_failure=True))
    assert literal[1] == pytest.approx(0.01 * (450 + 250 + 100))
