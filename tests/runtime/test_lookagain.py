import dataclasses

import numpy as np
import pytest

from runtime.grid import DX, DY
from runtime.policies.lawnmower import LawnmowerPolicy, strip_passes
from runtime.policies.lookagain import LookAgainPolicy, leaving_cells, seen_again
from tests.runtime.test_policies import situation


def _southbound(belief):
    """Vehicle 0 in the middle strip [30, 60) of a 90 x 60 area, at (35, 20) on its first lane
    (x = 35), heading south towards the lane's south end: the lawnmower's move is south."""
    s = situation((35, 20), 6, belief, others=[(5, 30), (75, 30)])
    planner = LookAgainPolicy()
    planner.act(s)  # plans the strip
    planner.index[0] = 1
    assert tuple(planner.plan[0, 1]) == (35, 57) and tuple(planner.strip[0]) == (30, 60)
    heading = LawnmowerPolicy.act(planner, s)
    assert heading[0] == 6
    return s, planner, heading


def test_a_target_leaning_cell_about_to_leave_view_is_looked_at_again():
    t = np.zeros((60, 90), dtype=np.float32)
    t[13, 35] = -3.5  # 7 cells behind: in view now, out of view after the next move south
    t[17, 41] = -3.9  # leaving too, but the next lane (x = 45) sees it again
    t[17, 29] = -4.0  # leaving, but in the western neighbour's strip
    t[14, 31] = -5.0  # declared already
    t[14, 34] = -2.5  # leaving, but not target-leaning enough (tau = 3)
    s, planner, heading = _southbound(t)
    has, cell, tc = leaving_cells(s, planner, heading, 3.0)
    assert has[0] and tuple(cell[0]) == (35, 13) and tc[0] == pytest.approx(-3.5)
    t[13, 35] = 0.0
    s, planner, heading = _southbound(t)
    assert not leaving_cells(s, planner, heading, 3.0)[0][0]
    assert leaving_cells(s, planner, heading, 2.0)[0][0]  # (34, 14) with a lower threshold


def test_the_look_again_move_turns_towards_the_leaving_cell():
    t = np.zeros((60, 90), dtype=np.float32)
    t[16, 30] = -3.5  # behind to the west, at the strip's edge: leaves view after a move south
    s, planner, _ = _southbound(t)
    move = planner.act(s)[0]
    assert move == 5 and s.mask[0, move]  # south-west
    nxt = s.pos[0] + (DX[move], DY[move])
    assert np.hypot(*(nxt - (30, 16))) <= s.spec.r_s  # still in view after the move


def test_seen_again_counts_only_the_rest_of_the_current_pass():
    t = np.zeros((60, 90), dtype=np.float32)
    _, planner, _ = _southbound(t)
    rows = np.zeros(3, dtype=np.int64)
    # next to the first pass's third lane (x = 55); next to the return pass's lane x = 40 only;
    # next to the current leg only (x = 35, the lane being swept now)
    cells = np.array([[52, 30], [38, 30], [33, 40]])
    assert seen_again(planner, rows, cells, 5.5).tolist() == [True, False, False]


@pytest.mark.parametrize("n, first", [(5, 6), (3, 6), (1, 20)])
def test_strip_passes_says_where_the_first_pass_ends(n, first):
    plan, k = strip_passes(0, n, np.array([5, 50]), (100, 100), 10, 7)
    assert k == first and len(plan) in (2 * first, first + 4)
    lanes = np.unique(plan[:k, 0])
    assert np.isin(np.unique(plan[k:, 0]), lanes).sum() <= 1  # the pass back is on other lanes


def test_look_again_refuses_a_bad_threshold():
    with pytest.raises(ValueError, match="tau"):
        LookAgainPolicy(tau=0)
    s = dataclasses.replace(situation((5, 5), 0, np.zeros((20, 20), np.float32)))
    assert LookAgainPolicy().act(s).shape == (1,)


@pytest.mark.parametrize("n", [5, 3])
def test_edge_lanes_move_only_the_first_pass_lanes_nearest_the_area_edges(n):
    w = 100
    for rank in range(n):
        start = np.array([rank * w // n + 2, 50])
        plain, k0 = strip_passes(rank, n, start, (w, 100), 10, 7)
        moved, k = strip_passes(rank, n, start, (w, 100), 10, 7, edge_lane=3)
        assert k == k0 and len(moved) == len(plain)
        assert np.array_equal(moved[k:], plain[k:]), "the pass back stays where it was"
        first, lanes = moved[:k, 0], np.unique(plain[:k0, 0])
        if rank == 0:
            assert first.min() == 3 and lanes.min() > 3
            assert np.array_equal(np.unique(first)[1:], lanes[1:])
        elif rank == n - 1:
            assert first.max() == w - 4 and lanes.max() < w - 4
            assert np.array_equal(np.unique(first)[:-1], lanes[:-1])
        else:
            assert np.array_equal(moved, plain), "an inner strip has no edge lane"
    with pytest.raises(ValueError, match="edge_lane"):
        LawnmowerPolicy(edge_lane=-1)
