"""The agent's freshness rule for fusing a neighbour, in and out of lock-step, and how it takes
the steps of peers whose boats count their own (the real codec on its ``handle`` path)."""

import numpy as np
import pytest

from runtime import codec, keys
from runtime.agent import Agent
from runtime.grid import DX, DY
from runtime.policies import make_policy
from runtime.swarm_config import SwarmConfig

OVER = {"width": 20, "height": 20, "n_vehicles": 3, "n_targets": 1, "n_obstacles": 0, "fusion": "evidence"}


def agent(lockstep: bool, **kw) -> Agent:
    a = Agent(SwarmConfig(mission="fresh", lockstep=lockstep, overrides=OVER, **kw), 0)
    a.pos = (5, 5)
    return a


def place(a: Agent, j: int, cell: tuple[int, int], step: int, heard: float) -> None:
    p = a.peers[j]
    p.alive, p.pose, p.pose_step, p.heard = True, (*cell, 0), step, heard


def test_lockstep_fuses_only_poses_of_the_same_step():
    a = agent(True)
    near = (5 + int(a.mc.obs.r_c) - 1, 5)
    place(a, 1, near, 7, heard=0.0)  # heard long ago: in lock-step only the step counts
    place(a, 2, near, 6, heard=100.0)
    assert a._fresh_neighbours(7, now=100.0) == [1]
    assert a._fresh_neighbours(6, now=100.0) == [2]
    a.peers[1].alive = False
    assert a._fresh_neighbours(7, now=100.0) == []


@pytest.mark.parametrize("max_age", [0.5, 2.0])
def test_out_of_lockstep_a_pose_is_fresh_for_pose_max_age_seconds_whatever_its_step(max_age):
    a = agent(False, pose_max_age=max_age)
    r_c = a.mc.obs.r_c
    place(a, 1, (5, 5 + int(r_c) - 1), step=3, heard=100.0 - 0.9 * max_age)  # other step, fresh
    place(a, 2, (5, 5), step=40, heard=100.0 - 1.1 * max_age)  # stale
    assert a._fresh_neighbours(20, now=100.0) == [1]
    a.peers[2].heard = 100.0
    assert a._fresh_neighbours(20, now=100.0) == [1, 2]
    a.peers[1].pose = (5 + int(r_c), 5, 0)  # at R_c: out of range (strictly within only)
    assert a._fresh_neighbours(20, now=100.0) == [2]


def test_pose_max_age_must_be_positive():
    with pytest.raises(ValueError, match="pose_max_age"):
        SwarmConfig(pose_max_age=0.0)


def pose(a: Agent, j: int, step: int) -> tuple[str, bytes]:
    key = keys.vehicle_key(a.cfg.mission, j, "pose")
    return key, codec.encode_pose(a.mid, j, step + 1, step, 6, 5, 0, False)


@pytest.mark.parametrize("lockstep", [True, False])
def test_a_peer_far_ahead_of_this_boat(lockstep):
    """Out of lock-step a peer many steps ahead is heard (its own clock), and a lone wild step
    is still dropped; in lock-step a step beyond the world's clock is dropped as before."""
    a = agent(lockstep)
    a.handle(*pose(a, 0, 4))  # this vehicle's own pose: its clock reads 4
    for s in (20, 21):
        a.handle(*pose(a, 1, s))
    if lockstep:
        assert a.peers[1].pose_step == -1 and a.counters.snapshot() == {"step": 2}
        return
    assert a.peers[1].pose_step == 21 and a.counters.snapshot() == {}
    a.handle(*pose(a, 1, a.mc.k_max))  # one forged wild step: dropped, the stream goes on
    a.handle(*pose(a, 1, 22))
    assert a.peers[1].pose_step == 22 and a.counters.snapshot() == {"step": 1}


def test_the_collision_rule_and_the_policy_see_the_vehicles_whose_poses_are_fresh():
    a = agent(False)
    place(a, 1, (6, 5), step=3, heard=99.0)
    place(a, 2, (9, 9), step=9, heard=90.0)
    ages, max_age = a._pose_ages(20, now=100.0)
    assert (ages <= max_age).tolist() == [False, True, False]  # no pose of its own held here
    b = agent(True)
    place(b, 1, (6, 5), step=20, heard=0.0)
    ages, max_age = b._pose_ages(20, now=100.0)
    assert (ages <= max_age).tolist() == [False, True, False]


def test_each_boat_works_out_the_same_joint_collision_answer_on_its_own():
    """Two boats head-on along the north edge and a third closing from the south: each agent,
    from the poses alone, takes its part of one assignment with no shared cell and no swap."""
    poses = {0: (5, 0, 0), 1: (7, 0, 4), 2: (6, 2, 2)}
    taken = {}
    for me in poses:
        a = Agent(SwarmConfig(mission="fresh", lockstep=True, overrides=OVER), me)
        for j, (x, y, h) in poses.items():
            place(a, j, (x, y), step=4, heard=0.0)
            a.peers[j].pose = (x, y, h)
        a.pos, a.heading = poses[me][:2], poses[me][2]
        taken[me] = a.decide(4, now=0.0)
    new = {me: (x + int(DX[taken[me]]), y + int(DY[taken[me]])) for me, (x, y, _) in poses.items()}
    assert len(set(new.values())) == 3, new
    for i in poses:
        for j in poses:
            assert i == j or not (new[i] == poses[j][:2] and new[j] == poses[i][:2]), "a swap"
    assert all(0 <= y < 20 for _, y in new.values())


def test_a_peers_option_goal_comes_with_its_pose_and_the_boats_own_goes_in_its_command():
    from runtime.policies.options import GreedyOptionPolicy, held_goal

    a = Agent(SwarmConfig(mission="fresh", lockstep=True, policy="greedy", overrides=OVER), 0)
    a.handle(*pose(a, 0, 4))
    key = keys.vehicle_key(a.cfg.mission, 1, "pose")
    a.handle(key, codec.encode_pose(a.mid, 1, 9, 4, 12, 3, 0, False, (5, 19, 3)))
    a.handle(keys.vehicle_key(a.cfg.mission, 2, "pose"), codec.encode_pose(a.mid, 2, 9, 4, 1, 1, 0, False))
    a.pos, a.heading = (6, 5), 0
    view = a.view(4, now=0.0)
    assert view.goal_known.tolist() == [False, True, False] and view.goal[1].tolist() == [19, 3]
    assert isinstance(a.policy, GreedyOptionPolicy) and held_goal(a.policy) is None  # no decision yet
    a.decide(4, now=0.0)
    option, x, y = held_goal(a.policy)
    assert option == a.policy.state.option[0] and (x, y) == tuple(a.policy.state.goal[0])
    assert held_goal(make_policy("lawnmower")) is None


def test_a_put_on_a_copy_key_is_from_nobody_it_names():
    """``copy/<u>`` keys carry query replies about u: a put there (vehicle 1 writing a map
    headed vehicle 2 under its own copy/2) is neither 1's map nor 2's."""
    a = agent(True)
    blob = codec.encode_map(a.mid, 2, 1, 1, codec.MapKind.COUNTS, np.zeros((2, 20, 20), dtype=np.int64))
    a.handle(keys.vehicle_key(a.cfg.mission, 1, "copy/2"), blob)
    assert a.counters.snapshot() == {"vehicle": 1}
    assert a.peers[1].map_step == -1 and a.peers[2].map_step == -1


def test_a_lost_boats_last_pose_keeps_the_rule_clear_of_it_however_old():
    """In lock-step no step waits for a lost boat's pose, so the one held here may be a step
    old: the boat still holds that cell, and a neighbour about to enter it turns away."""
    a = Agent(SwarmConfig(mission="fresh", lockstep=True, policy="lawnmower", overrides=OVER), 1)
    place(a, 0, (15, 15), step=8, heard=0.0)
    place(a, 2, (10, 6), step=7, heard=0.0)  # lost, its last pose a step behind
    a.peers[2].alive = False
    a.pos, a.heading = (9, 5), 7  # heading south-east, into the lost boat's cell
    a.policy.act = lambda s: np.array([7])  # the policy asks for exactly that move
    h = a.decide(8, now=0.0)
    assert (9 + int(DX[h]), 5 + int(DY[h])) != (10, 6), h
