import numpy as np
import pytest

from runtime.belief import SensorModel
from runtime.grid import DX, DY, M, allowed_mask
from runtime.mission import episode_seed, scenario
from runtime.observe import ObsSpec, pad_map
from runtime.policies import make_policy
from runtime.policies.base import Situation
from runtime.policies.lawnmower import LawnmowerPolicy, steer_towards, strip_passes, strip_plan
from sim_bridge.batch import BatchCore
from sim_bridge.rollout import run_batch


def situation(pos, heading, belief, others=(), vehicle=0, step=1):
    spec, sensor = ObsSpec(), SensorModel()
    h, w = belief.shape
    swarm = np.array([pos, *others])
    pos = np.array([pos])
    return Situation(
        pos=pos,
        heading=np.array([heading]),
        mask=allowed_mask(pos, np.array([heading]), w, h),
        vehicle=np.array([vehicle]),
        step=np.array([step]),
        swarm_pos=swarm[None],
        swarm_known=np.ones((1, len(swarm)), dtype=bool),
        belief_p=pad_map(belief[None].astype(np.float32), spec.pad, 0.0),
        inside_p=pad_map(np.ones((h, w), dtype=bool), spec.pad, False),
        shape=(w, h),
        spec=spec,
        sensor=sensor,
        rngs=[np.random.default_rng(0)],
    )


def test_unknown_policy_is_refused():
    with pytest.raises(ValueError, match="unknown policy"):
        make_policy("teleport")


def test_random_policy_only_picks_allowed_headings():
    pol = make_policy("random")
    belief = np.zeros((20, 20))
    seen = set()
    for k in range(50):
        s = situation((10, 10), 4, belief)
        s.rngs = [np.random.default_rng(k)]
        a = pol.act(s)[0]
        assert s.mask[0, a]
        seen.add(int(a))
    assert len(seen) > 1


def test_coverage_moves_toward_uncertainty():
    belief = np.full((40, 40), 50.0)  # certain everywhere ...
    belief[:, 30:] = 0.0  # ... but for a band to the east
    a = make_policy("coverage").act(situation((20, 20), 0, belief))[0]
    assert a == 0  # straight on, east, into the unknown
    belief = np.full((40, 40), 50.0)
    belief[:, :12] = 0.0  # unknown to the west, heading north: turn NW, not NE
    a = make_policy("coverage").act(situation((20, 20), 2, belief))[0]
    assert a == 3
    belief = -np.full((40, 40), 50.0)  # certain (of targets, even) everywhere: nothing to gain
    a = make_policy("coverage").act(situation((20, 20), 2, belief))[0]
    assert a == 2  # ties keep the course


def test_coverage_leaves_the_neighbours_share_alone():
    belief = np.zeros((40, 40))
    # heading north, allowed NW / N / NE; a neighbour 6 cells east owns the eastern cells
    pol = make_policy("coverage")
    s = situation((20, 20), 2, belief, others=[(26, 20)])
    score = pol.scores(s)[0]
    assert score[3] > score[1]
    assert pol.act(s)[0] == 3


def test_strip_plan_stays_in_its_strip_with_the_lane_spacing():
    plan = strip_plan(1, 4, np.array([30, 2]), (100, 60), 10, 7)
    assert (plan[:, 0] >= 25).all() and (plan[:, 0] < 50).all()
    assert (plan[:, 1] >= 0).all() and (plan[:, 1] < 60).all()
    first_pass = np.unique(plan[: len(plan) // 2, 0])
    assert len(first_pass) == 3 and np.all(np.diff(first_pass) >= 8)
    assert tuple(plan[0]) == (first_pass.min(), 3)  # the corner nearest (30, 2)


def test_lawnmower_covers_its_strip():
    cfg = scenario(
        "small", width=30, height=30, n_vehicles=2, n_targets=1, n_obstacles=0, protocol="field", k_max=400
    )
    core = BatchCore(cfg, 1)
    run_batch(core, make_policy("lawnmower"), [0])
    steps = int(core.steps[0])
    # the field protocol runs until the station is sure: no cell may be left unseen by then
    assert bool(core.outcomes()["complete"][0]) and steps > 60
    yy, xx = np.mgrid[:30, :30]
    xs = core.traj[0, 1 : steps + 1, :, 0].astype(int)
    order = np.argsort(core.traj[0, 0, :, 0], kind="stable")
    for rank, i in enumerate(order):
        x0, x1 = rank * 30 // 2, (rank + 1) * 30 // 2
        covered = np.zeros((30, 30), dtype=bool)
        for x, y in core.traj[0, 1 : steps + 1, i]:
            covered |= (xx - x) ** 2 + (yy - y) ** 2 <= cfg.obs.r_s**2
        assert covered[:, x0:x1].all(), f"vehicle {i} left part of strip {rank} unseen"
        assert np.mean((xs[:, i] >= x0 - 2) & (xs[:, i] < x1 + 2)) > 0.8, "vehicle strays from its strip"


def test_lawnmower_respects_turn_limit_through_the_core():
    cfg = scenario("paper-c2", k_max=120, avoidance=False)
    core = BatchCore(cfg, 2)
    run_batch(core, make_policy("lawnmower"), [0, 1])
    for b in range(2):
        tr = core.traj[b, : core.steps[b] + 1].astype(np.int64)
        d = np.diff(tr, axis=0)  # (T, N, 2) one move per step
        assert (np.abs(d).max(-1) == 1).all()
        ang = np.rint(np.arctan2(-d[..., 1], d[..., 0]) / (np.pi / 4)).astype(np.int64) % M
        # every move after the first is allowed from the previous heading: within 45 degrees,
        # or wider only where the edge left nothing narrower
        mask = allowed_mask(tr[1:-1], ang[:-1], cfg.width, cfg.height)
        assert np.take_along_axis(mask, ang[1:, :, None], axis=-1).all()
        turn = np.abs(ang[1:] - ang[:-1]) % M
        assert (np.minimum(turn, M - turn) <= 1).mean() > 0.97


def test_strip_lanes_round_to_the_spacing_but_leave_no_column_unseen():
    r_s = 7
    for n in range(1, 13):
        for rank in range(n):
            plan = strip_plan(rank, n, np.array([0, 0]), (100, 100), 10, r_s)
            lanes = np.unique(plan[: len(plan) // 2, 0])
            x0, x1 = rank * 100 // n, (rank + 1) * 100 // n
            cols = np.arange(x0, x1)
            assert np.abs(cols[:, None] - lanes[None]).min(axis=1).max() <= r_s - 1, (n, rank, lanes)
    # three boats on 100 cells: 33.3 / 10 rounds to 3 lanes (a ceiling would give 4)
    assert len(np.unique(strip_plan(0, 3, np.array([0, 0]), (100, 100), 10, r_s)[:6, 0])) == 3


def test_fewest_lanes_leave_no_column_unseen_and_give_four_boats_two_lanes():
    r_s = 7
    for n in range(1, 13):
        for rank in range(n):
            plan, first = strip_passes(rank, n, np.array([0, 0]), (100, 100), 10, r_s, fewest_lanes=True)
            lanes = np.unique(plan[:first, 0])
            x0, x1 = rank * 100 // n, (rank + 1) * 100 // n
            cols = np.arange(x0, x1)
            assert np.abs(cols[:, None] - lanes[None]).min(axis=1).max() <= r_s - 1, (n, rank, lanes)
            assert len(lanes) == int(np.ceil((x1 - x0) / (2 * r_s - 1.5)))
    lanes = {
        (n, few): len(np.unique(p[:f, 0]))
        for n in (3, 4, 5)
        for few in (False, True)
        for p, f in [strip_passes(0, n, np.array([0, 0]), (100, 100), 10, r_s, fewest_lanes=few)]
    }
    # three and five boats sweep as the lawnmower does; four get two lanes of 12.5, not three
    assert lanes == {(3, False): 3, (3, True): 3, (4, False): 3, (4, True): 2, (5, False): 2, (5, True): 2}


def test_the_revisit_rule_sweeps_with_the_fewest_lanes_the_lawnmower_does_not():
    from runtime.policies.revisit import RevisitPolicy

    assert RevisitPolicy().fewest_lanes and not LawnmowerPolicy().fewest_lanes
    core = BatchCore(scenario("paper-t2"), 1)
    core.reset([episode_seed("paper-t2", 0)])
    for policy, n_lanes in ((make_policy("lawnmower"), 3), (make_policy("revisit"), 2)):
        policy.act(core.situation())
        for v in range(4):
            first = policy.plan[v, : policy.pass_end[v], 0]
            assert len(np.unique(first)) == n_lanes, (policy.name, v, first)


def test_two_lane_strip_is_joined_mid_lane_when_that_is_shorter():
    # strip 1 of 5 on 100 x 100: lanes x = 25 and 35; a start half-way down lane 25
    plan = strip_plan(1, 5, np.array([25, 40]), (100, 100), 10, 7)
    assert tuple(plan[0]) == (25, 40)
    lanes = plan[:6]
    assert tuple(lanes[-1]) == (25, 40)  # back where it joined: the first pass is closed
    near, far = lanes[1, 1], lanes[3, 1]
    assert near < 40 < far and near + far == 99  # up to the nearer (north) end first
    assert [tuple(p) for p in lanes[1:5]] == [(25, near), (35, near), (35, far), (25, far)]
    assert set(plan[6:, 0]) == {30, 39}  # then the shifted pass
    # near a corner the classic plan is shorter: start at the corner
    corner = strip_plan(1, 5, np.array([25, 3]), (100, 100), 10, 7)
    assert corner[0, 0] == 25 and corner[0, 1] < 5 and len(corner) == 8


def _fly_three_with_one_lost(
    report_loss: bool, steps: int = 400, lost_at: int = 3
) -> tuple[np.ndarray, list, list]:
    """Three vehicles on 60 x 40, one planner each (as the agents run them); vehicle 1's agent
    dies at step ``lost_at`` and its vehicle stays put. The cells the survivors' discs covered,
    each vehicle's track, and the planners."""
    w, h, spec, sensor = 60, 40, ObsSpec(), SensorModel()
    pos, head = np.array([[5, 20], [30, 20], [55, 20]]), np.array([6, 6, 6])
    planners = [LawnmowerPolicy() for _ in range(3)]
    yy, xx = np.mgrid[:h, :w]
    seen, tracks = np.zeros((h, w), dtype=bool), [[], [], []]
    for k in range(steps):
        for i in (0, 2) if k >= lost_at else (0, 1, 2):
            alive = np.array([True, k < lost_at, True])
            s = Situation(
                pos=pos[i : i + 1],
                heading=head[i : i + 1],
                mask=allowed_mask(pos[i : i + 1], head[i : i + 1], w, h),
                vehicle=np.array([i]),
                step=np.array([k]),
                swarm_pos=pos[None].copy(),
                swarm_known=np.ones((1, 3), dtype=bool),
                belief_p=pad_map(np.zeros((1, h, w), dtype=np.float32), spec.pad, 0.0),
                inside_p=pad_map(np.ones((h, w), dtype=bool), spec.pad, False),
                shape=(w, h),
                spec=spec,
                sensor=sensor,
                rngs=[np.random.default_rng(0)],
                swarm_alive=alive[None] if report_loss else None,
            )
            head[i] = planners[i].act(s)[0]
            pos[i] += (DX[head[i]], DY[head[i]])
            tracks[i].append(pos[i].copy())
            if i != 1:
                seen |= (xx - pos[i, 0]) ** 2 + (yy - pos[i, 1]) ** 2 <= spec.r_s**2
    return seen, [np.array(t) for t in tracks], planners


def test_a_lost_vehicles_strip_is_swept_by_its_heir():
    seen, tracks, planners = _fly_three_with_one_lost(report_loss=True)
    assert seen.all(), f"{(~seen).sum()} cells never seen by the survivors"
    # both neighbours take it over, each sweeping the half next to its own strip
    assert planners[0].taken[0, 1] and planners[2].taken[0, 1]
    assert tracks[0][:, 0].max() in range(20, 31) and tracks[2][:, 0].min() in range(29, 40)
    # with the loss unreported (the simulator's view) the middle of strip 1 stays unseen
    seen, _, _ = _fly_three_with_one_lost(report_loss=False)
    assert not seen[:, 27:38].any()
    # a vehicle never heard from (its token not yet through at start-up) is lost only after ten
    # times as long: not within 40 steps, where one heard from is taken over after 5
    _, _, heard = _fly_three_with_one_lost(report_loss=True, steps=40, lost_at=3)
    _, _, never = _fly_three_with_one_lost(report_loss=True, steps=40, lost_at=0)
    assert heard[0].taken[0, 1] and not never[0].taken[0, 1]
    seen, _, _ = _fly_three_with_one_lost(report_loss=True, lost_at=0)
    assert seen.all()


def test_steering_turns_towards_a_goal_behind_instead_of_running_away():
    pos = np.array([[50, 50], [50, 50]])
    heading = np.array([0, 0])  # east
    mask = np.zeros((2, 8), dtype=bool)
    mask[:, [7, 0, 1]] = True  # SE, E, NE: one 45-degree turn either way
    goal = np.array([[40, 50], [60, 45]])  # straight behind; ahead and to the north-east
    h = steer_towards(pos, heading, mask, goal)
    assert h[0] in (1, 7)  # turning, not straight on (E only keeps it moving away)
    assert h[1] == 1  # ahead: the nearest next cell, as before
    # a vehicle that follows the steering reaches a goal behind it
    p, hd = np.array([50, 50]), 0
    for _ in range(20):
        m = np.zeros(8, dtype=bool)
        m[(hd + np.array([-1, 0, 1])) % 8] = True
        hd = int(steer_towards(p[None], np.array([hd]), m[None], np.array([[40, 50]]))[0])
        p = p + np.array([DX[hd], DY[hd]])
        if np.abs(p - [40, 50]).max() <= 1:
            break
    assert np.abs(p - [40, 50]).max() <= 1


def test_the_policy_names_are_the_registry():
    from runtime.policies.base import POLICY_NAMES
    from runtime.policies.registry import REGISTRY

    assert tuple(REGISTRY) == POLICY_NAMES


def test_no_policy_module_imports_the_registry():
    """The imports run one way (base <- policies <- registry): no circle through base."""
    import ast
    from pathlib import Path

    import runtime.policies

    folder = Path(runtime.policies.__file__).parent
    for path in folder.glob("*.py"):
        if path.name in ("registry.py", "__init__.py"):
            continue
        imported = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                imported.add(node.module)
            elif isinstance(node, ast.Import):
                imported.update(a.name for a in node.names)
        assert "runtime.policies.registry" not in imported, path.name
        assert "runtime.policies" not in imported, path.name
        if path.name == "base.py":
            assert not any(m.startswith("runtime.policies") for m in imported), imported
