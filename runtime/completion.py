"""The field protocol's completion test: when may the swarm say "done" (docs/model.md, "Completion").

The map a vehicle keeps is the paper's: ``T = ln(1/P - 1)`` from a prior of ``P = 0.5`` per cell,
so ``-T`` is the log likelihood ratio of "target" against "empty" that the cell's looks give.
At sea targets are sparse: the test puts the prior where it belongs, ``pi = expected_targets /
cells`` per cell, independently, and reads each cell's posterior log-odds of a target as
``l = ln(pi / (1 - pi)) - T``. Nothing else changes: the maps, their fusion and the wire
format stay those of the paper, and the prior is an offset applied where a decision is made.

Per cell, a sequential probability ratio test (Wald) with the mission's error budget spread
over the cells: a cell is *declared* once its posterior is at least ``1 - max_false /
expected_targets`` (the false-declaration budget shared by the targets expected), *cleared*
once it is at most ``max_missed / cells`` (the missed-target budget shared by every cell), and
*open* between the two. The mission is *complete* when, with the declared cells as the
swarm's answer,

* P(some declared cell is empty)      = 1 - prod_declared p       <= ``max_false``, and
* P(an undeclared target remains)     = 1 - prod_undeclared (1 - p) <= ``max_missed``.

Both are exact under the prior (cells independent given the looks), and the per-cell
thresholds are sufficient, not necessary: the swarm may be done with open cells left, as long
as what they hold together stays under budget. Because the test stops on a posterior, the
chance that a completed mission is wrong is at most the budget (the posterior at the stop
bounds it), whatever rule chose the looks.

Sums are kept as ``-log`` of the products (``softplus`` of the log-odds), so a map of 10 000
cells adds them without underflow.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Completion:
    """The completion test of one mission, in the map's own ``T`` units."""

    prior: float
    """ln(pi / (1 - pi)): a cell's prior log-odds of holding a target."""
    t_declare: float
    """A cell with ``T`` at or below this is declared."""
    t_clear: float
    """A cell with ``T`` at or above this is cleared."""
    max_false: float
    """Stated: at most this probability that a declared cell is empty."""
    max_missed: float
    """Stated: at most this probability that a target is left undeclared."""

    @classmethod
    def of(cls, expected_targets: float, cells: int, max_false: float, max_missed: float) -> Completion:
        """The test for ``expected_targets`` in ``cells`` cells at the stated budgets."""
        if not 0.0 < expected_targets < cells:
            raise ValueError(f"expected_targets must lie in (0, {cells}), got {expected_targets}")
        for name, v in (("max_false", max_false), ("max_missed", max_missed)):
            if not 0.0 < v < 0.5:
                raise ValueError(f"{name} must lie in (0, 0.5), got {v}")
        pi = expected_targets / cells
        prior = float(np.log(pi / (1.0 - pi)))
        a = min(max_false / expected_targets, 0.5)
        b = max_missed / cells
        return cls(
            prior=prior,
            t_declare=prior - float(np.log((1.0 - a) / a)),
            t_clear=prior + float(np.log((1.0 - b) / b)),
            max_false=max_false,
            max_missed=max_missed,
        )

    @property
    def false_budget(self) -> float:
        """-ln(1 - max_false): the most the declared cells' ``-ln p`` may add up to."""
        return float(-np.log1p(-self.max_false))

    @property
    def missed_budget(self) -> float:
        """-ln(1 - max_missed): the most the undeclared cells' ``-ln(1 - p)`` may add up to."""
        return float(-np.log1p(-self.max_missed))


def _softplus(x: np.ndarray) -> np.ndarray:
    return np.logaddexp(0.0, x)


def posterior(t: np.ndarray, c: Completion) -> np.ndarray:
    """P(target) per cell under the sparse prior, from the map's ``T``."""
    # beyond 700 the exponential overflows float64 and the posterior is 0 at any precision
    return 1.0 / (1.0 + np.exp(np.minimum(np.asarray(t, dtype=np.float64) - c.prior, 700.0)))


def declared(t: np.ndarray, c: Completion) -> np.ndarray:
    """Cells the test declares (the swarm's answer)."""
    return np.asarray(t) <= np.float32(c.t_declare)


def open_cells(t: np.ndarray, c: Completion) -> np.ndarray:
    """Cells neither declared nor cleared: the ones the completion test may still need."""
    t = np.asarray(t)
    return (t > np.float32(c.t_declare)) & (t < np.float32(c.t_clear))


def terms(t: np.ndarray, c: Completion) -> tuple[np.ndarray, np.ndarray]:
    """Per cell, (its ``-ln p`` if declared else 0, its ``-ln(1 - p)`` if undeclared else 0): the
    parts of the two sums the test bounds."""
    t = np.asarray(t)
    logit = c.prior - t.astype(np.float64)
    d = declared(t, c)
    return np.where(d, _softplus(-logit), 0.0), np.where(d, 0.0, _softplus(logit))


def sums(t: np.ndarray, c: Completion) -> tuple[float, float]:
    """The two sums of :func:`terms` over one map ``t``: what :func:`is_complete` bounds."""
    f, m = terms(t, c)
    return float(f.sum()), float(m.sum())


def probability_of(total: np.ndarray | float) -> np.ndarray:
    """The probability ``1 - exp(-total)`` that a sum of :func:`terms` stands for."""
    return -np.expm1(-np.maximum(total, 0.0))


def risks(t: np.ndarray, c: Completion) -> tuple[float, float]:
    """(P(a declared cell is empty), P(an undeclared target remains)) of one map ``t``."""
    f, m = sums(t, c)
    return float(probability_of(f)), float(probability_of(m))


def is_complete(false_sum: np.ndarray | float, missed_sum: np.ndarray | float, c: Completion) -> np.ndarray:
    """Whether sums of :func:`terms` are both within budget."""
    return (np.asarray(false_sum) <= c.false_budget) & (np.asarray(missed_sum) <= c.missed_budget)


def need(t: np.ndarray, c: Completion) -> np.ndarray:
    """Per cell, the posterior of an open cell (0 for declared and cleared ones): the chance
    that it hides a target the swarm has not yet declared, what a planner goes back for."""
    return np.where(open_cells(t, c), posterior(t, c), 0.0)
