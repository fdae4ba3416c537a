"""The batched core: B episodes x N vehicles stepped at once, for training and evaluation.

One step, for every running episode (the order the runtime follows too):

1. the requested headings are checked against the action mask (a forbidden one becomes the
   nearest allowed heading) and, with ``avoidance`` on, the collision rule overrides the
   policy where other vehicles are within ``R_d``;
2. all vehicles move at once; collisions are detected (obstacle, same cell, swap);
3. every vehicle senses the cells within ``R_s`` and adds the observations to its own map;
4. fusion, over the neighbourhoods of the new positions, all vehicles at once on the maps as
   they stood after sensing (no vehicle uses a map already fused in the same step);
5. rewards, termination and outcomes; the next masks.

Speed comes from touching only the cells that changed: a vehicle's own disc, the discs of
neighbours it has been hearing continuously (evidence: their newest counts), and a full-map
difference only when a vehicle hears another for the first time after a gap. Uncertainty,
declared and unresolved counts are kept incrementally from those changes. Consensus fusion
mixes whole maps, so it is full-map work whenever vehicles are in range.

Under evidence fusion without the station map the step and the policy inputs run compiled
(:mod:`sim_bridge.compiled`, numba): the same arithmetic in the same order, so both paths give
the same trajectories, counts and beliefs; the numpy code below is the reference, serves the
other configurations, and is what ``compiled=False`` or ``USV_SWARM_JIT=0`` selects.

Each episode owns a Generator (from its seed) for its ground truth and sensor noise, so an
episode is the same whatever batch it runs in; ``policy_rngs`` are separate streams for
stochastic policies.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from runtime.avoid import collision_rule, rule_applies
from runtime.grid import mask_from_patterns, move, move_patterns, nearest_allowed, wide_mask
from runtime.mission import MissionConfig
from runtime.observe import centre_index, disc_offsets, observe, pad_map, window_offsets
from runtime.policies.base import Situation
from runtime.stationmap import Station
from sim_bridge.beliefs import Beliefs
from sim_bridge.compiled import CompiledCore, multiscale_rows, supports
from sim_bridge.rewards import guide_reward, obstacle_reward, target_reward, terminal_reward
from sim_bridge.world_model import collisions, sample_world, sense


@dataclass
class StepOut:
    """What one batched step returns (arrays over all B episodes; zeros where not running)."""

    reward: np.ndarray
    """(B, N) reward of each vehicle."""
    ended: np.ndarray
    """(B,) the episode ended at this step."""
    stepped: np.ndarray
    """(B,) the episode was running and took this step."""
    taken: np.ndarray
    """(B, N) headings actually taken."""
    overridden: np.ndarray
    """(B, N) the collision rule chose the heading, not the policy."""
    observations: np.ndarray | None = None
    """(B, N, obs_size) float32 every vehicle's input after the step, at most 1 (``observe``)."""


def _as_seedseq(seed: int | np.random.SeedSequence) -> np.random.SeedSequence:
    return seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(int(seed))


class BatchCore:
    """State and step of B independent episodes of one mission configuration."""

    def __init__(self, cfg: MissionConfig, batch: int, compiled: bool | None = None) -> None:
        """``compiled``: take the compiled path (:mod:`sim_bridge.compiled`; by default wherever
        it serves), or the numpy path (False)."""
        self.cfg, self.B, self.N = cfg, batch, cfg.n_vehicles
        sp, sensor = cfg.obs, cfg.sensor
        if not all(float(r).is_integer() for r in (sp.r_c, sp.r_d)):
            raise ValueError(f"the batched core needs whole radii r_c and r_d, got {sp.r_c} and {sp.r_d}")
        self.pad = p = sp.pad
        self.Hp, self.Wp = cfg.height + 2 * p, cfg.width + 2 * p
        self.P = self.Hp * self.Wp
        self.inside_p = pad_map(cfg.water, p, False)
        self.inside_cells = np.flatnonzero(self.inside_p)
        self.disc = disc_offsets(sp.r_s, self.Wp)
        self.o_off = window_offsets(sp.r_o, self.Wp)
        k = np.arange(-(sp.r_o - 1), sp.r_o)
        self.o_dist = np.sqrt(k[:, None] ** 2 + k[None, :] ** 2).ravel()
        B, N, P = batch, self.N, self.P
        self.pos = np.zeros((B, N, 2), dtype=np.int64)
        self.head = np.zeros((B, N), dtype=np.int64)
        self.obst = np.zeros((B, cfg.height, cfg.width), dtype=bool)
        self.obst_p = np.ones((B, self.Hp, self.Wp), dtype=bool)  # the o-map's input: outside = True
        self.inside_pat = move_patterns(cfg.width, cfg.height)  # the masks' lookups, per cell
        self.free_pat = np.zeros((B, cfg.height, cfg.width), dtype=np.uint8)
        self.obst_only = np.zeros((B, P), dtype=bool)
        self.target_flat = np.zeros((B, P), dtype=bool)
        self.beliefs = bl = Beliefs(cfg, batch, self.target_flat)
        self.eta_prev = np.ones((B, N))
        self.target_idx = np.zeros((B, cfg.n_targets), dtype=np.int64)
        self.target_flat_idx = np.zeros((B, N, cfg.n_targets), dtype=np.int64)  # into T.ravel()
        self.targets = np.zeros((B, cfg.n_targets, 2), dtype=np.int64)
        self.mask = np.ones((B, N, 8), dtype=bool)
        self.episodes_all, self.veh_all = np.arange(B), np.arange(B * N)
        self.rows_all = bl.vehicle_rows(self.veh_all)
        self.others = ~np.eye(N, dtype=bool)
        self.others_rows = np.tile(self.others, (B, 1))  # (B * N, N): every other vehicle exists
        self.station = (
            Station(B, self.inside_p, sensor, cfg.completion, cfg.completion.padded_prior(p))
            if cfg.field_rule == "station"
            else None
        )
        self.field_slack = int(cfg.field_tolerance * cfg.cells)
        self.steps = np.zeros(B, dtype=np.int64)
        """(B,) steps each episode has taken."""
        self.done = np.ones(B, dtype=bool)
        self.collided = np.zeros(B, dtype=bool)
        self.found_step = np.full(B, -1, dtype=np.int64)
        self.exact = np.zeros(B, dtype=bool)
        self.complete_step = np.full(B, -1, dtype=np.int64)
        self.field_success = np.zeros(B, dtype=bool)
        self.traj = np.zeros((B, cfg.k_max + 1, N, 2), dtype=np.int16)
        self.eta_hist = np.ones((B, cfg.k_max + 1), dtype=np.float32)
        self.risk_hist = np.ones((B, cfg.k_max + 1, 2))  # the station's (P false, P missed)
        self.rngs: list[np.random.Generator] = [np.random.default_rng(0)] * B
        self.policy_rngs: list[np.random.Generator] = [np.random.default_rng(0)] * B
        use = supports(cfg) if compiled is None else compiled
        if use and not supports(cfg):
            raise ValueError("the compiled core needs numba and evidence fusion without the station map")
        self.compiled = CompiledCore(self) if use else None

    # ------------------------------------------------------------------ reset
    def reset(
        self, seeds: Sequence[int | np.random.SeedSequence], index: Sequence[int] | None = None
    ) -> None:
        """Start new episodes at ``index`` (all B by default) from ``seeds``."""
        index = range(self.B) if index is None else index
        if len(seeds) != len(index):
            raise ValueError(f"need {len(index)} seeds, got {len(seeds)}")
        for b, seed in zip(index, seeds, strict=True):
            self._reset_one(int(b), _as_seedseq(seed))
        self._update_masks(np.asarray(list(index), dtype=np.int64))

    def _reset_one(self, b: int, seed: np.random.SeedSequence) -> None:
        cfg, p = self.cfg, self.pad
        env_ss, pol_ss = seed.spawn(2)
        self.rngs[b] = np.random.Generator(np.random.PCG64(env_ss))
        self.policy_rngs[b] = np.random.Generator(np.random.PCG64(pol_ss))
        world = sample_world(cfg, self.rngs[b])
        self.pos[b], self.head[b] = world.starts, world.headings
        self.set_obstacles(b, world.obstacles)
        self.targets[b] = world.targets
        self.target_idx[b] = centre_index(world.targets, p, self.Wp)
        self.target_flat[b] = False
        self.target_flat[b, self.target_idx[b]] = True
        self.target_flat_idx[b] = (b * self.N + np.arange(self.N))[:, None] * self.P + self.target_idx[b]
        self.beliefs.reset(b)
        if self.station is not None:
            self.station.reset(b)
        self.eta_prev[b] = 1.0
        self.steps[b] = 0
        self.done[b] = self.collided[b] = self.exact[b] = self.field_success[b] = False
        self.found_step[b] = self.complete_step[b] = -1
        self.traj[b] = 0
        self.risk_hist[b] = (
            1.0 if self.station is None else (self.station.p_false(b), self.station.p_missed(b))
        )
        self.traj[b, 0] = world.starts
        self.eta_hist[b] = 1.0

    def set_obstacles(self, b: int, obstacles: np.ndarray) -> None:
        """Episode ``b``'s obstacle map (H, W) bool, and every view of it the step uses."""
        cfg, p = self.cfg, self.pad
        self.obst[b] = obstacles
        self.obst_only[b] = pad_map(obstacles, p, False).ravel()
        self.obst_p[b] = pad_map(obstacles, p, True)
        self.free_pat[b] = move_patterns(cfg.width, cfg.height, obstacles if cfg.safety_filter else None)

    # -------------------------------------------------------------------- step
    def new_out(self) -> StepOut:
        """Zeroed step outputs of this core's shape."""
        b, n = self.B, self.N
        return StepOut(
            reward=np.zeros((b, n)),
            ended=np.zeros(b, dtype=bool),
            stepped=~self.done,
            taken=np.zeros((b, n), dtype=np.int64),
            overridden=np.zeros((b, n), dtype=bool),
        )

    def step(self, actions: np.ndarray, observe: bool = False, into: StepOut | None = None) -> StepOut:
        """Advance every running episode by one step with requested headings (B, N). With
        ``observe`` the outputs carry every vehicle's input after the step (``observations(clip=
        True)``; on the compiled path made in the step's own call); ``into``: outputs to reuse
        (overwritten, for a caller that reads them before the next step)."""
        out = self.new_out() if into is None else into
        if into is not None:
            for a in (out.reward, out.ended, out.taken, out.overridden):
                a.fill(0)
            np.logical_not(self.done, out=out.stepped)
        out.observations = None
        e = self.episodes_all if out.stepped.all() else np.flatnonzero(out.stepped)
        if e.size and self.compiled is not None:
            self.compiled.step(e, slice(None) if e.size == self.B else e, actions, out, observe)
        elif e.size:
            self._step_numpy(e, actions, out)
        if observe and out.observations is None:
            out.observations = self.observations(clip=True)
        return out

    def _step_numpy(self, e: np.ndarray, actions: np.ndarray, out: StepOut) -> None:
        cfg, n = self.cfg, self.N
        # every episode running (the usual case): slices, not copies of the per-episode maps
        ix = slice(None) if e.size == self.B else e
        pos, head, mask = self.pos[ix].copy(), self.head[ix], self.mask[ix]
        a = nearest_allowed(np.asarray(actions)[ix], mask, head)
        near = np.flatnonzero(rule_applies(pos, cfg.obs.r_d, cfg.collision_rule)) if cfg.avoidance else []
        if len(near):
            x, y = pos[near, :, 0], pos[near, :, 1]
            wide = wide_mask(self.free_pat[e[near][:, None], y, x], self.inside_pat[y, x])
            a[near], out.overridden[e[near]] = collision_rule(
                cfg.collision_rule, pos[near], head[near], mask[near], wide, a[near], cfg.obs.r_d
            )
        out.taken[ix] = a
        new = move(pos, a)
        hit = collisions(pos, new, self.obst[ix])
        self.pos[ix], self.head[ix] = new, a
        self.steps[ix] += 1

        if e.size == self.B:  # every vehicle: the row tables built once
            veh, rows = self.veh_all, self.rows_all
        else:
            veh = (e[:, None] * n + np.arange(n)).ravel()  # (E*N,)
            rows = self.beliefs.vehicle_rows(veh)
        centre = centre_index(new, self.pad, self.Wp)
        cells = (centre[..., None] + self.disc).reshape(veh.size, -1)
        valid = self.inside_p.ravel()[cells]
        truth = self.target_flat.reshape(-1)[rows.episode + cells]
        s = self.disc.size
        draws = [self.rngs[b].random(n * s, dtype=np.float32) for b in e]
        u = (draws[0] if len(draws) == 1 else np.concatenate(draws)).reshape(veh.size, s)
        z = sense(truth, u, cfg.sensor)
        if self.station is not None and cfg.protocol == "field":
            zz, vv, cc = (a.reshape(e.size, n, s) for a in (z, valid, cells))
            for i in range(n):  # one vehicle per call keeps each episode's cells unique
                self.station.add(e, cc[:, i], zz[:, i], vv[:, i])
        d = new[..., :, None, :] - new[..., None, :, :]  # integers: runtime.fusion.neighbours exactly
        contact = ((d * d).sum(-1) < cfg.obs.r_c**2) & self.others
        self.beliefs.sense(e, ix, veh, rows, cells, z, valid, new, contact)
        self._finish(e, ix, new, centre, hit, out)

    def _finish(
        self,
        e: np.ndarray,
        ix: np.ndarray | slice,
        new: np.ndarray,
        centre: np.ndarray,
        hit: np.ndarray,
        out: StepOut,
    ) -> None:
        cfg, n = self.cfg, self.N
        eta_now = self.beliefs.eta_sum[ix] / cfg.cells
        near = self.obst_only[e[:, None, None], centre[..., None] + self.o_off]
        if near.any():
            r_o = obstacle_reward(near, self.o_dist, cfg.obs.r_o, hit, cfg.rewards)
        else:  # no obstacle in any window: obstacle_reward is its collision part, the same floats
            r_o = -(cfg.rewards.collision_penalty * hit)
        reward = (
            target_reward(self.beliefs.crossed[ix], cfg.rewards)
            + guide_reward(
                self.eta_prev[ix],
                self.beliefs.eta_sensed[ix] / cfg.cells if cfg.rewards.guide_own else eta_now,
                cfg.rewards,
            )
            + r_o
        )
        self.eta_prev[ix] = eta_now
        t = self.steps[e]
        self.traj[e, t] = new
        self.eta_hist[e, t] = eta_now.sum(-1) / n  # the mean, without np.mean's overhead

        found = (
            (self.beliefs.logodds.reshape(-1)[self.target_flat_idx[ix]] <= -self.beliefs.thr).any(1).all(-1)
        )
        first = found & (self.found_step[ix] < 0)
        for ee in np.flatnonzero(first):
            self.found_step[e[ee]] = t[ee]
            self.exact[e[ee]] = self._declared_equals_truth(e[ee], self.beliefs.logodds[e[ee]])
        collided = hit.any(-1)
        self.collided[ix] |= collided
        if cfg.protocol == "paper":
            ended = found | collided | (t >= cfg.k_max)
        else:
            if self.station is not None:
                self.risk_hist[e, t] = np.stack([self.station.p_false(e), self.station.p_missed(e)], -1)
                complete = self.station.complete(e)
                decided = [self.station.declared(b) for b in e[complete]]
            else:
                done_map = self.beliefs.n_unresolved[e] <= self.field_slack
                if cfg.field_rule == "count":
                    done_map &= self.beliefs.n_declared[e] == cfg.n_targets
                complete = done_map.any(-1)
                decided = [
                    np.flatnonzero(
                        (self.beliefs.logodds[e[ee], int(np.argmax(done_map[ee]))] <= -self.beliefs.thr)
                        & self.inside_p.ravel()
                    )
                    for ee in np.flatnonzero(complete)
                ]
            for ee, cells_declared in zip(np.flatnonzero(complete), decided, strict=True):
                b = e[ee]
                self.complete_step[b] = t[ee]
                truth = np.sort(self.target_idx[b])
                self.field_success[b] = np.array_equal(np.sort(cells_declared), truth) and not collided[ee]
            ended = complete | collided | (t >= cfg.k_max)
        if ended.any():  # paid once, at the end (zero otherwise)
            reward += terminal_reward(ended, found, t, cfg.k_max, cfg.rewards)[:, None]
        out.reward[ix] = reward
        out.ended[ix] = ended
        self.done[ix] |= ended
        self._update_masks(ix)

    def _declared_equals_truth(self, b: int, maps: np.ndarray) -> bool:
        """The union of the declared cells of ``maps`` (K, P) equals episode b's true targets."""
        union = (maps <= -self.beliefs.thr).any(0) & self.inside_p.ravel()
        return bool(np.array_equal(union, self.target_flat[b]))

    def _update_masks(self, e: np.ndarray | slice) -> None:
        if self.compiled is not None:
            self.compiled.masks(self.episodes_all[e])
            return
        # the per-cell patterns of the episode's fixed obstacle map: runtime.grid.allowed_mask
        rows = (self.episodes_all if isinstance(e, slice) else e)[:, None]
        pos = self.pos[e]
        x, y = pos[..., 0], pos[..., 1]
        free, inside = self.free_pat[rows, y, x], self.inside_pat[y, x]
        self.mask[e] = mask_from_patterns(self.head[e], free, inside, self.cfg.turn_limit)

    # --------------------------------------------------------------- outputs
    def observations(self, index: np.ndarray | None = None, clip: bool = False) -> np.ndarray:
        """(B, N, obs_size) float32 policy inputs of every vehicle (see runtime.observe); with
        ``index`` (K,), those of episodes ``index`` only: (K, N, obs_size). ``clip``: at most 1
        (the observation space's bound; only the c-map's sums can pass it)."""
        cfg, n = self.cfg, self.N
        idx = self.episodes_all if index is None else np.asarray(index, dtype=np.int64)
        ix = slice(None) if index is None else idx  # every episode: views of the maps, no copies
        b = idx.size
        pos = self.pos[ix]
        if self.compiled is not None:
            obs = self.compiled.observations(idx, clip).reshape(b * n, -1)
            if cfg.obs.multiscale:  # the kernel builds the windows; the view comes from its twin
                rel = pos[:, None, :, :] - pos[:, :, None, :]  # [b, i, j] = a_j - a_i
                obs = np.concatenate(
                    [obs, multiscale_rows(self, ix, pos.reshape(b * n, 2), rel.reshape(b * n, n, 2))], 1
                )
        else:
            rel = pos[:, None, :, :] - pos[:, :, None, :]
            obs = observe(
                self.beliefs.logodds[ix].reshape(b * n, self.Hp, self.Wp),
                self.inside_p,
                self.obst_p[ix],
                pos.reshape(b * n, 2),
                self.head[ix].reshape(b * n),
                rel.reshape(b * n, n, 2),
                self.others_rows[: b * n],
                cfg.obs,
                cfg.sensor,
                shape=(cfg.width, cfg.height),
                progress=np.repeat(self.steps[ix], n) / cfg.k_max,
            )
            if clip:
                obs = np.minimum(obs, np.float32(1.0))
        return obs.reshape(b, n, -1)

    def situation(self) -> Situation:
        """What the policies see, for all B x N vehicles (rows ``b * N + i``)."""
        b, n, cfg = self.B, self.N, self.cfg
        return Situation(
            pos=self.pos.reshape(b * n, 2),
            heading=self.head.reshape(b * n),
            mask=self.mask.reshape(b * n, 8),
            vehicle=np.tile(np.arange(n), b),
            step=np.repeat(self.steps, n),
            swarm_pos=np.repeat(self.pos, n, axis=0),
            swarm_known=np.ones((b * n, n), dtype=bool),
            belief_p=self.beliefs.logodds.reshape(b * n, self.Hp, self.Wp),
            inside_p=self.inside_p,
            shape=(cfg.width, cfg.height),
            spec=cfg.obs,
            sensor=cfg.sensor,
            rngs=[rng for rng in self.policy_rngs for _ in range(n)],
            observation=lambda: self.observations().reshape(b * n, -1),
            completion=cfg.completion,
        )

    def belief(self, b: int) -> np.ndarray:
        """(N, H, W) the unpadded beliefs of episode ``b``."""
        p = self.pad
        return self.beliefs.logodds[b].reshape(self.N, self.Hp, self.Wp)[
            :, p : p + self.cfg.height, p : p + self.cfg.width
        ]

    def uncertainty_mean(self) -> np.ndarray:
        """(B, N) each vehicle's global uncertainty (mean eta over the area)."""
        return self.beliefs.eta_sum / self.cfg.cells

    def outcomes(self) -> dict[str, np.ndarray]:
        """Per-episode results so far (docs/model.md, "Protocols"): arrays over the B episodes."""
        k = self.cfg.k_max
        found = self.found_step >= 0
        complete = self.complete_step >= 0
        field = self.station is not None and self.cfg.protocol == "field"
        return {
            "steps": self.steps.copy(),
            "found": found,
            "collided": self.collided.copy(),
            "search_time": np.where(found, self.found_step, k),
            "success": found & ~self.collided,
            "exact": found & self.exact & ~self.collided,
            "complete": complete,
            "field_time": np.where(complete, self.complete_step, k),
            "field_success": self.field_success & complete,
            **({"p_false": self.station.p_false(), "p_missed": self.station.p_missed()} if field else {}),
        }
