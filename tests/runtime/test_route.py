"""Water distances and steering around land."""

import numpy as np
import pytest

from runtime.grid import allowed_mask, move
from runtime.policies.lawnmower import onto_water, steer_towards
from runtime.route import SQRT2, water_distance


def wall_map() -> np.ndarray:
    """20 x 12 water with a wall across x = 10 from y = 0 to y = 8: the way round is below it."""
    w = np.ones((12, 20), dtype=bool)
    w[0:9, 10] = False
    return w


def test_distances_go_round_the_land_and_are_inf_where_it_encloses():
    w = wall_map()
    d = water_distance(w, (15, 2))
    assert d[2, 15] == 0 and d[2, 16] == 1 and d[3, 16] == pytest.approx(SQRT2)
    assert np.isinf(d[~w]).all()
    # straight across the wall is 10 cells; round its end at (10, 9): 2 + 5 sqrt 2 each way
    assert d[2, 5] == pytest.approx(2 * (2 + 5 * SQRT2), rel=1e-6)
    # from (5, 9), level with the wall's end: 5 cells to it, then 5 diagonals and 2 straight
    assert d[9, 5] == pytest.approx(7 + 5 * SQRT2, rel=1e-6)
    closed = w.copy()
    closed[9:, 10] = False  # the wall closes: no way
    assert np.isinf(water_distance(closed, (15, 2))[2, 5])


def test_a_boat_steered_by_water_distance_reaches_a_goal_behind_the_land():
    w = wall_map()
    pos, head, goal = np.array([[5, 2]]), np.array([0]), np.array([[15, 2]])
    for _ in range(60):
        mask = allowed_mask(pos, head, 20, 12, 1, ~w[None])
        head = steer_towards(pos, head, mask, goal, w)
        pos = move(pos, head)
        assert w[pos[0, 1], pos[0, 0]]  # never on land
        if (pos == goal).all():
            break
    assert (pos == goal).all()
    # on open water the straight-line rule is unchanged
    open_ = np.ones_like(w)
    mask = allowed_mask(np.array([[5, 2]]), np.array([0]), 20, 12, 1)
    assert (
        steer_towards(np.array([[5, 2]]), np.array([0]), mask, goal, open_)
        == steer_towards(np.array([[5, 2]]), np.array([0]), mask, goal)
    ).all()


def test_lane_ends_on_land_move_to_the_water_of_their_column():
    w = wall_map()
    pts = onto_water(np.array([[10, 0], [10, 11], [3, 4]]), w)
    assert pts.tolist() == [[10, 9], [10, 11], [3, 4]]


def test_a_rows_answer_does_not_depend_on_the_rows_it_is_asked_with():
    """A boat's agent asks for its own row alone; the simulator asks for every boat of a batch:
    both must steer the same (the swarm plays the simulator's episode step for step)."""
    w = wall_map()
    rng = np.random.default_rng(4)
    cells = np.argwhere(w)[:, ::-1]
    start = cells[rng.choice(len(cells), 40)]
    goal = cells[rng.choice(len(cells), 40)]
    from runtime.route import line_clear

    together = line_clear(w, start, goal)
    alone = np.array([line_clear(w, start[i : i + 1], goal[i : i + 1])[0] for i in range(40)])
    assert (together == alone).all() and together.any() and not together.all()
    head = rng.integers(0, 8, 40)
    mask = allowed_mask(start, head, 20, 12, 1, np.broadcast_to(~w, (40, 12, 20)))
    both = steer_towards(start, head, mask, goal, w)
    each = [
        steer_towards(start[i : i + 1], head[i : i + 1], mask[i : i + 1], goal[i : i + 1], w)[0]
        for i in range(40)
    ]
    assert both.tolist() == each
