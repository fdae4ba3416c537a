"""The batched core's belief bookkeeping: beliefs written cell by cell with their statistics.

Only the cells that change are touched: a vehicle's own disc, the discs of neighbours it has been
hearing continuously (evidence: their newest counts), and a full-map difference only when a
vehicle hears another for the first time after a gap. Uncertainty, declared and unresolved
counts and net upward crossings are kept incrementally from those changes (the unresolved
count only under the field protocol, whose completion rule is its one reader). Consensus fusion
mixes whole maps, so it is full-map work whenever vehicles are in range. A component the
batched core (:class:`sim_bridge.batch.BatchCore`) holds: it owns the belief arrays and their
statistics; of the core it reads only the episodes' true target cells (``target_flat``, for
rewards on true targets only), an array the core fills in place.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from runtime.belief import from_counts
from runtime.fusion import consensus_fuse, consensus_weights, neighbours
from runtime.mission import MissionConfig
from runtime.stationmap import PACKED_INC

BLOCKS = 8
"""A whole map's uncertainty (``Beliefs.recount``) is summed in float64 block by block,
BLOCKS x BLOCKS blocks of the area, then over the blocks."""


class VehicleRows(NamedTuple):
    """Flat row offsets (K, 1) of vehicles ``veh`` (K,) = ``b * N + i``: add cells (K, S)."""

    own: np.ndarray
    """Into ``cnt``: the vehicle's own counts, ``(veh * N + i) * P``."""
    belief: np.ndarray
    """Into ``logodds`` and ``tot``: ``veh * P``."""
    episode: np.ndarray
    """Into the per-episode maps (B, P): ``b * P``."""


class Beliefs:
    """Every vehicle's belief of B episodes x N vehicles over the padded cells (P of them), with
    the statistics kept from each change."""

    def __init__(self, cfg: MissionConfig, batch: int, target_flat: np.ndarray) -> None:
        self.cfg, self.B, self.N = cfg, batch, cfg.n_vehicles
        sensor, p = cfg.sensor, cfg.obs.pad
        self.pad, self.Hp, self.Wp = p, cfg.height + 2 * p, cfg.width + 2 * p
        self.P = self.Hp * self.Wp
        self.thr = np.float32(sensor.threshold)
        self.qh, self.qm = np.float32(sensor.q_hit), np.float32(sensor.q_miss)
        self.neg_beta = np.float32(-sensor.beta_eta)
        # a whole map's uncertainty is summed block by block (BLOCKS x BLOCKS), then the blocks
        self.block_starts = (
            np.unique(np.arange(cfg.height) * BLOCKS // cfg.height, return_index=True)[1],
            np.unique(np.arange(cfg.width) * BLOCKS // cfg.width, return_index=True)[1],
        )
        self.target_flat = target_flat  # (B, P) the core's truth: rewards on true targets only
        B, N, P = batch, self.N, self.P
        self.logodds = np.zeros((B, N, P), dtype=np.float32)
        """(B, N, P) each vehicle's belief T (log-odds, negative = target-like)."""
        if cfg.fusion == "evidence":
            # Counts are packed: z=1 count in the low 16 bits, z=0 count above. Copies never
            # exceed their source, so packed differences never borrow across the halves.
            # cnt[b, i, j]: what holder i knows of source j's own counts ([b, i, i]: its own).
            self.cnt = np.zeros((B, N, N, P), dtype=np.int32)
            self.tot = np.zeros((B, N, P), dtype=np.int32)
        self.eta_sum = np.zeros((B, N))
        self.eta_sensed = np.zeros((B, N))  # eta_sum after own sensing, before fusion
        self.n_declared = np.zeros((B, N), dtype=np.int64)
        self.n_unresolved = np.zeros((B, N), dtype=np.int64)  # kept where the field protocol reads it
        self.count_unresolved = cfg.protocol == "field"
        self.crossed = np.zeros((B, N), dtype=np.int64)
        self.decl_start = np.zeros((B, N, P), dtype=bool)  # declared at the start of the step
        self.touched: list[np.ndarray] = []
        self.contact_prev = np.zeros((B, N, N), dtype=bool)

    def reset(self, b: int) -> None:
        """Episode ``b`` starts: every belief at 0, nothing heard."""
        self.logodds[b] = 0.0
        self.decl_start[b] = False
        if self.cfg.fusion == "evidence":
            self.cnt[b] = 0
            self.tot[b] = 0
        self.eta_sum[b] = self.cfg.cells
        self.n_declared[b] = 0
        self.n_unresolved[b] = self.cfg.cells
        self.contact_prev[b] = False

    def sense(
        self,
        e: np.ndarray,
        ix: np.ndarray | slice,
        veh: np.ndarray,
        rows: VehicleRows,
        cells: np.ndarray,
        z: np.ndarray,
        valid: np.ndarray,
        new: np.ndarray,
        contact: np.ndarray,
    ) -> None:
        """Steps 3-4 for episodes ``e`` (rows ``ix``): each vehicle's own observations ``z`` at
        ``cells`` (vehicles ``veh``), then fusion with the vehicles in ``contact`` at the new
        positions ``new``; the declared-at-start marks follow."""
        n, s = self.N, cells.shape[-1]
        self.crossed[ix] = 0
        if self.cfg.fusion == "evidence":
            inc = self.own_evidence(veh, rows, cells, z, valid)
            self.eta_sensed[ix] = self.eta_sum[ix]
            self.fuse_evidence(e, cells.reshape(e.size, n, s), inc.reshape(e.size, n, s), contact)
        else:
            flat = rows.belief + cells
            old = self.logodds.reshape(-1)[flat]
            inc = np.where(z, self.qh, self.qm) * valid
            self.apply(veh, cells, old + inc, old=old, flat=flat)
            self.eta_sensed[ix] = self.eta_sum[ix]
            self.fuse_consensus(e, new)
        self.contact_prev[ix] = contact
        if self.touched:
            flat = np.concatenate(self.touched)
            self.decl_start.reshape(-1)[flat] = self.logodds.reshape(-1)[flat] <= -self.thr
            self.touched.clear()

    def vehicle_rows(self, veh: np.ndarray) -> VehicleRows:
        n, p = self.N, self.P
        return VehicleRows(((veh * n + veh % n) * p)[:, None], (veh * p)[:, None], (veh // n * p)[:, None])

    def apply(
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
        tf = self.logodds.reshape(-1)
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
            self.touched.append(f)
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

    def decode(self, packed: np.ndarray) -> np.ndarray:
        return from_counts(packed & 0xFFFF, packed >> 16, self.cfg.sensor)

    def absorb(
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
        self.apply(holder, cells, self.decode(after), flat=flat)

    def own_evidence(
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
        self.apply(veh, cells, self.decode(after), old=self.logodds.reshape(-1)[tot_idx], flat=tot_idx)
        return inc

    def fuse_evidence(self, e: np.ndarray, cells: np.ndarray, inc: np.ndarray, contact: np.ndarray) -> None:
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
                self.absorb(e[es] * n + i[sel], e[es] * n + js, cells[es, js], delta=inc[es, js])
        for ee, i, j in zip(*np.nonzero(contact & ~self.contact_prev[e]), strict=True):
            b = e[ee]
            changed = np.flatnonzero(self.cnt[b, j, j] != self.cnt[b, i, j])
            if changed.size:
                self.absorb(np.array([b * n + i]), np.array([b * n + j]), changed[None, :])

    def fuse_consensus(self, e: np.ndarray, new: np.ndarray) -> None:
        nbr = neighbours(new, self.cfg.obs.r_c)
        ec = np.flatnonzero((nbr.sum(-1) > 1).any(-1))
        if ec.size == 0:
            return
        b = e[ec]
        old = self.logodds[b]
        fused = consensus_fuse(old, consensus_weights(nbr[ec]))
        self.logodds[b] = fused
        self.recount(b, old, fused)

    def recount(self, b: np.ndarray, old: np.ndarray, new: np.ndarray) -> None:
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
        self.eta_sum[b] = sums.reshape(b.size, self.N, -1).sum(-1)
