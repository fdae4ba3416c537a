"""The ground station's map: every vehicle's own observations summed (docs/model.md, "Protocols": the field protocol).

A real mission ends when the swarm itself says so. The ``station`` rule (our default) asks the
question of the map an operator console holds when it hears every boat's scans: the
centralised posterior. The mission is complete when the completion test
(:mod:`runtime.completion`) holds on that map: P(a declared cell is empty) and P(an undeclared
target remains) both within the mission's stated budget; it succeeded when its declared cells
are exactly the targets. Counts are packed like the batched core's (z=1 in the low 16 bits,
z=0 above), so the map is exact; the test's two sums and the open cells are kept
incrementally from the cells each scan changes.
"""

from __future__ import annotations

import numpy as np

from runtime.belief import SensorModel, from_counts
from runtime.completion import Completion, is_complete, open_cells, probability_of, terms

PACKED_INC = np.array([0, 0, 1 << 16, 1], dtype=np.int32)
"""Packed increment by ``z + 2 * valid``: nothing outside the area, z=0 -> 1 << 16, z=1 -> 1."""


class Station:
    """Station maps of ``batch`` episodes over ``inside.size`` flat cells."""

    def __init__(
        self,
        batch: int,
        inside: np.ndarray,
        sensor: SensorModel,
        completion: Completion,
        prior: np.ndarray | None = None,
    ) -> None:
        """``prior``: each flat cell's prior log-odds where they differ (a datum mission; laid
        out as ``inside``), else the completion test's one prior."""
        self.inside, self.sensor, self.completion = inside.ravel(), sensor, completion
        self.prior = None if prior is None else np.asarray(prior, dtype=np.float64).ravel()
        self.counts = np.zeros((batch, self.inside.size), dtype=np.int32)
        n = int(self.inside.sum())
        if self.prior is None:
            f0, m0 = terms(np.zeros(1, dtype=np.float32), completion)
            self._start = (float(f0[0]) * n, float(m0[0]) * n, n)
        else:
            f0, m0 = terms(np.zeros(self.inside.size, dtype=np.float32), completion, self.prior)
            self._start = (float(f0[self.inside].sum()), float(m0[self.inside].sum()), n)
        self.false_sum = np.full(batch, self._start[0])
        """-ln P(every declared cell holds a target), per episode."""
        self.missed_sum = np.full(batch, self._start[1])
        """-ln P(no undeclared cell holds a target), per episode."""
        self.open = np.full(batch, n, dtype=np.int64)
        """Cells neither declared nor cleared, per episode."""
        self.scans = np.zeros(batch, dtype=np.int64)

    def reset(self, b: int) -> None:
        self.counts[b] = 0
        self.false_sum[b], self.missed_sum[b], self.open[b] = self._start
        self.scans[b] = 0

    def add(self, episodes: np.ndarray, cells: np.ndarray, z: np.ndarray, valid: np.ndarray) -> None:
        """One vehicle's scan per row: episodes (K,) unique within the call, cells/z/valid (K, S)."""
        inc = PACKED_INC[z.astype(np.int8) + 2 * valid.astype(np.int8)]
        flat = episodes[:, None] * self.inside.size + cells
        c = self.counts.reshape(-1)
        before = c[flat]
        after = before + inc
        c[flat] = after
        t0 = from_counts(before & 0xFFFF, before >> 16, self.sensor)
        t1 = from_counts(after & 0xFFFF, after >> 16, self.sensor)
        pr = None if self.prior is None else self.prior[cells]
        (f0, m0), (f1, m1) = terms(t0, self.completion, pr), terms(t1, self.completion, pr)
        self.false_sum[episodes] += (f1 - f0).sum(-1)
        self.missed_sum[episodes] += (m1 - m0).sum(-1)
        o0, o1 = open_cells(t0, self.completion, pr), open_cells(t1, self.completion, pr)
        self.open[episodes] += o1.sum(-1) - o0.sum(-1)
        self.scans[episodes] += 1

    def add_scan(self, cells: np.ndarray, z: np.ndarray, inside: np.ndarray, b: int = 0) -> None:
        """One scan of episode ``b`` over flat ``cells`` (S,) with returns ``z`` (S,): only the
        cells ``inside`` the grid that are the station's area are fed. A placeholder index for the others would repeat a
        cell in ``add``'s one fancy assignment, and the last write would drop that cell's real
        increment (cell 0's, for a scan at the top-left corner)."""
        cells = np.asarray(cells)
        inside = np.asarray(inside, dtype=bool).copy()
        inside[inside] = self.inside[cells[inside]]  # a chart's land is scanned, not searched
        n = int(inside.sum())
        self.add(
            np.array([b]),
            cells[inside][None],
            np.asarray(z, dtype=bool)[inside][None],
            np.ones((1, n), dtype=bool),
        )

    def belief(self, b: int) -> np.ndarray:
        """The station map of episode ``b``: log-odds T per flat cell."""
        c = self.counts[b]
        return from_counts(c & 0xFFFF, c >> 16, self.sensor)

    def declared(self, b: int) -> np.ndarray:
        """Flat cells the completion test declares targets."""
        return np.flatnonzero((self.belief(b) <= self.completion.thresholds(self.prior)[0]) & self.inside)

    def p_false(self, b: np.ndarray | int = slice(None)) -> np.ndarray:
        """P(a declared cell is empty) of episodes ``b``."""
        return probability_of(self.false_sum[b])

    def p_missed(self, b: np.ndarray | int = slice(None)) -> np.ndarray:
        """P(an undeclared target remains) of episodes ``b``."""
        return probability_of(self.missed_sum[b])

    def complete(self, b: np.ndarray | int = slice(None)) -> np.ndarray:
        """Whether episodes ``b`` pass the completion test (after at least one scan)."""
        return is_complete(self.false_sum[b], self.missed_sum[b], self.completion) & (self.scans[b] > 0)

    def status(self, b: int = 0) -> dict:
        """The test's state of episode ``b``, as the outcome JSON and the world's status carry it:
        the stated budgets, the achieved probabilities, the open cells and the declared ones."""
        c = self.completion
        return {
            "max_false": c.max_false,
            "max_missed": c.max_missed,
            "p_false": round(float(self.p_false(b)), 6),
            "p_missed": round(float(self.p_missed(b)), 6),
            "open": int(self.open[b]),
            "complete": bool(self.complete(b)),
            "declared": self.declared(b).tolist(),
        }
