import dataclasses

import numpy as np
import pytest

from runtime.completion import Completion
from runtime.grid import DX, DY
from runtime.mission import episode_seed, scenario
from runtime.option_input import OTHER_FIELDS, OTHERS, option_input, option_input_size, own_risks
from runtime.options import (
    OPTION_RANGES,
    OPTIONS,
    RULE_OPTION,
    OptionState,
    option_available,
    option_goals,
    option_length,
)
from runtime.policies.finish import FinishPolicy, box_sum
from runtime.policies.options import (
    GreedyOptionPolicy,
    OptionPolicy,
    OthersLooks,
    option_gain,
    voronoi_need,
    with_goals,
)
from sim_bridge.batch import BatchCore
from sim_bridge.rollout import run_batch
from tests.runtime.test_policies import situation

C = Completion.of(2.0, 90 * 60, 0.01, 0.01)


def _field(belief, pos=(45, 30), others=(), step=1):
    return dataclasses.replace(situation(pos, 2, belief, others=others, step=step), completion=C)


def _cleared():
    return np.full((60, 90), C.t_clear + 1.0, dtype=np.float32)


def test_goals_are_eight_headings_at_each_range_clipped_to_the_area():
    pos = np.array([[45, 30], [0, 0]])
    goals = option_goals(pos, (90, 60), 7)
    assert goals.shape == (2, OPTIONS, 2) and 8 * len(OPTION_RANGES) + 1 == OPTIONS
    assert (goals[:, RULE_OPTION] == pos).all()  # the rule option has no goal of its own
    for k in range(RULE_OPTION):
        h, reach = k // len(OPTION_RANGES), OPTION_RANGES[k % len(OPTION_RANGES)] * 7
        assert tuple(goals[0, k]) == (45 + DX[h] * reach, 30 + DY[h] * reach)
    assert option_length(pos[:1].repeat(OPTIONS, 0), goals[0]).tolist() == [
        r * 7 for r in OPTION_RANGES
    ] * 8 + [0]
    assert (goals[1] >= 0).all() and (goals[1, :, 0] <= 89).all() and (goals[1, :, 1] <= 59).all()
    # from the corner the options that point out of the area end where they start: not offered
    ok = option_available(pos[1:], goals[1:], np.ones((60, 90), dtype=bool))[0]
    assert ok.any() and not ok.all()
    assert ok[RULE_OPTION] and all(not ok[k] for k in range(RULE_OPTION) if tuple(goals[1, k]) == (0, 0))


def test_an_option_whose_goal_is_land_is_not_offered():
    water = np.ones((60, 90), dtype=bool)
    water[30, 52] = False  # the goal of heading east at one R_s
    goals = option_goals(np.array([[45, 30]]), (90, 60), 7)
    ok = option_available(np.array([[45, 30]]), goals, water)[0]
    east = [k for k in range(RULE_OPTION) if tuple(goals[0, k]) == (52, 30)]
    assert len(east) == 1 and not ok[east[0]] and ok.sum() == OPTIONS - 1


def test_an_option_ends_on_arrival_at_its_deadline_or_on_a_new_mission():
    st = OptionState.empty(3)
    pos, step = np.array([[10, 10], [10, 10], [10, 10]]), np.array([5, 5, 5])
    assert st.ended(pos, step).all()  # none yet
    goals = option_goals(pos, (90, 60), 7)
    st.begin(np.arange(3), np.array([0, 1, RULE_OPTION]), goals, pos, step, 7)
    assert (st.deadline[:2] > step[:2] + option_length(pos[:2], st.goal[:2])).all()
    assert st.deadline[2] == step[2] + 7  # the rule option: R_s steps, wherever it goes
    assert not st.ended(pos, step + 1).any()
    arrived = st.ended(st.goal + np.array([1, 0]), step + 1)  # within one cell of the goal
    assert arrived[:2].all() and not arrived[2]
    assert st.ended(pos, st.deadline).all() and st.ended(pos, np.zeros(3, dtype=np.int64)).all()


def test_the_policy_holds_its_option_until_it_ends():
    t = _cleared()
    t[30, 70:75] = 0.0  # open cells to the east
    pol = GreedyOptionPolicy()
    s = _field(t)
    pol.act(s)
    goal = pol.state.goal[0].copy()
    assert goal[0] > 45  # towards the open cells
    t2 = _cleared()
    t2[30, 10:15] = 0.0  # the need moves west: an option in flight is not re-decided
    pol.act(_field(t2, pos=(46, 30), step=2))
    assert (pol.state.goal[0] == goal).all()
    pol.act(_field(t2, pos=tuple(goal), step=3))  # arrived: a new option, now west
    assert pol.state.goal[0, 0] < goal[0]


def test_option_gain_sums_the_windows_along_the_line():
    t = _cleared()
    t[30, 59] = 0.0  # two R_s east of (45, 30)
    s = _field(t)
    n = voronoi_need(s, np.array([0]))
    window = box_sum(n, 5)
    goals = option_goals(s.pos, s.shape, 7)
    gain = option_gain(window, s.pos, goals, 7)[0]
    east = [k for k in range(RULE_OPTION) if goals[0, k, 1] == 30 and goals[0, k, 0] > 45]
    far = [k for k in east if goals[0, k, 0] >= 59]
    # the options that reach it count it once (the window at every R_s, the goal's last); the
    # shortest ends with its window short of it
    assert n.sum() > 0 and np.allclose(gain[far], n.sum()) and len(far) == len(east) - 1
    assert np.allclose(gain[[k for k in east if k not in far]], 0.0)
    west = [k for k in range(RULE_OPTION) if goals[0, k, 1] == 30 and goals[0, k, 0] < 45]
    assert np.allclose(gain[west], 0.0)


def test_the_need_counts_only_the_vehicles_voronoi_share():
    t = np.zeros((60, 90), dtype=np.float32)
    s = _field(t, pos=(20, 30), others=[(70, 30)])
    n = voronoi_need(s, np.array([0]))[0]
    assert n[30, 20] > 0 and n[30, 44] > 0 and n[30, 46] == 0 and n[30, 70] == 0
    with pytest.raises(ValueError, match="completion"):
        voronoi_need(dataclasses.replace(s, completion=None), np.array([0]))


def test_the_input_has_its_size_and_tells_needed_from_done():
    t = _cleared()
    s = _field(t, others=[(10, 10), (85, 55), (40, 32)])
    goals = option_goals(s.pos, s.shape, 7)
    ok = option_available(s.pos, goals, s.water)
    with pytest.raises(ValueError, match="goals"):
        option_input(OthersLooks().add(s), np.array([0]), np.zeros((1, 5), dtype=np.float32), goals, ok)
    # vehicle 1 flies to (19, 10), vehicle 2's goal was not heard, vehicle 3 flies to (40, 23)
    heard = np.array([[[0, 0], [19, 10], [0, 0], [40, 23]]])
    s = dataclasses.replace(s, swarm_goal=heard, swarm_goal_known=np.array([[False, True, False, True]]))
    with pytest.raises(ValueError, match="looked"):
        option_input(s, np.array([0]), np.zeros((1, 5), dtype=np.float32), goals, ok)
    s = OthersLooks().add(s)
    x = option_input(s, np.array([0]), np.zeros((1, 5), dtype=np.float32), goals, ok)
    assert x.shape == (1, option_input_size(5)) and x.dtype == np.float32
    others = x[0, -OTHER_FIELDS * OTHERS :].reshape(OTHERS, OTHER_FIELDS)
    assert others[:3, 2].tolist() == [1.0, 1.0, 1.0] and not others[3].any()
    assert np.hypot(*others[0, :2]) < np.hypot(*others[1, :2]) < np.hypot(*others[2, :2])  # nearest first
    # nearest first: (40, 32) is vehicle 3, then (10, 10) vehicle 1, then (85, 55) vehicle 2
    assert others[:, 5].tolist() == [1.0, 1.0, 0.0, 0.0]
    assert np.allclose(others[0, 3:5] * 90, [40 - 45, 23 - 30]) and np.allclose(
        others[1, 3:5] * 90, [19 - 45, 10 - 30]
    )
    assert not others[2, 3:5].any()
    done = own_risks(s, np.array([0]))[0]
    fresh = own_risks(_field(np.zeros((60, 90), dtype=np.float32)), np.array([0]))[0]
    assert done[1] < 0 < fresh[1] and (np.abs(fresh) <= 1).all()


def test_the_greedy_choice_finishes_small_field_missions():
    cfg = scenario("small", fusion="evidence", protocol="field")
    res = run_batch(BatchCore(cfg, 4), GreedyOptionPolicy(), list(range(4)))
    assert res["complete"].all() and not res["collided"].any()
    assert (res["p_missed"] <= cfg.max_missed).all() and res["field_success"].sum() >= 3
    with pytest.raises(ValueError):
        GreedyOptionPolicy(floor=-1.0)


class _AlwaysRule(OptionPolicy):
    def choose(self, s, rows, goals, available):
        assert available[:, RULE_OPTION].all()
        return np.full(rows.size, RULE_OPTION)


def test_always_the_rule_option_is_the_finish_rule_step_for_step():
    cfg = scenario("small", fusion="evidence", protocol="field")
    a = run_batch(BatchCore(cfg, 3), _AlwaysRule(), [0, 1, 2])
    b = run_batch(BatchCore(cfg, 3), FinishPolicy(), [0, 1, 2])
    assert (a["field_time"] == b["field_time"]).all() and (a["field_success"] == b["field_success"]).all()
    assert np.array_equal(a["eta_curve"], b["eta_curve"])


def test_the_simulator_hears_the_goals_chosen_before_this_step_and_none_at_step_0():
    core = BatchCore(scenario("small", protocol="field"), 2)
    core.reset([episode_seed("small", e) for e in (0, 1)])
    s = core.situation()
    state = OptionState.empty(6)
    state.option[:] = [3, -1, 7, 2, RULE_OPTION, -1]
    state.goal[:] = np.arange(12).reshape(6, 2)
    steps = np.array([0, 0, 0, 5, 5, 5])
    h = with_goals(dataclasses.replace(s, step=steps), state)
    assert h.swarm_goal.shape == (6, 3, 2) and h.swarm_goal_known.shape == (6, 3)
    assert not h.swarm_goal_known[:3].any()  # step 0: the poses follow no command
    assert h.swarm_goal_known[3:].tolist() == [[True, True, False]] * 3
    assert (h.swarm_goal[4] == state.goal[3:]).all() and (h.swarm_goal[0] == state.goal[:3]).all()
    assert with_goals(h, OptionState.empty(6)) is h  # an agent's heard goals stay as they are


def test_where_the_others_looked_counts_their_discs_from_the_heard_poses():
    from runtime.observe import disc_cells
    from runtime.option_input import others_cover

    t = np.zeros((60, 90), dtype=np.float32)
    s = _field(t, pos=(45, 30), others=[(10, 10), (80, 50)])
    s = dataclasses.replace(s, swarm_known=np.array([[True, True, False]]))  # (80, 50) not heard
    looks = OthersLooks()
    once = looks.add(s).others_looked[0].copy()
    dy, dx = disc_cells(7)
    inside = (10 + dx >= 0) & (10 + dy >= 0)
    assert once.sum() == inside.sum() and once[10, 10] == 1 and once[30, 45] == 0 and once[50, 80] == 0
    twice = looks.add(dataclasses.replace(s, step=np.array([2])))
    assert twice.others_looked[0, 10, 10] == 2
    assert looks.add(dataclasses.replace(s, step=np.array([0]))).others_looked[0].sum() == once.sum()
    # the options towards (10, 10) run through looked-at water; those east see none of it
    goals = option_goals(s.pos, s.shape, 7)
    seen = looks.add(dataclasses.replace(s, pos=np.array([[17, 17]]), step=np.array([3])))
    cover = others_cover(seen, np.array([0]), option_goals(seen.pos, seen.shape, 7))[0]
    assert cover.shape == (OPTIONS,) and (cover >= 0).all() and (cover <= 1).all()
    north_west = 3 * len(OPTION_RANGES)  # heading NW, the shortest range
    east = 0
    assert cover[north_west] > 0.5 and cover[east + 2] == 0.0
    assert goals.shape == (1, OPTIONS, 2)
