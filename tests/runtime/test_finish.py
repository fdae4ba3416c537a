import dataclasses

import numpy as np
import pytest

from runtime.completion import Completion, need
from runtime.mission import scenario
from runtime.policies.finish import FinishPolicy, box_sum, need_goals
from sim_bridge.batch import BatchCore
from sim_bridge.rollout import run_batch
from tests.runtime.test_policies import situation

C = Completion.of(2.0, 90 * 60, 0.01, 0.01)


def _cleared():
    """A 90 x 60 map whose every cell the completion test has cleared."""
    return np.full((60, 90), C.t_clear + 1.0, dtype=np.float32)


def _in_pass_back(belief, pos=(35, 50)):
    """Vehicle 0 in the middle strip [30, 60) of a 90 x 60 area, its first pass done."""
    s = dataclasses.replace(situation(pos, 2, belief, others=[(5, 30), (75, 30)]), completion=C)
    planner = FinishPolicy()
    planner.act(s)  # plans the strip
    return s, planner


def test_box_sum_is_the_window_sum():
    a = np.random.default_rng(1).random((2, 9, 11))
    got = box_sum(a, 2)
    for y, x in [(0, 0), (4, 5), (8, 10), (2, 9)]:
        want = a[:, max(0, y - 2) : y + 3, max(0, x - 2) : x + 3].sum((1, 2))
        assert np.allclose(got[:, y, x], want)


def test_the_goal_is_where_the_open_chance_of_a_target_is_in_the_own_strip():
    t = _cleared()
    t[10, 50] = 0.0  # open: the prior's chance of a target
    t[12, 52] = -2.0  # open and more likely, beside it: the window holds both
    t[40, 20] = -6.0  # most likely of all, but in the western neighbour's strip
    t[45, 40] = C.t_declare - 1  # declared: nothing more needed
    s, planner = _in_pass_back(t)
    assert not need_goals(s, planner)[0][0], "no goals during the first pass"
    planner.index[0] = planner.pass_end[0]
    has, goal = need_goals(s, planner)
    assert has[0] and np.abs(goal[0] - [51, 11]).max() <= 5
    assert planner.since[0] == 0  # the stall clock is held while a goal is out
    assert need(t, C)[40, 20] > need(t, C)[12, 52] > 0 and need(t, C)[45, 40] == 0


def test_nothing_left_in_the_strip_gives_no_goal_and_a_bad_argument_is_refused():
    s, planner = _in_pass_back(_cleared())
    planner.index[0] = planner.pass_end[0]
    assert not need_goals(s, planner)[0][0]
    with pytest.raises(ValueError, match="completion"):
        need_goals(dataclasses.replace(s, completion=None), planner)
    for bad in [{"reach": 0.0}, {"floor": -1.0}]:
        with pytest.raises(ValueError):
            FinishPolicy(**bad)


def test_the_rule_finishes_small_field_missions_right():
    cfg = scenario("small", fusion="evidence", protocol="field")
    res = run_batch(BatchCore(cfg, 6), FinishPolicy(), list(range(6)))
    assert res["complete"].all() and (res["field_time"] < cfg.k_max).all()
    # at <= 1 % + 1 % error, six episodes wrong more than once would be a 1-in-150 draw
    assert res["field_success"].sum() >= 5
    assert (res["p_missed"] <= cfg.max_missed).all() and (res["p_false"] <= cfg.max_false).all()
