"""The fewest steps any controller could take to reach the ball: kinematics, proof, tightness."""

import numpy as np
import pytest

from worldplan.experiments.arm_ball_bound import Kinematics, fewest_steps, min_steps, search
from worldplan.sims.arm_ball import ARM_JOINTS, CONTACT_RADIUS, HAND_FLOOR, MAX_JOINT_CHANGE, load


def test_the_kinematics_are_mujocos():
    env = load(1)
    env.reset()
    physics, kin = env.physics, Kinematics(env.physics)
    poses = np.random.default_rng(0).uniform(-1.2, 1.2, (20, 4))
    for pose, tip in zip(poses, kin.tip(poses), strict=True):
        physics.named.data.qpos[list(ARM_JOINTS)] = pose
        physics.forward()
        np.testing.assert_allclose(physics.hand_position(), tip, atol=1e-12)


def test_the_search_finds_a_touching_pose_and_proves_a_far_ball_out_of_reach():
    kin = Kinematics(load(0).physics)
    pose = np.array([0.3, 0.0, 0.6, 0.2])  # the tip 0.2 m above the table
    ball = kin.tip(pose) + [0.0, 0.0, -0.5 * CONTACT_RADIUS]
    found = search(kin, pose - 0.2, pose + 0.2, ball)
    assert found.possible
    assert np.linalg.norm(kin.tip(found.pose) - ball) <= CONTACT_RADIUS
    assert np.all(np.abs(found.pose - pose) <= 0.2)
    far = search(kin, pose - 0.2, pose + 0.2, np.array([3.0, 0.0, 0.04]))
    assert far == (False, None)


@pytest.mark.parametrize("seed", [10_000, 10_012, 10_023, 10_028])
def test_the_bound_is_reached_by_driving_the_joints_to_the_pose_it_found(seed):
    """Tight: a controller that knows the ball's path turns every joint straight towards
    the pose the search found, and reaches the ball in exactly that many steps."""
    env = load(seed)
    env.reset()
    steps, pose = fewest_steps(env)
    assert steps == min_steps(seed)
    taken, time_step = 0, None
    while time_step is None or not time_step.last():
        joints = env.physics.named.data.qpos[list(ARM_JOINTS)]
        time_step = env.step(np.clip(pose - joints, -MAX_JOINT_CHANGE, MAX_JOINT_CHANGE))
        taken += 1
    assert env.physics.reached()
    assert taken == steps


@pytest.mark.parametrize("seed", [10_000, 10_012])
def test_no_sampled_pose_reaches_the_ball_a_step_before_the_bound(seed):
    """A lower bound: at the step before, none of 200,000 random poses reachable by then
    (with the shoulder free to lift) touches the ball's centre from above the table."""
    env = load(seed)
    env.reset()
    steps, _ = fewest_steps(env)
    physics = env.physics
    kin = Kinematics(physics)
    ranges = physics.named.model.jnt_range[list(ARM_JOINTS)]
    start = physics.named.data.qpos[list(ARM_JOINTS)].copy()
    reach = (steps - 1) * MAX_JOINT_CHANGE
    low = np.maximum(ranges[:, 0], start - reach)
    high = np.minimum(ranges[:, 1], start + reach)
    low[1] = ranges[1, 0]
    for _ in range(steps - 1):
        env.step(np.zeros(len(ARM_JOINTS)))  # the ball rolls on whatever the arm does
    ball = physics.named.data.geom_xpos["ball"]
    tips = kin.tip(np.random.default_rng(seed).uniform(low, high, (200_000, 4)))
    touching = (np.linalg.norm(tips - ball, axis=1) <= CONTACT_RADIUS) & (tips[:, 2] >= HAND_FLOOR)
    assert not touching.any()


@pytest.mark.parametrize("setting", ["table", "bowl"])
def test_the_ideal_follower_never_beats_the_bound_and_in_the_bowl_it_lags(setting):
    from worldplan.experiments.arm_ball_bound import STEP_LIMIT, follow_steps

    seeds = range(10_000, 10_010)  # the first evaluation episodes of the experiment's seed 0
    excess = []
    for seed in seeds:
        follower, bound = follow_steps(seed, setting), min_steps(seed, setting=setting)
        assert bound is not None and (follower is None or follower >= bound)
        excess.append((follower or STEP_LIMIT) - bound)
    if setting == "bowl":  # the room a prediction can win (2026-12-24: 12.4 over 30 of them)
        assert np.mean(excess) >= 8
    else:
        assert np.mean(excess) <= 3
