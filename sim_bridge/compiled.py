"""The compiled path of :class:`sim_bridge.batch.BatchCore`: its step (``sim_bridge.kernel``) and
policy inputs bound to one core's arrays.

The observation kernel builds ``runtime.observe.observe``'s layout for every vehicle of the
chosen episodes in one call, value for value (the c-map's Gaussians from the same table).
"""

from __future__ import annotations

import numpy as np

from runtime.avoid import bearing_table
from runtime.belief import from_counts
from runtime.grid import _BITS, CIRC, DX, DY, _mask_table
from runtime.mission import MissionConfig
from runtime.multiscale import PLANES, SIDES, WINDOW, multiscale
from runtime.observe import _gauss_patches, _offsets
from sim_bridge import kernel
from sim_bridge.kernel import ENABLED, LUT, _jit, advance, masks, step
from sim_bridge.kernel_data import (
    BeliefArrays,
    Finish,
    FinishGeometry,
    Geometry,
    Motion,
    ObsGeometry,
    Outputs,
    RewardWeights,
    Work,
)


@_jit
def observation_rows(idx, pos, head, T, inside_p, obst_p, thr, geo, out, clip):
    """``runtime.observe.observe`` for every vehicle of episodes ``idx``, rows ``k * N + i``;
    with ``clip``, the c-map's sums are clipped at 1 (the observation space's bound)."""
    pad, wp, w_off, o_off, gauss = geo.pad, geo.wp, geo.w_off, geo.o_off, geo.gauss
    r_c2, r_d2, half_c, half_d = geo.r_c2, geo.r_d2, geo.half_c, geo.half_d
    n = pos.shape[1]
    sw, sc, so, sd = w_off.size, (2 * half_c + 1) ** 2, o_off.size, (2 * half_d + 1) ** 2
    side_c, side_d = 2 * half_c + 1, 2 * half_d + 1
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
            row[sw + sc + so + sd + head[b, i]] = 1.0


@_jit
def advance_observed(
    e,
    actions,
    u,
    geo,
    st,
    motion,
    out,
    work,
    fin_geo,
    fin,
    idx,
    inside_p,
    obst_p,
    obs_geo,
    obs,
    clip,
):
    """``advance``, then every vehicle's input (``observation_rows``): a step and its
    observations in one call from Python."""
    advance(e, actions, u, geo, st, motion, out, work, fin_geo, fin)
    observation_rows(
        idx,
        motion.pos,
        motion.head,
        st.logodds,
        inside_p,
        obst_p,
        st.thr,
        obs_geo,
        obs,
        clip,
    )


class Bound:
    """A compiled kernel called through the specialization its first call picks. numba types
    every argument of every call to choose a specialization, which for these kernels' structures
    is most of a call's cost: a do-nothing kernel with ``advance_observed``'s arguments takes 19 us
    a call through the dispatcher and 3.7 us through the entry point, which only unboxes them
    (the AMD VM). The entry point trusts the types it was compiled for, so the arguments that
    change from call to call (the arrays that are not structures) are checked for the same
    dtype, rank and C order, and any that differ take the dispatcher instead."""

    def __init__(self, dispatcher) -> None:
        self.dispatcher, self.entry, self.arrays = dispatcher, None, ()

    def __call__(self, *args):
        if self.entry is not None:
            for k, dt, nd in self.arrays:
                a = args[k]
                if a.dtype != dt or a.ndim != nd or not a.flags.c_contiguous:
                    break
            else:
                return self.entry(*args)
        result = self.dispatcher(*args)  # compiles or loads it, typing the arguments
        if self.entry is None and kernel.numba is not None:
            sig = tuple(kernel.numba.typeof(a) for a in args)
            self.entry = self.dispatcher.overloads[sig].entry_point
            self.arrays = tuple((k, a.dtype, a.ndim) for k, a in enumerate(args) if isinstance(a, np.ndarray))
        return result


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
        self.lut = np.stack([belief, np.exp(np.abs(belief) * core.beliefs.neg_beta)], axis=-1)
        self.st = BeliefArrays(
            cnt=core.beliefs.cnt,
            tot=core.beliefs.tot,
            logodds=core.beliefs.logodds,
            lut=self.lut,
            decl_start=core.beliefs.decl_start,
            target_flat=core.target_flat,
            crossed=core.beliefs.crossed,
            n_declared=core.beliefs.n_declared,
            n_unresolved=core.beliefs.n_unresolved,
            eta_sum=core.beliefs.eta_sum,
            thr=core.beliefs.thr,
            true_only=bool(cfg.rewards.true_targets_only),
            count_unresolved=bool(core.beliefs.count_unresolved),
            q_hit=core.beliefs.qh,
            q_miss=core.beliefs.qm,
            neg_beta=core.beliefs.neg_beta,
        )
        r_b = max(sp.r_d, 2)  # the joint rule also looks at vehicles two cells apart
        rule = {"paper": 1, "joint": 2}[cfg.collision_rule] if cfg.avoidance else 0
        self.geo = Geometry(
            pad=core.pad,
            wp=core.Wp,
            width=cfg.width,
            height=cfg.height,
            r_d2=float(sp.r_d**2),
            r_c2=float(sp.r_c**2),
            r_b=r_b,
            rule=rule,
            disc=core.disc,
            inside_p=inside,
            d32=np.float32(cfg.sensor.d),
            f32=np.float32(cfg.sensor.f),
        )
        self.motion = Motion(
            pos=core.pos,
            head=core.head,
            mask=core.mask,
            steps=core.steps,
            obst=core.obst,
            contact_prev=core.beliefs.contact_prev,
            circ=CIRC,
            bearing=bearing_table(r_b),
            dxy=np.stack([DX, DY], axis=-1),
            free_pat=core.free_pat,
            inside_pat=core.inside_pat,
            bits=_BITS,
        )
        self.hit = np.zeros((core.B, core.N), dtype=bool)
        self.draws = np.zeros((core.B, core.N * core.disc.size), dtype=np.float32)
        self.centre = np.zeros((core.B, core.N), dtype=np.int64)
        rw = cfg.rewards
        rewards = RewardWeights(
            beta_1=rw.beta_1,
            beta_2=rw.beta_2,
            beta_3=rw.beta_3,
            beta_4=rw.beta_4,
            beta_omega=rw.beta_omega,
            penalty=rw.collision_penalty,
            gamma_1=rw.gamma_1,
            gamma_2=rw.gamma_2,
            k_1=rw.k_1,
            k_2=rw.k_2,
            on_failure=rw.time_reward_on_failure,
            own=rw.guide_own,
        )
        rewards = rewards._make(float(x) for x in rewards)  # one float type for every weight
        self.mask_args = (core.free_pat, core.inside_pat, _mask_table(cfg.turn_limit), _BITS)
        self.fin_geo = FinishGeometry(
            o_off=core.o_off,
            o_dist=core.o_dist,
            obst_only=core.obst_only,
            r_o=sp.r_o,
            cells_n=float(cfg.cells),
            k_max=cfg.k_max,
            rewards=rewards,
            target_idx=core.target_idx,
            inside_p=inside,
            free_pat=core.free_pat,
            inside_pat=core.inside_pat,
            mask_table=self.mask_args[2],
            bits=_BITS,
        )
        self.obs_geo = ObsGeometry(
            pad=core.pad,
            wp=core.Wp,
            w_off=_offsets(sp.r_s, core.Wp),
            o_off=_offsets(sp.r_o, core.Wp),
            r_c2=float(sp.r_c**2),
            r_d2=float(sp.r_d**2),
            half_c=int(sp.r_c) - 1,
            half_d=int(sp.r_d) - 1,
            gauss=_gauss_patches(sp.r_c, float(sp.sigma_c)),
        )
        self.obs_size = sp.size - sp.parts.get("multiscale", 0)
        self._out: tuple | None = None  # the last outputs' kernel views (``_outputs``)
        self.calls = {f.__name__: Bound(f) for f in (advance, advance_observed, step, observation_rows)}
        self.state = (self.geo, self.st, self.motion)  # the kernels' first structures, in order
        self.obs_inputs = (core.episodes_all, inside, core.obst_p, self.obs_geo)
        self.fused = not sp.multiscale  # the multi-scale view is numpy's: not in the step's call
        n, s, p = core.N, core.disc.size, core.P
        i64 = np.int64
        self.work = Work(
            cells=np.empty(s, dtype=i64),
            inc=np.empty((n, s), dtype=np.int32),
            all_cells=np.empty((n, s), dtype=i64),
            deta=np.empty(max(s, p)),
            changed=np.empty(p, dtype=i64),
            delta=np.empty(p, dtype=np.int32),
            touched=np.empty(n * n * (s + p), dtype=i64),
            c_new=np.empty(n, dtype=i64),
            c_old=np.empty(n, dtype=i64),
            contact=np.empty((n, n), dtype=np.bool_),
            sink=np.empty(1, dtype=i64),
        )

    def step(self, e: np.ndarray, ix, actions: np.ndarray, out, observe: bool = False) -> None:
        """One step of episodes ``e`` (rows ``ix``) into ``out``; with ``observe`` under the paper
        protocol and without the multi-scale view, every vehicle's input after it, in the same
        call (``out.observations``)."""
        core, n = self.core, self.core.N
        if e.size == 1:
            u = core.rngs[e[0]].random(self.draws.shape[1], dtype=np.float32).reshape(1, n, -1)
        else:  # each episode's draws from its own Generator, straight into one buffer
            u, rngs = self.draws[: e.size], core.rngs
            for k, b in enumerate(e.tolist()):
                rngs[b].random(u.shape[1], dtype=np.float32, out=u[k])
            u = u.reshape(e.size, n, -1)
        acts = np.ascontiguousarray(actions, dtype=np.int64).reshape(core.B, n)
        outputs, fin = self._outputs(out)
        if not self.paper:
            self.calls["step"](e, acts, u, *self.state, outputs, self.work)
            core._finish(e, ix, core.pos[ix], self.centre[ix], self.hit[ix], out)
        elif observe and self.fused:
            obs = np.empty((core.B, n, self.obs_size), dtype=np.float32)
            self.calls["advance_observed"](
                e,
                acts,
                u,
                *self.state,
                outputs,
                self.work,
                self.fin_geo,
                fin,
                *self.obs_inputs,
                obs.reshape(core.B * n, -1),
                True,
            )
            out.observations = obs
        else:
            self.calls["advance"](e, acts, u, *self.state, outputs, self.work, self.fin_geo, fin)

    def _outputs(self, out) -> tuple[Outputs, Finish]:
        """The kernels' views of ``out``, made once for outputs that a caller reuses."""
        if self._out is not None and self._out[0] is out:
            return self._out[1], self._out[2]
        core = self.core
        out_arrays = Outputs(
            taken=out.taken,
            overridden=out.overridden,
            hit=self.hit,
            centre=self.centre,
            eta_sensed=core.beliefs.eta_sensed,
        )
        fin = Finish(
            eta_prev=core.eta_prev,
            traj=core.traj,
            eta_hist=core.eta_hist,
            found_step=core.found_step,
            exact=core.exact,
            collided=core.collided,
            done=core.done,
            reward=out.reward,
            ended=out.ended,
        )
        self._out = (out, out_arrays, fin)
        return out_arrays, fin

    def observations(self, index: np.ndarray, clip: bool = False) -> np.ndarray:
        """(K, N, obs_size) float32 inputs of episodes ``index`` without the multi-scale part
        (``BatchCore.observations`` appends it); ``clip``: at most 1."""
        core = self.core
        out = np.empty((index.size * core.N, self.obs_size), dtype=np.float32)
        self.calls["observation_rows"](
            np.ascontiguousarray(index, dtype=np.int64),
            core.pos,
            core.head,
            core.beliefs.logodds,
            self.inside,
            core.obst_p,
            core.beliefs.thr,
            self.obs_geo,
            out,
            clip,
        )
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
    it); ``pos`` (K * N, 2) and ``rel`` (K * N, N, 2) as ``BatchCore.observations`` has them, and
    the neighbours ``observe`` would list: the others strictly within R_c."""
    cfg, n, p = core.cfg, core.N, core.pad
    near = core.others_rows[: len(pos)] & ((rel * rel).sum(-1) < cfg.obs.r_c**2)
    t_p = core.beliefs.logodds[idx].reshape(len(pos), core.Hp, core.Wp)
    levels = pyramid_compiled(t_p, p, (cfg.width, cfg.height), pos, cfg.sensor)
    progress = np.repeat(core.steps[idx], n) / cfg.k_max
    return multiscale(None, pos, rel, near, progress, cfg.obs.r_c, cfg.sensor, levels)


def supports(cfg: MissionConfig) -> bool:
    """The compiled path serves this mission: evidence fusion, no station map."""
    station = cfg.protocol == "field" and cfg.field_rule == "station"
    return ENABLED and cfg.fusion == "evidence" and not station
