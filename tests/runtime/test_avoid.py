import numpy as np

from runtime.avoid import avoid
from runtime.grid import CIRC, DX, DY, M, allowed_mask, bearing_heading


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
