import dataclasses

import numpy as np
import pytest

from runtime.belief import uncertainty
from runtime.completion import risks
from runtime.grid import allowed_mask
from runtime.mission import episode_seed, scenario
from runtime.policies import make_policy
from sim_bridge.batch import BatchCore
from sim_bridge.rollout import run_batch, run_episodes


def random_steps(core, steps, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        a = np.argmax(rng.random(core.mask.shape) * core.mask, -1)
        core.step(a)


def decode(core, packed):
    return (packed & 0xFFFF) * core.beliefs.qh + (packed >> 16) * core.beliefs.qm


@pytest.mark.parametrize("fusion", ["evidence", "consensus"])
def test_incremental_statistics_equal_full_recomputation(fusion):
    cfg = scenario("small", fusion=fusion, n_vehicles=4, k_max=1000, protocol="field")
    core = BatchCore(cfg, 6)
    core.reset([episode_seed(cfg.name, e) for e in range(6)])
    random_steps(core, 60)
    inside = core.inside_p.ravel()
    t = core.beliefs.logodds[..., inside]
    thr = cfg.sensor.threshold
    assert np.array_equal(core.beliefs.n_declared, (t <= -np.float32(thr)).sum(-1))
    assert np.array_equal(core.beliefs.n_unresolved, (np.abs(t) < np.float32(thr)).sum(-1))
    assert np.allclose(core.beliefs.eta_sum, uncertainty(t, cfg.sensor).sum(-1), rtol=1e-5)
    assert not core.beliefs.logodds[..., ~inside].any(), "cells outside the area must never change"
    if fusion == "evidence":
        assert np.array_equal(core.beliefs.tot, core.beliefs.cnt.sum(2))
        assert np.allclose(core.beliefs.logodds, decode(core, core.beliefs.tot), atol=1e-5)
        own = core.beliefs.cnt[:, np.arange(4), np.arange(4)]  # (B, N, P)
        for part in (lambda v: v & 0xFFFF, lambda v: v >> 16):
            assert (part(core.beliefs.cnt) <= part(own)[:, None, :, :]).all(), "a copy exceeds its source"


def test_evidence_fusion_equals_centralised_posterior_once_all_have_met():
    cfg = scenario("small", fusion="evidence", n_vehicles=3, k_max=1000, avoidance=False, protocol="field")
    core = BatchCore(cfg, 1)
    core.reset([episode_seed(cfg.name, 3)])
    random_steps(core, 25)
    # bring everyone together, heading north through open water, then one more step
    core.set_obstacles(0, np.zeros_like(core.obst[0]))
    core.pos[0] = [[10, 20], [14, 20], [18, 20]]
    core.head[0] = 2
    core._update_masks(np.array([0]))
    core.step(np.full((1, 3), 2))
    steps = int(core.steps[0])
    # observations per cell from the trajectories alone: every cell within R_s, every step
    n_obs = np.zeros((cfg.height, cfg.width), dtype=np.int64)
    yy, xx = np.mgrid[: cfg.height, : cfg.width]
    for k in range(1, steps + 1):
        for x, y in core.traj[0, k]:
            n_obs += ((xx - x) ** 2 + (yy - y) ** 2) <= cfg.obs.r_s**2
    p = core.pad
    tot = core.beliefs.tot[0].reshape(3, core.Hp, core.Wp)[:, p:-p, p:-p]
    for i in range(3):
        assert np.array_equal((tot[i] & 0xFFFF) + (tot[i] >> 16), n_obs)
    central = decode(core, core.beliefs.cnt[0, np.arange(3), np.arange(3)].sum(0))
    for i in range(3):
        assert np.allclose(core.beliefs.logodds[0, i], central, atol=1e-5)


def test_consensus_without_contact_keeps_maps_apart():
    cfg = scenario("paper-c2", k_max=5)
    core = BatchCore(cfg, 1)
    core.reset([episode_seed(cfg.name, 0)])
    core.pos[0] = [[5, 5], [30, 5], [60, 5], [5, 60], [60, 60]]
    core._update_masks(np.array([0]))
    random_steps(core, 3)
    t = core.belief(0)
    for i in range(5):
        x, y = core.pos[0, i]
        assert t[i, y, x] != 0.0
        for j in range(5):
            if j != i:
                xj, yj = core.pos[0, j]
                assert t[i, yj, xj] == 0.0


def test_crossed_counts_new_declarations():
    cfg = scenario("small", fusion="consensus", k_max=1000, protocol="field")
    core = BatchCore(cfg, 4)
    core.reset([episode_seed(cfg.name, e) for e in range(4)])
    rng = np.random.default_rng(5)
    thr = np.float32(cfg.sensor.threshold)
    for _ in range(40):
        before = core.beliefs.logodds.copy()
        core.step(np.argmax(rng.random(core.mask.shape) * core.mask, -1))
        want = ((-thr >= core.beliefs.logodds) & (before > -thr)).sum(-1)
        assert np.array_equal(
            core.beliefs.crossed[~core.done | (core.steps > 0)], want[~core.done | (core.steps > 0)]
        )


@pytest.mark.parametrize("fusion", ["evidence", "consensus"])
def test_true_target_reward_counts_only_declared_targets(fusion):
    cfg = scenario("small", fusion=fusion, k_max=1000, protocol="field")
    cfg = cfg.replace(rewards=dataclasses.replace(cfg.rewards, true_targets_only=True))
    core = BatchCore(cfg, 4)
    core.reset([episode_seed(cfg.name, e) for e in range(4)])
    rng = np.random.default_rng(6)
    thr = np.float32(cfg.sensor.threshold)
    rows = np.arange(4)[:, None, None], np.arange(core.N)[None, :, None], core.target_idx[:, None, :]
    false_alarms = 0
    for _ in range(60):
        before = core.beliefs.logodds.copy()
        core.step(np.argmax(rng.random(core.mask.shape) * core.mask, -1))
        assert not core.done.any()
        new = (-thr >= core.beliefs.logodds) & (before > -thr)
        assert np.array_equal(core.beliefs.crossed, new[rows].sum(-1))
        false_alarms += int(new.sum() - new[rows].sum())
    assert false_alarms > 0  # the paper's r_t1 would have paid for these


def test_same_seed_same_episode_whatever_the_batch():
    cfg = scenario("small")
    pol = make_policy("random")
    a = run_episodes(cfg, pol, list(range(8)), batch=8)
    b = run_episodes(cfg, pol, list(range(8)), batch=3)
    for key in a:
        assert np.array_equal(a[key], b[key]), key
    single = BatchCore(cfg, 1)
    batch = BatchCore(cfg, 8)
    run_batch(single, pol, [5])
    run_batch(batch, pol, list(range(8)))
    assert np.array_equal(single.traj[0], batch.traj[5])
    assert np.array_equal(single.beliefs.logodds[0], batch.beliefs.logodds[5])


def test_found_means_every_target_declared_somewhere():
    cfg = scenario("small")
    core = BatchCore(cfg, 16)
    res = run_batch(core, make_policy("random"), list(range(16)))
    thr = cfg.sensor.threshold
    for b in range(16):
        declared_any = (core.belief(b) <= -thr).any(0)
        tx, ty = core.targets[b].T
        if res["found"][b]:
            assert declared_any[ty, tx].all()
            assert res["search_time"][b] == core.steps[b]
        else:
            assert res["search_time"][b] == cfg.k_max
        assert res["exact"][b] <= res["found"][b]


@pytest.mark.parametrize("rule", ["station", "resolved"])
def test_field_protocol_completion_is_belief_only(rule):
    cfg = scenario(
        "small",
        width=10,
        height=10,
        n_vehicles=2,
        n_obstacles=0,
        protocol="field",
        fusion="evidence",
        k_max=400,
        field_rule=rule,
        field_tolerance=0.0,
    )
    core = BatchCore(cfg, 8)
    res = run_batch(core, make_policy("random"), list(range(8)))
    thr = cfg.sensor.threshold
    assert res["complete"].any()
    for b in np.flatnonzero(res["complete"]):
        assert core.steps[b] == res["field_time"][b]
        truth = {tuple(x) for x in core.targets[b]}
        if rule == "station":
            # the station map: every vehicle's own evidence summed
            own = core.beliefs.cnt[b, np.arange(2), np.arange(2)].sum(0)
            t = decode(core, own).reshape(core.Hp, core.Wp)[core.pad : -core.pad, core.pad : -core.pad]
            p_false, p_missed = risks(t.ravel(), cfg.completion)
            assert p_false <= cfg.max_false and p_missed <= cfg.max_missed
            assert core.station.complete(b) and res["p_missed"][b] == pytest.approx(
                p_missed, rel=1e-6, abs=1e-12
            )
        else:
            maps = core.belief(b)
            full = (np.abs(maps) >= thr).all(axis=(1, 2))
            assert full.any()
            t = maps[int(np.argmax(full))]
        dec = set(zip(*np.nonzero((t <= -thr).T), strict=True))
        assert res["field_success"][b] == ((dec == truth) and not res["collided"][b])


def test_avoidance_overrides_and_no_vehicle_collision_in_open_water():
    cfg = scenario("paper-c2", k_max=150)
    core = BatchCore(cfg, 16)
    res = run_batch(core, make_policy("random"), list(range(16)))
    assert not res["collided"].any()


@pytest.mark.parametrize("safety_filter", [True, False])
def test_masks_equal_allowed_mask_of_the_current_state(safety_filter):
    cfg = scenario("small", n_obstacles=8, k_max=200, safety_filter=safety_filter, turn_limit=2)
    core = BatchCore(cfg, 6)
    core.reset([episode_seed(cfg.name, e) for e in range(6)])
    rng = np.random.default_rng(3)
    for _ in range(40):
        core.step(np.argmax(rng.random(core.mask.shape) * core.mask, -1))
        run = ~core.done
        obst = core.obst[run] if safety_filter else None
        want = allowed_mask(core.pos[run], core.head[run], cfg.width, cfg.height, cfg.turn_limit, obst)
        assert np.array_equal(core.mask[run], want)
