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

What is known beforehand (a chart mission's datums, docs/missions.md) makes the prior per cell:
``pi_c = expected_targets * density_c``. Every function then takes that cell's prior log-odds
(``prior=``, an array laid out as the ``T`` it is given; :meth:`Completion.prior_map` is the
(H, W) one), and the thresholds move with it: a cell is declared at ``T <= prior_c -
declare_margin`` and cleared at ``T >= prior_c + clear_margin``, the same budgets spread the
same way, so both sums stay exact.
"""

from __future__ import annotations

from dataclasses import dataclass, field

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
    declare_margin: float = 0.0
    """``prior - t_declare``: the evidence a cell needs beyond its prior to be declared."""
    clear_margin: float = 0.0
    """``t_clear - prior``: the evidence against a target a cell needs to be cleared."""
    prior_map: np.ndarray | None = field(default=None, compare=False, repr=False)
    """(H, W) each cell's prior log-odds where they differ (a datum mission), else None."""

    @classmethod
    def of(
        cls,
        expected_targets: float,
        cells: int,
        max_false: float,
        max_missed: float,
        density: np.ndarray | None = None,
    ) -> Completion:
        """The test for ``expected_targets`` in ``cells`` cells at the stated budgets; with
        ``density`` ((H, W), summing to 1 over the area) the prior is ``expected_targets *
        density`` per cell instead of uniform."""
        if not 0.0 < expected_targets < cells:
            raise ValueError(f"expected_targets must lie in (0, {cells}), got {expected_targets}")
        for name, v in (("max_false", max_false), ("max_missed", max_missed)):
            if not 0.0 < v < 0.5:
                raise ValueError(f"{name} must lie in (0, 0.5), got {v}")
        pi = expected_targets / cells
        prior = float(np.log(pi / (1.0 - pi)))
        a = min(max_false / expected_targets, 0.5)
        b = max_missed / cells
        da, db = float(np.log((1.0 - a) / a)), float(np.log((1.0 - b) / b))
        pmap = None
        if density is not None:
            pc = np.clip(expected_targets * np.asarray(density, dtype=np.float64), 1e-12, 1.0 - 1e-9)
            pmap = np.log(pc / (1.0 - pc))
            pmap.flags.writeable = False
        return cls(
            prior=prior,
            t_declare=prior - da,
            t_clear=prior + db,
            max_false=max_false,
            max_missed=max_missed,
            declare_margin=da,
            clear_margin=db,
            prior_map=pmap,
        )

    def padded_prior(self, pad: int = 0) -> np.ndarray | None:
        """(H + 2 pad, W + 2 pad): the per-cell prior on a map padded by ``pad`` cells; None
        where the prior is the one ``prior``."""
        if self.prior_map is None:
            return None
        return np.pad(self.prior_map, pad, constant_values=self.prior)

    def thresholds(self, prior: np.ndarray | float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(declare at or below, clear at or above) ``T`` for cells of ``prior`` log-odds, float32."""
        if prior is None:
            return np.float32(self.t_declare), np.float32(self.t_clear)
        p = np.asarray(prior, dtype=np.float64)
        return (p - self.declare_margin).astype(np.float32), (p + self.clear_margin).astype(np.float32)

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


def posterior(t: np.ndarray, c: Completion, prior: np.ndarray | float | None = None) -> np.ndarray:
    """P(target) per cell under the sparse prior (or the cells' own ``prior``), from the map's ``T``."""
    p = c.prior if prior is None else prior
    # beyond 700 the exponential overflows float64 and the posterior is 0 at any precision
    return 1.0 / (1.0 + np.exp(np.minimum(np.asarray(t, dtype=np.float64) - p, 700.0)))


def declared(t: np.ndarray, c: Completion, prior: np.ndarray | float | None = None) -> np.ndarray:
    """Cells the test declares (the swarm's answer)."""
    return np.asarray(t) <= c.thresholds(prior)[0]


def open_cells(t: np.ndarray, c: Completion, prior: np.ndarray | float | None = None) -> np.ndarray:
    """Cells neither declared nor cleared: the ones the completion test may still need."""
    t = np.asarray(t)
    lo, hi = c.thresholds(prior)
    return (t > lo) & (t < hi)


def terms(
    t: np.ndarray, c: Completion, prior: np.ndarray | float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Per cell, (its ``-ln p`` if declared else 0, its ``-ln(1 - p)`` if undeclared else 0): the
    parts of the two sums the test bounds."""
    t = np.asarray(t)
    logit = (c.prior if prior is None else np.asarray(prior)) - t.astype(np.float64)
    d = declared(t, c, prior)
    return np.where(d, _softplus(-logit), 0.0), np.where(d, 0.0, _softplus(logit))


def sums(t: np.ndarray, c: Completion, prior: np.ndarray | float | None = None) -> tuple[float, float]:
    """The two sums of :func:`terms` over one map ``t``: what :func:`is_complete` bounds."""
    f, m = terms(t, c, prior)
    return float(f.sum()), float(m.sum())


def probability_of(total: np.ndarray | float) -> np.ndarray:
    """The probability ``1 - exp(-total)`` that a sum of :func:`terms` stands for."""
    return -np.expm1(-np.maximum(total, 0.0))


def risks(t: np.ndarray, c: Completion, prior: np.ndarray | float | None = None) -> tuple[float, float]:
    """(P(a declared cell is empty), P(an undeclared target remains)) of one map ``t``."""
    f, m = sums(t, c, prior)
    return float(probability_of(f)), float(probability_of(m))


def is_complete(false_sum: np.ndarray | float, missed_sum: np.ndarray | float, c: Completion) -> np.ndarray:
    """Whether sums of :func:`terms` are both within budget."""
    return (np.asarray(false_sum) <= c.false_budget) & (np.asarray(missed_sum) <= c.missed_budget)


def need(t: np.ndarray, c: Completion, prior: np.ndarray | float | None = None) -> np.ndarray:
    """Per cell, the posterior of an open cell (0 for declared and cleared ones): the chance
    that it hides a target the swarm has not yet declared, what a planner goes back for."""
    return np.where(open_cells(t, c, prior), posterior(t, c, prior), 0.0)
