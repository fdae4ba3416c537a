import numpy as np

from sim_bridge.bound import sweep_bound, sweep_paths


def test_sweep_bound_by_hand():
    # one sweeper, 30 x 20, R_s = 2: lanes 5 wide at x = 2, 7, ...
    assert sweep_bound(np.array([[2, 10]]), 30, 20, 1, 2) == 8  # lane 0 reaches y = 8 at t = 8
    # lane 0 down (t 0..19), run x = 3..6 along y = 19 (t 20..23), lane 1 up from t = 24:
    # (7, 2) is within 2 of (7, 0) at t = 24 + 17
    assert sweep_bound(np.array([[7, 0]]), 30, 20, 1, 2) == 41
    assert sweep_bound(np.array([[2, 10], [7, 0]]), 30, 20, 1, 2) == 41


def test_every_cell_is_eventually_within_reach_of_a_sweeper():
    cells, times = sweep_paths(100, 100, 5, 7)
    yy, xx = np.mgrid[:100, :100]
    targets = np.stack([xx.ravel(), yy.ravel()], axis=1)[::97]
    for t in targets:
        assert sweep_bound(t[None], 100, 100, 5, 7) <= times.max()
    assert (np.abs(np.diff(cells[times > 0], axis=0)).sum(-1) <= 1).sum() > 0
