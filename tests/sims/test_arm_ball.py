"""The arm-ball domain: dm-control's own checks, specs, determinism, the ball, the contact."""

import unittest

import numpy as np
import pytest
from dm_env import test_utils

from worldplan.sims.arm_ball import ARM_JOINTS, CONTACT_RADIUS, HAND_FLOOR, MAX_JOINT_CHANGE, load


class ArmBallIsADmEnvironment(test_utils.EnvironmentTestMixin, unittest.TestCase):
    """dm_env's conformance tests: reset, step, specs honoured over random action sequences."""

    def make_object_under_test(self):
        return load(seed=0)


def test_the_specs_are_what_the_paper_observed():
    env = load(seed=0)
    spec = env.observation_spec()
    assert list(spec) == ["hand_position", "hand_angle", "ball_position"]
    assert [s.shape for s in spec.values()] == [(3,), (1,), (2,)]
    action = env.action_spec()
    assert action.shape == (len(ARM_JOINTS),)
    np.testing.assert_array_equal(action.maximum, MAX_JOINT_CHANGE)
    np.testing.assert_array_equal(action.minimum, -MAX_JOINT_CHANGE)


def _rollout(seed: int, steps: int = 40) -> list[np.ndarray]:
    env = load(seed=seed)
    rng = np.random.default_rng(123)
    observations = [np.concatenate(list(env.reset().observation.values()))]
    for _ in range(steps):
        time_step = env.step(rng.uniform(-MAX_JOINT_CHANGE, MAX_JOINT_CHANGE, 4))
        observations.append(np.concatenate(list(time_step.observation.values())))
        if time_step.last():
            break
    return observations


def test_deterministic_from_the_seed():
    first, again, other = _rollout(3), _rollout(3), _rollout(4)
    assert len(first) == len(again)
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.allclose(first[0], other[0])


def test_joints_turn_by_the_bounded_change_and_no_further():
    env = load(seed=1)
    env.reset()
    before = env.physics.named.data.qpos[list(ARM_JOINTS)].copy()
    env.step(np.array([10.0, -10.0, 0.01, 0.0]))  # out-of-bounds changes are clipped
    after = env.physics.named.data.qpos[list(ARM_JOINTS)]
    ranges = env.physics.named.model.jnt_range[list(ARM_JOINTS)]
    wanted = np.clip(before + [MAX_JOINT_CHANGE, -MAX_JOINT_CHANGE, 0.01, 0.0], *ranges.T)
    np.testing.assert_allclose(after, wanted, atol=1e-12)


def test_the_ball_rolls_and_friction_slows_it():
    env = load(seed=2)
    env.reset()
    speeds = []
    for _ in range(20):
        env.step(np.zeros(4))
        speeds.append(np.linalg.norm(env.physics.ball_velocity()))
    assert speeds[0] > 0.05
    assert speeds[-1] < 0.6 * speeds[0]


@pytest.mark.parametrize("gap", [CONTACT_RADIUS - 0.01, CONTACT_RADIUS + 0.03])
def test_the_episode_ends_when_the_hand_reaches_the_ball(gap):
    env = load(seed=5)
    env.reset()
    physics = env.physics
    arm = np.array([0.0, 0.0, 1.2, 0.0])  # hand straight ahead, forearm pointing down
    while True:  # lower the shoulder until the hand is just above the ball's centre
        physics.named.data.qpos[list(ARM_JOINTS)] = arm
        physics.forward()
        if physics.hand_position()[2] < 0.07:
            break
        arm[1] += 0.01
    hand = physics.hand_position()
    height = hand[2] - 0.04
    physics.named.data.qpos["ball_x"] = hand[0] + np.sqrt(gap**2 - height**2)
    physics.named.data.qpos["ball_y"] = hand[1]
    physics.named.data.qvel[:] = 0.0
    physics.forward()
    assert physics.hand_to_ball() == pytest.approx(gap, abs=1e-6)
    time_step = env.step(np.zeros(4))
    assert time_step.last() is (gap <= CONTACT_RADIUS)
    assert (time_step.reward == 1.0) is (gap <= CONTACT_RADIUS)


def test_the_table_stops_the_hand_and_it_slides_along():
    env = load(seed=6)
    env.reset()
    heights, places = [], []
    turn = -np.sign(env.physics.named.data.qpos["yaw"][0]) * MAX_JOINT_CHANGE  # from its limit
    for _ in range(30):  # shoulder down, and the base turning
        env.step(np.array([turn, MAX_JOINT_CHANGE, 0.0, 0.0]))
        heights.append(env.physics.hand_position()[2])
        places.append(env.physics.hand_position()[:2])
    assert min(heights) >= HAND_FLOOR - 1e-9
    assert heights[-1] == pytest.approx(HAND_FLOOR, abs=1e-4)  # on the table...
    assert np.linalg.norm(places[-1] - places[-10]) > 0.05  # ...and still moving over it


def test_in_the_bowl_the_ball_circles_its_centre_at_its_speed_and_never_rests():
    from worldplan.sims.arm_ball import BOWL_CENTRE, BOWL_PERIOD, BOWL_RADIUS, CONTROL_TIMESTEP

    env = load(seed=3, setting="bowl")
    env.reset()
    physics = env.physics
    start = physics.ball_position()
    radius = np.linalg.norm(start - BOWL_CENTRE)
    assert BOWL_RADIUS[0] <= radius <= BOWL_RADIUS[1]
    speed = 2 * np.pi * radius / BOWL_PERIOD
    np.testing.assert_allclose(np.linalg.norm(physics.ball_velocity()), speed)
    hold = np.zeros(len(ARM_JOINTS))
    steps = round(BOWL_PERIOD / CONTROL_TIMESTEP)
    radii, speeds = [], []
    for _ in range(steps):
        env.step(hold)
        radii.append(np.linalg.norm(physics.ball_position() - BOWL_CENTRE))
        speeds.append(np.linalg.norm(physics.ball_velocity()))
    np.testing.assert_allclose(radii, radius, rtol=0.02)  # a circle, not a spiral
    np.testing.assert_allclose(speeds, speed, rtol=0.02)  # no friction brings it to rest
    np.testing.assert_allclose(physics.ball_position(), start, atol=0.01)  # round in a period


def test_the_table_is_the_default_setting_and_an_unknown_one_is_refused():
    table, default = load(seed=5, setting="table"), load(seed=5)
    np.testing.assert_array_equal(
        np.concatenate(list(table.reset().observation.values())),
        np.concatenate(list(default.reset().observation.values())),
    )
    with pytest.raises(ValueError, match="setting: 'lake'"):
        load(seed=0, setting="lake")
