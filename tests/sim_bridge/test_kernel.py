"""The compiled step (sim_bridge.kernel) against the numpy path it replaces, side by side."""

import dataclasses
from operator import attrgetter

import numpy as np
import pytest

from runtime.belief import from_counts
from runtime.mission import episode_seed, scenario
from sim_bridge import kernel
from sim_bridge.batch import BatchCore

pytestmark = pytest.mark.skipif(not kernel.ENABLED, reason="numba is not installed (or USV_SWARM_JIT=0)")

STATE = (
    "pos",
    "head",
    "mask",
    "steps",
    "traj",
    "beliefs.logodds",
    "beliefs.tot",
    "beliefs.cnt",
    "beliefs.crossed",
    "beliefs.n_declared",
    "beliefs.n_unresolved",
    "beliefs.decl_start",
    "beliefs.contact_prev",
    "found_step",
    "exact",
    "collided",
    "done",
    "complete_step",
    "field_success",
)
STATS = ("beliefs.eta_sum", "eta_prev", "eta_hist")


CASES = {
    "paper-c2": scenario("paper-c2", fusion="evidence"),
    "small, obstacles": scenario("small", fusion="evidence"),
    "3 targets": scenario("paper-t4", fusion="evidence"),
    "multi-scale view": dataclasses.replace(
        scenario("paper-t5", fusion="evidence"),
        obs=dataclasses.replace(scenario("paper-t5").obs, multiscale=True),
    ),
    "field, count rule": scenario(
        "small", fusion="evidence", protocol="field", field_rule="count", n_vehicles=4
    ),
    "crowded, joint rule": scenario("small", fusion="evidence", n_vehicles=6, n_obstacles=6),
    "crowded, paper rule": scenario("small", fusion="evidence", n_vehicles=6, collision_rule="paper"),
    "no avoidance, wide turns": scenario("small", fusion="evidence", avoidance=False, turn_limit=2),
    "own-sensing r_g": dataclasses.replace(
        scenario("small", fusion="evidence", n_vehicles=4),
        rewards=dataclasses.replace(scenario("small").rewards, guide_own=True, beta_4=100.0),
    ),
    "true targets only": dataclasses.replace(
        scenario("small", fusion="evidence"),
        rewards=dataclasses.replace(scenario("small").rewards, true_targets_only=True),
    ),
}


def _run(cfg, compiled, steps=150, batch=3):
    core = BatchCore(cfg, batch, compiled=compiled)
    assert (core.compiled is not None) == compiled
    core.reset([episode_seed(cfg.name, e) for e in range(batch)])
    rng, nxt, seen = np.random.default_rng(7), batch, []
    for _ in range(steps):
        obs = core.observations()
        out = core.step(np.argmax(rng.random(core.mask.shape) * core.mask, -1))
        seen.append((obs, out.reward, out.taken, out.overridden, out.ended, out.stepped, core.mask.copy()))
        ended = np.flatnonzero(core.done)
        if ended.size:  # restarts exercise the per-episode resets of the compiled path too
            core.reset([episode_seed(cfg.name, nxt + k) for k in range(ended.size)], index=ended)
            nxt += ended.size
    return core, seen


@pytest.mark.parametrize("name", list(CASES))
def test_the_compiled_core_steps_as_the_numpy_core(name):
    cfg = CASES[name]
    ref, ref_seen = _run(cfg, compiled=False)
    jit, jit_seen = _run(cfg, compiled=True)
    for k, (a, b) in enumerate(zip(ref_seen, jit_seen, strict=True)):
        obs, reward, *rest = a
        np.testing.assert_allclose(b[0], obs, rtol=0, atol=1e-6, err_msg=f"observations at step {k}")
        np.testing.assert_allclose(b[1], reward, rtol=1e-9, atol=1e-12, err_msg=f"rewards at step {k}")
        for x, y in zip(rest, b[2:], strict=True):
            np.testing.assert_array_equal(y, x, err_msg=f"step {k}")
    if name.startswith("crowded"):
        assert any(seen[3].any() for seen in ref_seen), "the collision rule never acted"
    for field in STATE:  # moves, counts and beliefs: the same integers and floats
        np.testing.assert_array_equal(attrgetter(field)(jit), attrgetter(field)(ref), err_msg=field)
    for field in STATS:  # sums in numpy's order: equal within rounding wherever they are read
        np.testing.assert_allclose(
            attrgetter(field)(jit), attrgetter(field)(ref), rtol=1e-9, atol=1e-9, err_msg=field
        )
    assert ref.outcomes().keys() == jit.outcomes().keys()
    for key, v in ref.outcomes().items():
        np.testing.assert_array_equal(jit.outcomes()[key], v, err_msg=key)


def test_episodes_end_and_restart_alike_on_the_compiled_path():
    # the paper protocol's ends (found, collided, k_max) come from the compiled finish
    cfg = scenario("small", fusion="evidence", k_max=40)
    ref, ref_seen = _run(cfg, compiled=False, steps=200, batch=4)
    jit, jit_seen = _run(cfg, compiled=True, steps=200, batch=4)
    ends = [int(s[4].sum()) for s in jit_seen]
    assert sum(ends) >= 4 * 200 // 40 - 4  # every episode ends by k_max, so restarts happen
    assert ends == [int(s[4].sum()) for s in ref_seen]
    np.testing.assert_array_equal(jit.found_step, ref.found_step)
    np.testing.assert_array_equal(jit.traj, ref.traj)


@pytest.mark.parametrize("n", [1, 7, 8, 9, 127, 128, 129, 149, 300, 1000, 2049])
def test_pairwise_sum_is_numpys_sum(n):
    rng = np.random.default_rng(n)
    # magnitudes over 16 decades: any other order of additions shows in the result
    x = ((rng.random((4, n)) - 0.5) * 10.0 ** rng.integers(-8, 8, (4, n))).astype(np.float32)
    got = [kernel.pairwise_sum(row.astype(np.float64), 0, n) for row in x]
    assert got == x.sum(-1, dtype=np.float64).tolist()
    y = x.astype(np.float64)
    assert [kernel.pairwise_sum(row, 0, n) for row in y] == y.sum(-1).tolist()


def test_counts_beyond_the_tables_decode_as_from_counts():
    cfg = scenario("small", fusion="evidence")
    c = BatchCore(cfg, 1, compiled=True).compiled
    for pos, neg in [(0, 0), (3, 500), (kernel.LUT, 2), (7, kernel.LUT + 9), (4000, 65535)]:
        packed = np.int32(pos | (neg << 16)) if neg < 2**15 else np.int64(pos | (neg << 16))
        want = from_counts(pos, neg, cfg.sensor)
        belief, eta = kernel._decode(packed, c.lut, c.st)
        assert belief == want
        assert eta == pytest.approx(float(np.exp(np.abs(want) * np.float32(-cfg.sensor.beta_eta))), rel=1e-6)


def test_bad_headings_and_a_stale_mask_are_errors_not_memory_faults():
    cfg = scenario("small", fusion="evidence")
    core = BatchCore(cfg, 1, compiled=True)
    core.reset([episode_seed(cfg.name, 0)])
    with pytest.raises(ValueError, match=r"headings are 0\.\.7"):
        core.step(np.full((1, cfg.n_vehicles), 8))
    core.pos[0, 0] = (0, 0)
    core.head[0, 0] = 4
    core.mask[0, 0] = True  # a mask that lets vehicle 0 leave westwards
    with pytest.raises(ValueError, match="left the area"):
        core.step(np.full((1, cfg.n_vehicles), 4))


def test_consensus_and_the_station_rule_stay_on_the_numpy_path():
    assert BatchCore(scenario("small", fusion="consensus"), 1).compiled is None
    assert BatchCore(scenario("small", fusion="evidence", protocol="field"), 1).compiled is None
    assert BatchCore(scenario("small", fusion="evidence"), 1).compiled is not None


@pytest.mark.parametrize("name", ["paper-c2", "multi-scale view", "field, count rule"])
def test_a_step_with_its_observations_is_the_step_then_the_observations(name):
    """``step(observe=True)`` (on the paper protocol one compiled call for both) into reused
    outputs gives what a fresh step followed by ``observations(clip=True)`` gives, on both paths."""
    cfg = CASES[name]
    cores = [BatchCore(cfg, 2, compiled=c) for c in (True, True, False)]
    for core in cores:
        core.reset([episode_seed(cfg.name, e) for e in range(2)])
    reused = cores[0].new_out()
    rng = np.random.default_rng(3)
    for _ in range(60):
        a = np.argmax(rng.random(cores[0].mask.shape) * cores[0].mask, -1)
        fused = cores[0].step(a, observe=True, into=reused)
        plain = cores[1].step(a)
        ref = cores[2].step(a, observe=True)
        want = cores[1].observations(clip=True)
        np.testing.assert_array_equal(fused.observations, want)
        np.testing.assert_allclose(ref.observations, want, rtol=0, atol=1e-6)
        for f in ("reward", "ended", "stepped", "taken", "overridden"):
            np.testing.assert_array_equal(getattr(fused, f), getattr(plain, f), err_msg=f)
        if cores[0].done.all():
            break
