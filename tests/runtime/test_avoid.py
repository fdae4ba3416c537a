import numpy as np

from runtime.avoid import avoid
from runtime.grid import CIRC, DX, DY, M, allowed_mask, bearing_heading, nearest_allowed


def test_turns_away_from_intruder_within_turn_limit():
    for h in range(M):
        for ang in range(M):
            me = np.array([10, 10])
            other = me + 3 * np.array([DX[ang], DY[ang]])
            pos = np.stack([me, other])[None]
            head = np.array([[h, (ang + 4) % M]])
            mask = allowed_mask(pos, head, 30, 30)
            esc, active = avoid(pos, head, mask, r_d=5)
            a = esc[0, 0]
            assert active[0, 0] and active[0, 1]
            assert mask[0, 0, a], "escape heading outside the turn limit"
            # escape = (bearing + M/2): the chosen heading is the allowed one nearest to it
            escape = (bearing_heading(*(other - me)) + M // 2) % M
            allowed = np.flatnonzero(mask[0, 0])
            assert CIRC[a, escape] == CIRC[allowed, escape].min()
            # and moving along it never brings the vehicle closer than heading straight at j
            nxt = me + np.array([DX[a], DY[a]])
            towards = me + np.array([DX[ang], DY[ang]])
            assert np.linalg.norm(nxt - other) >= np.linalg.norm(towards - other)


def test_inactive_when_no_one_within_rd():
    pos = np.array([[[0, 0], [5, 0], [0, 9]]])
    head = np.zeros((1, 3), dtype=np.int64)
    mask = allowed_mask(pos, head, 20, 20)
    _, active = avoid(pos, head, mask, r_d=5)
    assert not active.any()  # distance exactly R_d is not "within"


def test_two_intruders_sum_of_turn_distances():
    # intruders east and north: escapes W (4) and S (6); best allowed compromise is SW (5)
    pos = np.array([[[10, 10], [12, 10], [10, 8]]])
    head = np.array([[5, 0, 0]])
    mask = allowed_mask(pos, head, 30, 30)
    esc, active = avoid(pos, head, mask, r_d=5)
    assert active[0, 0] and esc[0, 0] == 5


# ---------------------------------------------------------------- the joint rule
from itertools import product  # noqa: E402

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from runtime.avoid import collision_rule, joint  # noqa: E402


def _masks(pos, head, w, h, turn_limit, obstacles):
    return (
        allowed_mask(pos, head, w, h, turn_limit, obstacles),
        allowed_mask(pos, head, w, h, M // 2, obstacles),
    )


def _meet(pos, new):
    """Pairs that end in one cell or swap cells."""
    n = len(pos)
    off = ~np.eye(n, dtype=bool)
    same = (new[:, None] == new[None]).all(-1)
    swap = (new[:, None] == pos[None]).all(-1) & (new[None] == pos[:, None]).all(-1)
    return (same | swap) & off


def _some_joint_move(pos, allowed, blocked):
    """Brute force: is there any joint move within ``allowed`` with no meeting and no vehicle
    in a ``blocked`` cell?"""
    step = np.stack([DX, DY], -1)
    for combo in product(*[np.flatnonzero(row) for row in allowed]):
        new = pos + step[list(combo)]
        if not _meet(pos, new).any() and not blocked[new[:, 1], new[:, 0]].any():
            return True
    return False


@st.composite
def encounters(draw):
    """2-6 vehicles packed near a corner or an edge of a small area, obstacles among them,
    every heading, any request, turn limits of 45 and 90 degrees."""
    w, h = draw(st.integers(4, 12)), draw(st.integers(4, 12))
    n = draw(st.integers(2, 6))
    x0 = draw(st.sampled_from([0, max(0, w // 2 - 2), max(0, w - 5)]))
    y0 = draw(st.sampled_from([0, max(0, h // 2 - 2), max(0, h - 5)]))
    box = [(x, y) for x in range(x0, min(w, x0 + 5)) for y in range(y0, min(h, y0 + 5))]
    cells = draw(st.lists(st.sampled_from(box), min_size=n, max_size=n, unique=True))
    free = [c for c in box if c not in cells]
    rocks = draw(st.lists(st.sampled_from(free), max_size=4, unique=True)) if free else []
    obstacles = np.zeros((h, w), dtype=bool)
    for x, y in rocks:
        obstacles[y, x] = True
    head = np.array(draw(st.lists(st.integers(0, 7), min_size=n, max_size=n)))
    request = np.array(draw(st.lists(st.integers(0, 7), min_size=n, max_size=n)))
    turn_limit = draw(st.sampled_from([1, 2]))
    return np.array(cells), head, request, obstacles, turn_limit


@settings(max_examples=600, deadline=None)
@given(encounters())
def test_joint_rule_never_puts_two_vehicles_in_one_cell_nor_swaps_them(case):
    pos, head, request, obstacles, turn_limit = case
    h, w = obstacles.shape
    mask, wide = _masks(pos, head, w, h, turn_limit, obstacles)
    req = nearest_allowed(request, mask, head)
    taken, ruled = joint(pos, head, mask, wide, req, r_d=5)
    new = pos + np.stack([DX, DY], -1)[taken]
    assert ((new >= 0) & (new < [w, h])).all(), "a vehicle left the area"
    # a vehicle far from every other keeps the policy's heading
    d = np.abs(pos[:, None] - pos[None]).max(-1) + np.eye(len(pos), dtype=int) * 99
    far = (d.min(1) > 2) & (((pos[:, None] - pos[None]) ** 2).sum(-1) + np.eye(len(pos)) * 99 >= 25).all(1)
    assert (taken[far] == req[far]).all() and not ruled[far].any()
    met = _meet(pos, new).any() or obstacles[new[:, 1], new[:, 0]].any()
    if met:  # only where no joint move at all avoids it, even with emergency turns
        assert not _some_joint_move(pos, wide, obstacles)
    if not mask[np.arange(len(pos)), taken].all():  # an emergency turn only when the masks admit none
        assert not _some_joint_move(pos, mask, obstacles)


def test_head_on_both_alter_to_starboard_where_the_paper_rule_collides():
    # two boats run at each other along the north edge, two cells apart
    pos, head = np.array([[57, 0], [59, 0]]), np.array([0, 4])
    mask, wide = _masks(pos, head, 100, 100, 1, None)
    esc, _ = collision_rule("paper", pos, head, mask, wide, head, 5)
    assert (pos + np.stack([DX, DY], -1)[esc])[0].tolist() == (pos + np.stack([DX, DY], -1)[esc])[1].tolist()
    taken, ruled = joint(pos, head, mask, wide, head, 5)
    assert ruled.all() and not _meet(pos, pos + np.stack([DX, DY], -1)[taken]).any()
    assert taken[0] == 7  # east-bound: starboard is south-east; the west-bound's north-west is off the area


def test_colregs_in_open_water():
    step = np.stack([DX, DY], -1)
    # head-on (rule 14): both alter to starboard
    pos, head = np.array([[20, 20], [24, 20]]), np.array([0, 4])
    taken, ruled = joint(pos, head, *_masks(pos, head, 50, 50, 1, None), head, 5)
    assert ruled.all() and taken.tolist() == [7, 3]
    # crossing (rule 15): the boat with the other on her starboard bow gives way, the other
    # keeps her course (rule 17)
    pos, head = np.array([[20, 20], [23, 17]]), np.array([2, 4])  # north-bound; west-bound to NE
    taken, _ = joint(pos, head, *_masks(pos, head, 50, 50, 1, None), head, 5)
    assert taken.tolist() == [1, 4]
    # overtaking (rule 13): the overtaking boat keeps out of the way; the other keeps her course
    pos, head = np.array([[20, 20], [22, 20]]), np.array([0, 0])
    taken, _ = joint(pos, head, *_masks(pos, head, 50, 50, 1, None), head, 5)
    assert taken.tolist() == [7, 0]
    # parallel courses, apart: nobody closes, so the policy keeps both
    pos, head = np.array([[20, 20], [20, 23]]), np.array([0, 0])
    req = np.array([1, 0])
    taken, ruled = joint(pos, head, *_masks(pos, head, 50, 50, 1, None), req, 5)
    assert not ruled.any() and taken.tolist() == [1, 0]
    assert not _meet(pos, pos + step[taken]).any()


def test_a_held_vehicle_is_kept_clear_of():
    pos, head = np.array([[10, 10], [11, 10]]), np.array([0, 4])
    mask, wide = _masks(pos, head, 30, 30, 1, None)
    mask[1], wide[1] = False, False  # vehicle 1 holds its cell (its agent is lost)
    taken, _ = joint(pos, head, mask, wide, head, 5)
    assert (pos[0] + np.array([DX[taken[0]], DY[taken[0]]])).tolist() != pos[1].tolist()
