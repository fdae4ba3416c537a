import numpy as np
import pytest

from runtime.grid import DX, DY
from runtime.policies.revisit import REVISIT_DISTANCE, REVISIT_WEAK, RevisitPolicy, suspect_cells
from tests.runtime.test_policies import situation


def _swept():
    """A 90 x 60 map whose every cell was seen empty (above the weak suspects' threshold)."""
    return np.full((60, 90), REVISIT_WEAK + 3.0, dtype=np.float32)


def _in_pass_back(belief, pos=(35, 50), heading=2):
    """Vehicle 0 in the middle strip [30, 60) of a 90 x 60 area, its first pass done."""
    s = situation(pos, heading, belief, others=[(5, 30), (75, 30)])
    planner = RevisitPolicy()
    planner.act(s)  # plans the strip
    return s, planner


def test_the_suspect_is_an_undecided_target_like_cell_of_the_own_strip():
    t = _swept()
    t[5, 50] = -2.2  # the suspect
    t[40, 36] = -0.9  # nearer, but not below -tau
    t[30, 25] = -4.0  # more target-like and nearer, but in the western neighbour's strip
    t[10, 40] = -5.0  # declared already
    s, planner = _in_pass_back(t)
    assert not suspect_cells(s, planner)[0][0], "no suspects during the first pass"
    planner.index[0] = planner.pass_end[0]
    has, cell, belief = suspect_cells(s, planner)
    assert has[0] and tuple(cell[0]) == (50, 5) and belief[0] == pytest.approx(-2.2)
    assert not suspect_cells(s, planner, tau=2.5, weak=-2.5)[0][0]


def test_a_nearer_suspect_comes_first_unless_a_farther_one_leans_much_more():
    # the vehicle is at (35, 50); scores are T + REVISIT_DISTANCE * distance
    t = _swept()
    t[40, 36] = -1.2  # 10.0 cells off: -1.2 + 2.0 = 0.8
    t[5, 50] = -2.5  # 47.4 cells off: -2.5 + 9.5 = 7.0 (by T alone it came first)
    t[20, 45] = -4.4  # 31.6 cells off: -4.4 + 6.3 = 1.9
    s, planner = _in_pass_back(t)
    planner.index[0] = planner.pass_end[0]
    assert pytest.approx(0.2) == REVISIT_DISTANCE  # the scores above are worked for it
    assert tuple(suspect_cells(s, planner)[1][0]) == (36, 40)
    t[30, 40] = -4.4  # 20.6 cells off: -4.4 + 4.1 = -0.3, leaning 3.2 more than the nearest
    s, _ = _in_pass_back(t)
    assert tuple(suspect_cells(s, planner)[1][0]) == (40, 30)


def test_a_vehicle_with_a_suspect_steers_to_it_and_keeps_its_waypoint():
    t = _swept()
    t[5, 50] = -2.2
    s, planner = _in_pass_back(t, pos=(35, 50), heading=0)
    planner.index[0] = waypoint = planner.pass_end[0]
    move = planner.act(s)[0]
    nxt = s.pos[0] + (DX[move], DY[move])
    assert np.hypot(*(nxt - (50, 5))) < np.hypot(*(s.pos[0] - (50, 5)))
    # standing still for longer than the stall limit (the detour, as the sweep sees it) does not
    # skip the waypoint while the suspect is there; once it is gone, the stall rule acts again
    for _ in range(planner.stall + 5):
        planner.act(s)
    assert planner.index[0] == waypoint
    t[5, 50] = REVISIT_WEAK  # cleared: not even a weak suspect
    s, _ = _in_pass_back(t, pos=(35, 50), heading=0)
    for _ in range(planner.stall + 5):
        planner.act(s)
    assert planner.index[0] != waypoint


def test_weak_suspects_come_only_when_the_strip_has_no_suspect_left():
    # the vehicle is at (35, 50) in the strip [30, 60); suspects have T < -1
    t = _swept()
    t[40, 36] = 1.5  # weak, 10.0 cells off: 1.5 + 2.0 = 3.5
    t[5, 50] = -0.5  # weak, 47.4 cells off: -0.5 + 9.5 = 9.0
    t[50, 28] = -0.9  # weak and near, but in the western neighbour's strip
    s, planner = _in_pass_back(t)
    planner.index[0] = planner.pass_end[0]
    has, cell, belief = suspect_cells(s, planner)
    assert has[0] and tuple(cell[0]) == (36, 40) and belief[0] == pytest.approx(1.5)
    assert tuple(suspect_cells(s, planner, weak=1.5)[1][0]) == (50, 5)  # 1.5 is not below 1.5
    t[5, 50] = -1.5  # now a suspect: it comes first, however far
    s, _ = _in_pass_back(t)
    assert tuple(suspect_cells(s, planner)[1][0]) == (50, 5)
    t[5, 50] = t[40, 36] = REVISIT_WEAK  # not below the threshold: no suspect of either kind
    s, _ = _in_pass_back(t)
    assert not suspect_cells(s, planner)[0][0]


def test_revisit_refuses_a_bad_threshold():
    with pytest.raises(ValueError, match="revisit_tau"):
        RevisitPolicy(revisit_tau=-1.0)
    with pytest.raises(ValueError, match="revisit_weak"):
        RevisitPolicy(revisit_weak=-1.5)
