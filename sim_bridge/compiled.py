"""The compiled path of :class:`sim_bridge.batch.BatchCore`: its step (``sim_bridge.kernel``) and
policy inputs bound to one core's arrays.

The observation kernel builds ``runtime.observe.observe``'s layout for every vehicle of the
chosen episodes in one call, value for value (the c-map's Gaussians from the same table, the
block summary divided as numpy divides it).
"""

from __future__ import annotations

import numpy as np

from runtime.avoid import bearing_table
from runtime.belief import from_counts
from runtime.grid import _BITS, CIRC, DX, DY, _mask_table
from runtime.mission import MissionConfig
from runtime.multiscale import PLANES, SIDES, WINDOW, multiscale
from runtime.observe import _gauss_patches, _offsets
from sim_bridge.kernel import ENABLED, LUT, _jit, advance, masks, step


@_jit
def observe(idx, pos, head, T, inside_p, obst_p, thr, geo, eta_blocks, block_cells, out, clip):
    """``runtime.observe.observe`` for every vehicle of episodes ``idx``, rows ``k * N + i``;
    with ``clip``, the c-map's sums are clipped at 1 (the observation space's bound)."""
    (pad, wp, w_off, o_off, r_c2, r_d2, half_c, half_d, gauss, blocks, width, height) = geo
    n = pos.shape[1]
    sw, sc, so, sd = w_off.size, (2 * half_c + 1) ** 2, o_off.size, (2 * half_d + 1) ** 2
    side_c, side_d = 2 * half_c + 1, 2 * half_d + 1
    g2 = blocks * blocks
    obst_f = obst_p.reshape(obst_p.shape[0], -1)
    for kk in range(idx.size):
        b = idx[kk]
        for i in range(n):
            row = out[kk * n + i]
            row[:] = 0.0
            centre = (pos[b, i, 1] + pad) * wp + pos[b, i, 0] + pad
            for q in range(sw):
                c = centre + w_off[q]
                if inside_p[c]:
                    row[q] = min(max(T[b, i, c] / thr, np.float32(-1.0)), np.float32(1.0))
                else:
                    row[q] = 1.0
            for j in range(n):
                dx, dy = pos[b, j, 0] - pos[b, i, 0], pos[b, j, 1] - pos[b, i, 1]
                d2 = dx * dx + dy * dy
                if j != i and d2 < r_c2:
                    patch = gauss[dy + half_c, dx + half_c]
                    for yy in range(side_c):
                        for xx in range(side_c):
                            row[sw + yy * side_c + xx] += patch[yy, xx]
                if j != i and d2 < r_d2:  # whole cells: |dx|, |dy| <= r_d - 1, inside the window
                    row[sw + sc + so + (dy + half_d) * side_d + dx + half_d] = 1.0
            if clip:
                for q in range(sw, sw + sc):
                    row[q] = min(row[q], np.float32(1.0))
            for q in range(so):
                row[sw + sc + q] = np.float32(obst_f[b, centre + o_off[q]])
            base = sw + sc + so + sd
            row[base + head[b, i]] = 1.0
            if blocks:
                base += 8
                for q in range(g2):
                    row[base + q] = np.float32(eta_blocks[b, i, q] / block_cells[q])
                bx = pos[b, i, 0] * blocks // width
                by = pos[b, i, 1] * blocks // height
                row[base + g2 + by * blocks + bx] = 1.0


class CompiledCore:
    """The compiled step and observation of one :class:`sim_bridge.batch.BatchCore`, bound to
    its arrays (which the core updates in place and never rebinds)."""

    def __init__(self, core) -> None:
        cfg, sp = core.cfg, core.cfg.obs
        self.core, self.paper = core, cfg.protocol == "paper"
        self.inside = inside = core.inside_p.ravel()
        # beliefs and uncertainties of every count pair below LUT, computed by numpy
        pos, neg = np.meshgrid(np.arange(LUT), np.arange(LUT), indexing="ij")
        belief = from_counts(pos, neg, cfg.sensor)
        self.lut = np.stack([belief, np.exp(np.abs(belief) * core.neg_beta)], axis=-1)
        flags = np.array(
            [cfg.rewards.true_targets_only, core.count_unresolved, sp.global_summary], dtype=np.bool_
        )
        self.st = (core.cnt, core.tot, core.T, self.lut, core.decl_start, core.target_flat,
                   core.crossed, core.n_declared, core.n_unresolved, core.eta_sum, core.eta_blocks,
                   core.block_p, core.thr, flags, np.array([core.qh, core.qm, core.neg_beta]))  # fmt: skip
        r_b = max(sp.r_d, 2)  # the joint rule also looks at vehicles two cells apart
        rule = {"paper": 1, "joint": 2}[cfg.collision_rule] if cfg.avoidance else 0
        self.geo = (core.pad, core.Wp, cfg.width, cfg.height, sp.r_d**2, sp.r_c**2, r_b, rule,
                    core.disc, inside, np.float32(cfg.sensor.d), np.float32(cfg.sensor.f))  # fmt: skip
        self.motion = (core.pos, core.head, core.mask, core.t, core.obst, core.contact_prev, CIRC,
                       bearing_table(r_b), np.stack([DX, DY], axis=-1), core.free_pat, core.inside_pat,
                       _BITS)  # fmt: skip
        self.hit = np.zeros((core.B, core.N), dtype=bool)
        self.draws = np.zeros((core.B, core.N * core.disc.size), dtype=np.float32)
        self.centre = np.zeros((core.B, core.N), dtype=np.int64)
        rw = cfg.rewards
        rewards = (rw.beta_1, rw.beta_2, rw.beta_3, rw.beta_4, rw.beta_omega, rw.collision_penalty,
                   rw.gamma_1, rw.gamma_2, rw.k_1, rw.k_2, rw.time_reward_on_failure, rw.guide_own)  # fmt: skip
        self.mask_args = (core.free_pat, core.inside_pat, _mask_table(cfg.turn_limit), _BITS)
        self.fin_geo = (core.o_off, core.o_dist, core.obst_only, sp.r_o, float(cfg.cells), cfg.k_max,
                        tuple(float(x) for x in rewards), core.target_idx, inside,
                        *self.mask_args)  # fmt: skip
        blocks = sp.blocks if sp.global_summary else 0
        self.obs_geo = (core.pad, core.Wp, _offsets(sp.r_s, core.Wp), _offsets(sp.r_o, core.Wp), sp.r_c**2,
                        sp.r_d**2, sp.r_c - 1, sp.r_d - 1, _gauss_patches(sp.r_c, float(sp.sigma_c)), blocks,
                        cfg.width, cfg.height)  # fmt: skip
        self.obs_size = sp.size - sp.parts.get("multiscale", 0)
        n, s, p = core.N, core.disc.size, core.P
        i64 = np.int64
        self.work = (np.empty(s, dtype=i64), np.empty((n, s), dtype=np.int32), np.empty((n, s), dtype=i64),
                     np.empty(max(s, p)), np.empty(p, dtype=i64), np.empty(p, dtype=np.int32),
                     np.empty(n * n * (s + p), dtype=i64), np.empty(n, dtype=i64), np.empty(n, dtype=i64),
                     np.empty((n, n), dtype=np.bool_), np.empty(1, dtype=i64))  # fmt: skip
        self.fin = (
            core.eta_prev,
            core.traj,
            core.eta_hist,
            core.found_step,
            core.exact,
            core.collided,
            core.done,
        )

    def step(self, e: np.ndarray, ix, actions: np.ndarray, out) -> None:
        core = self.core
        size = core.N * core.disc.size
        if e.size == 1:
            u = core.rngs[e[0]].random(size, dtype=np.float32)
        else:  # each episode's draws from its own Generator, straight into one buffer
            u, rngs = self.draws[: e.size], core.rngs
            for k, b in enumerate(e.tolist()):
                rngs[b].random(size, dtype=np.float32, out=u[k])
        acts = np.asarray(actions, dtype=np.int64).reshape(core.B, core.N)
        u = u.reshape(e.size, core.N, -1)
        out_arrays = (out.taken, out.overridden, self.hit, self.centre, core.eta_sensed)
        if self.paper:
            fin = (*self.fin, out.reward, out.ended)
            advance(e, acts, u, self.geo, self.st, self.motion, out_arrays, self.work, self.fin_geo, fin)
        else:
            step(e, acts, u, self.geo, self.st, self.motion, out_arrays, self.work)
            core._finish(e, ix, core.pos[ix], self.centre[ix], self.hit[ix], out)

    def observe(self, index: np.ndarray, clip: bool = False) -> np.ndarray:
        """(K, N, obs_size) float32 inputs of episodes ``index`` without the multi-scale part
        (``BatchCore.observe`` appends it); ``clip``: at most 1."""
        core = self.core
        out = np.empty((index.size * core.N, self.obs_size), dtype=np.float32)
        observe(index, core.pos, core.head, core.T, self.inside, core.obst_p, core.thr, self.obs_geo,
                core.eta_blocks, core.block_cells, out, clip)  # fmt: skip
        return out.reshape(index.size, core.N, -1)

    def masks(self, e: np.ndarray) -> None:
        core = self.core
        masks(e, core.pos, core.head, core.mask, *self.mask_args)


@_jit
def _pyramid(t, eta, pad, h, w, pos, sides, window, thr, out):
    s_eta = np.zeros((h + 1, w + 1))
    s_sus = np.zeros((h + 1, w + 1), dtype=np.int64)
    col = np.zeros(w)
    cnt = np.zeros(w, dtype=np.int64)
    half, n_w = window // 2, window * window
    for v in range(t.shape[0]):
        col[:] = 0.0
        cnt[:] = 0
        for y in range(h):  # column sums down, then along each row: numpy's cumsum order
            run, k = 0.0, 0
            for x in range(w):
                col[x] += np.float64(eta[v, y + pad, x + pad])
                cnt[x] += 1 if -thr < t[v, y + pad, x + pad] < 0 else 0
                run += col[x]
                k += cnt[x]
                s_eta[y + 1, x + 1] = run
                s_sus[y + 1, x + 1] = k
        for lv in range(sides.size):
            s = sides[lv]
            area = np.float64(s * s)
            base = lv * 3 * n_w
            for i in range(window):
                y0 = pos[v, 1] + (i - half) * s - s // 2
                ya, yb = min(max(y0, 0), h), min(max(y0 + s, 0), h)
                for j in range(window):
                    x0 = pos[v, 0] + (j - half) * s - s // 2
                    xa, xb = min(max(x0, 0), w), min(max(x0 + s, 0), w)
                    e = s_eta[yb, xb] - s_eta[ya, xb] - s_eta[yb, xa] + s_eta[ya, xa]
                    n = s_sus[yb, xb] - s_sus[ya, xb] - s_sus[yb, xa] + s_sus[ya, xa]
                    c = i * window + j
                    out[v, base + c] = e / area
                    out[v, base + n_w + c] = ((yb - ya) * (xb - xa)) / area
                    out[v, base + 2 * n_w + c] = 1.0 - 0.5 ** np.float64(n)


def pyramid_compiled(
    t_p: np.ndarray, pad: int, shape: tuple[int, int], pos: np.ndarray, sensor
) -> np.ndarray:
    """``runtime.multiscale.pyramid`` of the padded beliefs ``t_p`` (V, Hp, Wp), compiled: the
    same sums in the same order, so the same values, one vehicle's integral images at a time."""
    eta = np.exp(-sensor.beta_eta * np.abs(t_p))  # numpy's exp, as the runtime's
    out = np.empty((t_p.shape[0], len(SIDES) * PLANES * WINDOW**2), dtype=np.float32)
    _pyramid(
        t_p, eta, pad, shape[1], shape[0], pos, np.array(SIDES), WINDOW, np.float32(sensor.threshold), out
    )
    return out


def multiscale_rows(core, idx: np.ndarray | slice, pos: np.ndarray, rel: np.ndarray) -> np.ndarray:
    """(K * N, multiscale.SIZE) the multi-scale part of the observations of a BatchCore's
    episodes ``idx`` (indices, or a slice) on the compiled path (the numpy path has ``runtime.observe.observe`` build
    it); ``pos`` (K * N, 2) and ``rel`` (K * N, N, 2) as ``BatchCore.observe`` has them, and
    the neighbours ``observe`` would list: the others strictly within R_c."""
    cfg, n, p = core.cfg, core.N, core.pad
    near = core.others_rows[: len(pos)] & ((rel * rel).sum(-1) < cfg.obs.r_c**2)
    t_p = core.T[idx].reshape(len(pos), core.Hp, core.Wp)
    levels = pyramid_compiled(t_p, p, (cfg.width, cfg.height), pos, cfg.sensor)
    progress = np.repeat(core.t[idx], n) / cfg.k_max
    return multiscale(None, pos, rel, near, progress, cfg.obs.r_c, cfg.sensor, levels)


def supports(cfg: MissionConfig) -> bool:
    """The compiled path serves this mission: evidence fusion, no station map."""
    station = cfg.protocol == "field" and cfg.field_rule == "station"
    return ENABLED and cfg.fusion == "evidence" and not station
