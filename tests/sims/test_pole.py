"""Section 4's task: cartpole balance with the paper's failure signal as its termination."""

from __future__ import annotations

import math

import numpy as np
import pytest
from dm_control import suite

from worldplan.sims.pole import failed, load


@pytest.mark.parametrize(
    ("slider", "degrees", "expected"),
    [
        (0.0, 11.9, False),
        (0.0, 12.1, True),
        (0.0, -12.1, True),
        (1.74, 0.0, False),
        (1.76, 0.0, True),
        (-1.76, 5.0, True),
    ],
    ids=[
        "inside-angle",
        "past-angle",
        "past-angle-left",
        "inside-rail",
        "rail-end",
        "rail-end-left",
    ],
)
def test_failure_at_the_paper_thresholds(slider, degrees, expected):
    env = load(0)
    env.reset()
    physics = env.physics
    physics.named.data.qpos["slider"] = slider
    physics.named.data.qpos["hinge_1"] = math.radians(degrees)
    physics.forward()
    assert failed(physics) is expected


def test_a_failure_ends_the_episode_with_reinforcement_0_and_no_future():
    env, rng = load(3), np.random.default_rng(0)
    time_step, steps = env.reset(), 0
    while not time_step.last():
        time_step = env.step(rng.uniform(-1, 1, 1))
        steps += 1
        assert time_step.reward == (0.0 if time_step.last() else 1.0)
    assert failed(env.physics) and time_step.discount == 0.0 and 0 < steps < 1000


def test_the_physics_is_dm_control_s_cartpole_balance_from_the_same_seed():
    ours, theirs = load(5), suite.load("cartpole", "balance", task_kwargs={"random": 5})
    a, b = ours.reset(), theirs.reset()
    for _ in range(20):
        for name in a.observation:
            np.testing.assert_array_equal(a.observation[name], b.observation[name])
        a, b = ours.step([0.3]), theirs.step([0.3])
