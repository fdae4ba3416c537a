import numpy as np
import pytest

from runtime.belief import SensorModel, from_counts
from runtime.completion import Completion, open_cells, risks
from runtime.stationmap import Station

S = SensorModel()
C = Completion.of(2.0, 50, 0.01, 0.01)


def test_the_incremental_sums_match_a_recount():
    st = Station(2, np.ones(50, dtype=bool), S, C)
    rng = np.random.default_rng(0)
    for _ in range(60):
        cells = np.stack([rng.choice(50, 7, replace=False) for _ in range(2)])
        st.add(np.array([0, 1]), cells, rng.random((2, 7)) < 0.3, np.ones((2, 7), dtype=bool))
        for b in range(2):
            c = st.counts[b]
            t = from_counts(c & 0xFFFF, c >> 16, S)
            p_false, p_missed = risks(t, C)
            assert st.p_false(b) == pytest.approx(p_false, rel=1e-9, abs=1e-12)
            assert st.p_missed(b) == pytest.approx(p_missed, rel=1e-9, abs=1e-12)
            assert st.open[b] == open_cells(t, C).sum()
    st.reset(0)
    assert st.open[0] == 50 and not st.complete(0) and st.p_missed(0) == pytest.approx(1 - (1 - 2 / 50) ** 50)


def test_complete_once_every_cell_is_clear_and_the_target_confirmed():
    st = Station(1, np.ones(50, dtype=bool), S, C)
    rest = np.delete(np.arange(50), 7)
    for _ in range(4):  # four misses on every cell but 7: those are cleared
        st.add_scan(rest, np.zeros(49, dtype=bool), np.ones(49, dtype=bool))
    # cell 7 is unseen: its prior 2 / 50 alone is over the missed-target budget
    assert not st.complete(0) and st.open[0] == 1
    looks = 0
    while 7 not in st.declared(0):  # a target: hits until the test declares it
        assert not st.complete(0)
        st.add_scan(np.array([7]), np.array([True]), np.array([True]))
        looks += 1
    assert st.complete(0) and st.declared(0).tolist() == [7] and looks > 4
    status = st.status(0)
    assert status["complete"] and status["p_false"] <= 0.01 and status["p_missed"] <= 0.01
    assert status["open"] == 0


def test_a_station_with_a_per_cell_prior_keeps_exact_sums():
    dens = np.linspace(1.0, 3.0, 50)
    c = Completion.of(2.0, 50, 0.01, 0.01, dens / dens.sum())
    st = Station(1, np.ones(50, dtype=bool), S, c, c.prior_map)
    assert st.p_missed(0) == pytest.approx(1 - np.prod(1 - 2.0 * dens / dens.sum()), rel=1e-9)
    rng = np.random.default_rng(1)
    for _ in range(40):
        cells = rng.choice(50, 9, replace=False)
        st.add_scan(cells, rng.random(9) < 0.3, np.ones(9, dtype=bool))
        t = from_counts(st.counts[0] & 0xFFFF, st.counts[0] >> 16, S)
        p_false, p_missed = risks(t, c, c.prior_map)
        assert st.p_false(0) == pytest.approx(p_false, rel=1e-9, abs=1e-12)
        assert st.p_missed(0) == pytest.approx(p_missed, rel=1e-9, abs=1e-12)
        assert st.open[0] == open_cells(t, c, c.prior_map).sum()
