"""The batched core's belief bookkeeping: beliefs written cell by cell with their statistics.

Only the cells that change are touched: a vehicle's own disc, the discs of neighbours it has been
hearing continuously (evidence: their newest counts), and a full-map difference only when a
vehicle hears another for the first time after a gap. Uncertainty, declared and unresolved
counts and net upward crossings are kept incrementally from those changes (the unresolved
count only under the field protocol, whose completion rule is its one reader). Consensus fusion
mixes whole maps, so it is full-map work whenever vehicles are in range. A mixin of
:class:`sim_bridge.batch.BatchCore`, whose arrays it uses.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from runtime.belief import from_counts
from runtime.fusion import consensus_fuse, consensus_weights, neighbours
from runtime.stationmap import PACKED_INC


class VehicleRows(NamedTuple):
    """Flat row offsets (K, 1) of vehicles ``veh`` (K,) = ``b * N + i``: add cells (K, S)."""

    own: np.ndarray
    """Into ``cnt``: the vehicle's own counts, ``(veh * N + i) * P``."""
    belief: np.ndarray
    """Into ``T`` and ``tot``: ``veh * P``."""
    episode: np.ndarray
    """Into the per-episode maps (B, P): ``b * P``."""


class BeliefBook:
    """Cell-wise belief updates for B episodes x N vehicles (state lives on the core)."""

    def vehicle_rows(self, veh: np.ndarray) -> VehicleRows:
        n, p = self.N, self.P
        return VehicleRows(((veh * n + veh % n) * p)[:, None], (veh * p)[:, None], (veh // n * p)[:, None])

    def _apply(
        self,
        veh: np.ndarray,
        cells: np.ndarray,
        new_t: np.ndarray,
        old: np.ndarray | None = None,
        flat: np.ndarray | None = None,
    ) -> None:
        """Write beliefs ``new_t`` (K, S) at ``cells`` (K, S) of vehicles ``veh`` (K,) -- the
        flat index ``b * N + i``, unique within the call -- keeping the statistics in step.
        ``old`` and ``flat`` (``veh * P + cells``) save work when the caller has them."""
        if flat is None:
            flat = veh[:, None] * self.P + cells
        tf = self.T.reshape(-1)
        if old is None:
            old = tf[flat]
        tf[flat] = new_t
        thr = self.thr
        od, nd = old <= -thr, new_t <= -thr
        flipped = nd != od
        if flipped.any():  # rare: only threshold crossings need the per-cell bookkeeping
            rows, cols = np.nonzero(flipped)
            f, up = flat[rows, cols], nd[rows, cols]
            # Net upward crossings over the whole step: a cell's flips telescope to
            # final - initial, counted only where the cell was not declared at the start.
            fresh = ~self.decl_start.reshape(-1)[f]
            if self.cfg.rewards.true_targets_only:
                fresh &= self.target_flat.reshape(-1)[veh[rows] // self.N * self.P + f % self.P]
            sign = np.where(up, 1, -1)
            np.add.at(self.crossed.reshape(-1), veh[rows], sign * fresh)
            np.add.at(self.n_declared.reshape(-1), veh[rows], sign)
            self._touched.append(f)
        abs_new, abs_old = np.abs(new_t), np.abs(old)
        if self.count_unresolved:  # only the field protocol's completion reads it
            un, uo = abs_new < thr, abs_old < thr
            if (un != uo).any():
                self.n_unresolved.reshape(-1)[veh] += un.sum(-1, dtype=np.int64) - uo.sum(-1, dtype=np.int64)
        beta = self.neg_beta
        abs_new *= beta
        abs_old *= beta
        deta = np.exp(abs_new, out=abs_new) - np.exp(abs_old, out=abs_old)
        self.eta_sum.reshape(-1)[veh] += deta.sum(-1, dtype=np.float64)
        if self.cfg.obs.global_summary:  # per-block sums cost a scatter-add: only when observed
            bins = veh[:, None] * self.G2 + self.block_p[cells]
            np.add.at(self.eta_blocks.reshape(-1), bins.ravel(), deta.ravel().astype(np.float64))

    def _decode(self, packed: np.ndarray) -> np.ndarray:
        return from_counts(packed & 0xFFFF, packed >> 16, self.cfg.sensor)

    def _absorb(
        self, holder: np.ndarray, source: np.ndarray, cells: np.ndarray, delta: np.ndarray | None = None
    ) -> None:
        """Evidence fusion: holders (K,) take sources' (K,) latest counts at ``cells`` (K, S).
        ``delta``, when the caller knows it, is the packed difference of source and copy."""
        n, p = self.N, self.P
        cntf = self.cnt.reshape(-1)
        j = (source % n)[:, None]
        have = (holder[:, None] * n + j) * p + cells
        if delta is None:
            delta = cntf[(source[:, None] * n + j) * p + cells] - cntf[have]
        cntf[have] += delta
        # holders' cells are unique within a call: the new totals are the old plus delta
        totf, flat = self.tot.reshape(-1), holder[:, None] * p + cells
        after = totf[flat] + delta
        totf[flat] = after
        self._apply(holder, cells, self._decode(after), flat=flat)

    def _own_evidence(
        self, veh: np.ndarray, rows: VehicleRows, cells: np.ndarray, z: np.ndarray, valid: np.ndarray
    ) -> np.ndarray:
        """Add each vehicle's own observations; return the packed increments (K, S)."""
        inc = PACKED_INC[z.view(np.int8) + 2 * valid.view(np.int8)]
        cntf, totf = self.cnt.reshape(-1), self.tot.reshape(-1)
        cntf[rows.own + cells] += inc
        tot_idx = rows.belief + cells
        before = totf[tot_idx]
        after = before + inc
        totf[tot_idx] = after
        # T is decode(tot) cell for cell, so the old beliefs are a gather, not a second decode
        self._apply(veh, cells, self._decode(after), old=self.T.reshape(-1)[tot_idx], flat=tot_idx)
        return inc

    def _fuse_evidence(self, e: np.ndarray, cells: np.ndarray, inc: np.ndarray, contact: np.ndarray) -> None:
        n = self.N
        ee, i, j = np.nonzero(contact & self.contact_prev[e])  # holders' sources in ascending j
        if ee.size:
            # Heard last step too: the copy equalled the source, so the difference is the
            # source's own increment of this step. A holder takes one source per call (its
            # cells stay unique), its sources in ascending order, so its statistics add up in
            # the same order whatever the batch: call r carries every holder's r-th source.
            holder = ee * n + i
            repeat = holder[1:] == holder[:-1]
            if not repeat.any():  # the usual case: no holder hears two continuing sources
                groups: list[np.ndarray | slice] = [slice(None)]
            else:
                k = np.arange(holder.size)
                rank = k - np.maximum.accumulate(np.where(np.r_[True, ~repeat], k, 0))
                groups = [np.flatnonzero(rank == r) for r in range(int(rank.max()) + 1)]
            for sel in groups:
                es, js = ee[sel], j[sel]
                self._absorb(e[es] * n + i[sel], e[es] * n + js, cells[es, js], delta=inc[es, js])
        for ee, i, j in zip(*np.nonzero(contact & ~self.contact_prev[e]), strict=True):
            b = e[ee]
            changed = np.flatnonzero(self.cnt[b, j, j] != self.cnt[b, i, j])
            if changed.size:
                self._absorb(np.array([b * n + i]), np.array([b * n + j]), changed[None, :])

    def _fuse_consensus(self, e: np.ndarray, new: np.ndarray) -> None:
        nbr = neighbours(new, self.cfg.obs.r_c)
        ec = np.flatnonzero((nbr.sum(-1) > 1).any(-1))
        if ec.size == 0:
            return
        b = e[ec]
        old = self.T[b]
        fused = consensus_fuse(old, consensus_weights(nbr[ec]))
        self.T[b] = fused
        self._recount(b, old, fused)

    def _recount(self, b: np.ndarray, old: np.ndarray, new: np.ndarray) -> None:
        """Recompute the statistics of whole maps ``new`` (K, N, P) of episodes ``b`` (K,)."""
        thr, p, cfg = self.thr, self.pad, self.cfg
        nd, od = new <= -thr, old <= -thr
        fresh = ~self.decl_start[b]
        if cfg.rewards.true_targets_only:
            fresh &= self.target_flat[b][:, None, :]
        self.crossed[b] += (nd & fresh).sum(-1) - (od & fresh).sum(-1)
        self.n_declared[b] = nd.sum(-1)
        self.decl_start[b] = nd
        plane = new.reshape(b.size, self.N, self.Hp, self.Wp)[..., p : p + cfg.height, p : p + cfg.width]
        self.n_unresolved[b] = (np.abs(plane) < thr).sum((-2, -1))
        eta = np.exp(np.float32(-cfg.sensor.beta_eta) * np.abs(plane))
        ys, xs = self.block_starts
        sums = np.add.reduceat(np.add.reduceat(eta, ys, axis=-2, dtype=np.float64), xs, axis=-1)
        self.eta_blocks[b] = sums.reshape(b.size, self.N, self.G2)
        self.eta_sum[b] = self.eta_blocks[b].sum(-1)
