import itertools

import numpy as np
import pytest

from runtime.belief import SensorModel, from_counts
from runtime.completion import Completion, declared, need, open_cells, posterior, risks
from runtime.mission import scenario

S = SensorModel()


def test_thresholds_follow_from_the_stated_budgets():
    c = Completion.of(2.0, 10_000, 0.01, 0.01)
    # a declared cell: posterior at least 1 - 0.01 / 2; a cleared one: at most 0.01 / 10 000
    assert posterior(np.array([c.t_declare]), c)[0] == pytest.approx(1 - 0.005, rel=1e-9)
    assert posterior(np.array([c.t_clear]), c)[0] == pytest.approx(1e-6, rel=1e-6)
    assert posterior(np.zeros(1), c)[0] == pytest.approx(2e-4, rel=1e-9)  # the sparse prior
    tighter = Completion.of(2.0, 10_000, 0.001, 0.001)
    assert tighter.t_declare < c.t_declare and tighter.t_clear > c.t_clear
    for bad in [(0.0, 100, 0.01, 0.01), (2.0, 100, 0.0, 0.01), (2.0, 100, 0.01, 0.6)]:
        with pytest.raises(ValueError):
            Completion.of(*bad)


def test_the_mission_states_its_confidence():
    mc = scenario("paper-c2", max_false=0.02, max_missed=0.005, expected_targets=3.0)
    c = mc.completion
    assert (c.max_false, c.max_missed) == (0.02, 0.005)
    assert posterior(np.zeros(1), c)[0] == pytest.approx(3e-4)
    assert scenario("paper-c2").completion.prior == pytest.approx(np.log(2e-4 / (1 - 2e-4)))
    with pytest.raises(ValueError, match="max_missed"):
        scenario("paper-c2", max_missed=0.0)
    # the field protocol's step limit is twice the paper's unless given
    assert scenario("paper-c2", protocol="field").k_max == 1000
    assert scenario("paper-c2", protocol="field", k_max=600).k_max == 600


def test_risks_are_the_exact_products_over_cells():
    c = Completion.of(1.5, 40, 0.05, 0.05)
    rng = np.random.default_rng(3)
    t = from_counts(rng.integers(0, 20, 40), rng.integers(0, 12, 40), S)
    p = posterior(t, c)
    d = declared(t, c)
    p_false, p_missed = risks(t, c)
    assert p_false == pytest.approx(1 - np.prod(p[d]), rel=1e-9, abs=1e-15)
    assert p_missed == pytest.approx(1 - np.prod(1 - p[~d]), rel=1e-9)
    assert np.all(need(t, c)[~open_cells(t, c)] == 0)
    assert np.allclose(need(t, c)[open_cells(t, c)], p[open_cells(t, c)])


def test_the_missed_probability_is_the_chance_of_a_target_left_under_the_prior():
    """Brute force on 6 cells: enumerate every placement of targets (each cell independently
    with the prior), weigh it by the looks' likelihood, and compare P(a target among the
    undeclared cells) with the test's number."""
    n, m = 6, 1.2
    c = Completion.of(m, n, 0.1, 0.1)
    pos, neg = np.array([3, 0, 1, 5, 2, 0]), np.array([1, 2, 0, 0, 3, 0])
    t = from_counts(pos, neg, S)
    d = declared(t, c)
    pi = m / n
    total = missed = false = 0.0
    for truth in itertools.product([0, 1], repeat=n):
        x = np.array(truth, dtype=bool)
        w = np.prod(np.where(x, pi * S.d**pos * (1 - S.d) ** neg, (1 - pi) * S.f**pos * (1 - S.f) ** neg))
        total += w
        missed += w * bool((x & ~d).any())
        false += w * bool((~x & d).any())
    p_false, p_missed = risks(t, c)
    assert p_missed == pytest.approx(missed / total, rel=1e-5)
    assert p_false == pytest.approx(false / total, rel=1e-5, abs=1e-12)


def test_a_per_cell_prior_moves_the_thresholds_and_keeps_the_sums_exact():
    n, m = 40, 1.5
    rng = np.random.default_rng(5)
    even = Completion.of(m, n, 0.05, 0.05, np.full(n, 1 / n))
    plain = Completion.of(m, n, 0.05, 0.05)
    t = from_counts(rng.integers(0, 20, n), rng.integers(0, 12, n), S)
    # an even density is the one prior: the same test
    assert np.allclose(even.prior_map, plain.prior)
    assert risks(t, even, even.prior_map) == pytest.approx(risks(t, plain), rel=1e-9, abs=1e-15)
    # a datum: the cells near it need less evidence to be declared, more to be cleared
    dens = np.exp(-0.5 * ((np.arange(n) - 10) / 3.0) ** 2)
    dens /= dens.sum()
    c = Completion.of(m, n, 0.05, 0.05, dens)
    lo, hi = c.thresholds(c.prior_map)
    assert lo[10] > lo[39] and hi[10] > hi[39]
    assert (lo == (c.prior_map - c.declare_margin).astype(np.float32)).all()
    p = posterior(t, c, c.prior_map)
    d = declared(t, c, c.prior_map)
    p_false, p_missed = risks(t, c, c.prior_map)
    assert p_false == pytest.approx(1 - np.prod(p[d]), rel=1e-9, abs=1e-15)
    assert p_missed == pytest.approx(1 - np.prod(1 - p[~d]), rel=1e-9)
    # at T = 0 every cell's posterior is its prior, m * density
    assert posterior(np.zeros(n), c, c.prior_map) == pytest.approx(m * dens, rel=1e-9)
