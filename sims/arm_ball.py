"""The arm-ball domain (paper section 3): a robot arm approaching a ball rolling on a table.

A dm-control domain in the suite's own shape (an MJCF model, a `Physics` and a `Task`):
- the arm has four revolute joints (base yaw; shoulder, elbow and wrist pitch) and is moved
  kinematically by bounded changes of its joint angles, one per joint and control step;
- the ball starts at a random place on the table with a random velocity and rolls, slowed
  by friction (viscous damping plus dry friction on its two slide joints);
- observations are what the paper's robot saw: the hand position (x, y, z), the hand angle
  (its pitch in the world) and the ball position (x', y'); the ball's velocity is hidden;
- the reinforcement falls linearly with the hand-ball distance and is 1 at contact;
- an episode ends when the hand is within `CONTACT_RADIUS` of the ball, or at the time limit.

Two settings of the ball (`load(seed, setting)`):
- "table", the paper's: the ball rolls from a random place in a random direction and comes
  to rest within a second or two, so following it is already within a few steps of the
  fewest any controller could take;
- "bowl": the table is a shallow bowl, and the ball circles its centre without coming to
  rest, faster than the hand can move. Following the ball chases it round; reaching it
  early means predicting where it will pass (section 3's short cut). The bowl is modelled
  to first order, as a spring pulling the ball towards the centre: a bowl of radius of
  curvature R pulls with m g / R, so a period of `BOWL_PERIOD` is a bowl of
  R = g (BOWL_PERIOD / 2 pi)^2, 0.56 m.
"""

from __future__ import annotations

import collections
import os
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MUJOCO_GL", "disable")

from dm_control import mujoco  # noqa: E402
from dm_control.rl import control  # noqa: E402
from dm_control.suite import base, common  # noqa: E402
from dm_control.utils import rewards  # noqa: E402
from dm_env import specs  # noqa: E402

ARM_JOINTS = ("yaw", "shoulder", "elbow", "wrist")
BALL_JOINTS = ("ball_x", "ball_y")
MAX_JOINT_CHANGE = 0.03
"""Radians a joint may turn in one control step: the action bound."""
HAND_FLOOR = 0.02
"""Lowest height of the hand's tip: the table stops it there."""
CONTACT_RADIUS = 0.07
"""Hand-ball distance (hand tip to ball centre, metres) at which the hand reaches the ball."""
REWARD_MARGIN = 1.0
"""Distance beyond contact at which the reinforcement has fallen linearly to 0."""
CONTROL_TIMESTEP = 0.05
TIME_LIMIT = 10.0
BALL_SPEED = (0.2, 0.5)
"""Range of the ball's initial speed, m/s (the table)."""
BOWL_CENTRE = (0.5, 0.0)
"""Where the bowl is deepest (x, y), metres."""
BOWL_PERIOD = 1.5
"""Seconds of one circle of the ball in the bowl (30 control steps)."""
BOWL_RADIUS = (0.12, 0.2)
"""Range of the radius of the ball's circle, metres: 0.5-0.84 m/s, above the hand's speed."""
SETTINGS = ("table", "bowl")


class Physics(mujoco.Physics):
    """The arm-ball physics with the quantities the task observes."""

    def hand_position(self) -> np.ndarray:
        """(x, y, z) of the hand's tip."""
        return self.named.data.site_xpos["hand"].copy()

    def hand_angle(self) -> float:
        """The hand's pitch in the world: shoulder + elbow + wrist."""
        return float(self.named.data.qpos[list(ARM_JOINTS[1:])].sum())

    def ball_position(self) -> np.ndarray:
        """(x, y) of the ball's centre on the table."""
        return self.named.data.geom_xpos["ball", :2].copy()

    def ball_velocity(self) -> np.ndarray:
        """(vx, vy) of the ball: not observed, for tests and plots."""
        return self.named.data.qvel[list(BALL_JOINTS)].copy()

    def hand_to_ball(self) -> float:
        """3-D distance from the hand's tip to the ball's centre."""
        return float(np.linalg.norm(self.named.data.geom_xpos["ball"] - self.hand_position()))

    def reached(self) -> bool:
        """Whether the hand is within `CONTACT_RADIUS` of the ball: the episode's end."""
        return self.hand_to_ball() <= CONTACT_RADIUS


class ArmBall(base.Task):
    """Reach the rolling ball with the hand."""

    def __init__(self, setting: str = "table", random: Any = None) -> None:
        if setting not in SETTINGS:
            raise ValueError(f"setting: {setting!r} is not one of {list(SETTINGS)}")
        self.setting = setting
        super().__init__(random=random)

    def action_spec(self, physics: Physics) -> specs.BoundedArray:
        """One joint-angle change per arm joint, in radians, at most `MAX_JOINT_CHANGE`."""
        bound = np.full(len(ARM_JOINTS), MAX_JOINT_CHANGE)
        return specs.BoundedArray(bound.shape, np.float64, -bound, bound, name="joint_change")

    def initialize_episode(self, physics: Physics) -> None:
        """The hand low over the table, the ball elsewhere on it, rolling."""
        ranges = physics.named.model.jnt_range[list(ARM_JOINTS)]
        while True:  # rejection sampling keeps every draw reproducible from the seed
            arm = self.random.uniform(ranges[:, 0], ranges[:, 1])
            arm[1] = self.random.uniform(-0.2, 0.4)
            physics.named.data.qpos[list(ARM_JOINTS)] = arm
            if self.setting == "bowl":
                radius, phase = self.random.uniform(*BOWL_RADIUS), self.random.uniform(0, 2 * np.pi)
                ball = np.add(BOWL_CENTRE, radius * np.array([np.cos(phase), np.sin(phase)]))
            else:
                ball = self.random.uniform((0.35, -0.3), (0.65, 0.3))
            physics.named.data.qpos[list(BALL_JOINTS)] = ball
            physics.forward()
            hand = physics.hand_position()
            reach = np.linalg.norm(hand[:2])
            if 0.2 <= hand[2] <= 0.3 and 0.3 <= reach <= 0.8:
                if np.linalg.norm(hand[:2] - ball) >= 0.3:
                    break
        physics.named.data.qvel[:] = 0.0
        if self.setting == "bowl":
            self._circle(physics, ball)
        else:
            speed = self.random.uniform(*BALL_SPEED)
            heading = self.random.uniform(0.0, 2 * np.pi)
            physics.named.data.qvel[list(BALL_JOINTS)] = speed * np.array(
                [np.cos(heading), np.sin(heading)]
            )
        super().initialize_episode(physics)

    def _circle(self, physics: Physics, ball: np.ndarray) -> None:
        """The speed of a circle through `ball` around the bowl's centre, either way round."""
        radial = ball - np.asarray(BOWL_CENTRE)
        turn = self.random.choice([-1.0, 1.0])
        omega = 2 * np.pi / BOWL_PERIOD
        physics.named.data.qvel[list(BALL_JOINTS)] = (
            turn * omega * np.array([-radial[1], radial[0]])
        )

    def before_step(self, action: np.ndarray, physics: Physics) -> None:
        """Turn the joints by the bounded changes; where that would put the hand into the
        table, the table lifts it back onto its surface through the shoulder, so the hand
        slides along the table. The arm then holds still while physics runs."""
        joints = list(ARM_JOINTS)
        ranges = physics.named.model.jnt_range[joints]
        target = np.clip(
            physics.named.data.qpos[joints] + np.clip(action, -MAX_JOINT_CHANGE, MAX_JOINT_CHANGE),
            ranges[:, 0],
            ranges[:, 1],
        )

        def height(shoulder: float) -> float:
            physics.named.data.qpos[joints] = [target[0], shoulder, *target[2:]]
            physics.forward()
            return physics.hand_position()[2]

        shoulder = target[1]
        if height(shoulder) < HAND_FLOOR:  # raising the shoulder raises the hand
            low, high = ranges[1, 0], shoulder  # height(low) >= floor > height(high)
            for _ in range(20):
                middle = (low + high) / 2
                low, high = (middle, high) if height(middle) >= HAND_FLOOR else (low, middle)
            shoulder = low
        height(shoulder)
        physics.named.data.qvel[joints] = 0.0

    def get_observation(self, physics: Physics) -> collections.OrderedDict:
        """Hand position, hand angle and ball position, as the paper's robot saw them."""
        observation = collections.OrderedDict()
        observation["hand_position"] = physics.hand_position()
        observation["hand_angle"] = np.array([physics.hand_angle()])
        observation["ball_position"] = physics.ball_position()
        return observation

    def get_reward(self, physics: Physics) -> float:
        """1 within contact, falling linearly to 0 at `REWARD_MARGIN` beyond it: the energy
        (1 - r)^2 is then the squared distance, whose gradient does not fade far away."""
        return float(
            rewards.tolerance(
                physics.hand_to_ball(),
                bounds=(0.0, CONTACT_RADIUS),
                margin=REWARD_MARGIN,
                sigmoid="linear",
                value_at_margin=0.0,
            )
        )

    def get_termination(self, physics: Physics) -> float | None:
        """The episode ends when the hand reaches the ball."""
        return 0.0 if physics.reached() else None


def load(
    seed: int | np.random.RandomState | None = None,
    time_limit: float = TIME_LIMIT,
    setting: str = "table",
    **environment_kwargs: Any,
) -> control.Environment:
    """The arm-ball environment in `setting` ("table" or "bowl"), deterministic from `seed`."""
    xml = (Path(__file__).with_name("arm_ball.xml")).read_text()
    physics = Physics.from_xml_string(xml, common.ASSETS)
    task = ArmBall(setting, random=seed)
    if setting == "bowl":
        _shape_bowl(physics)
    return control.Environment(
        physics,
        task,
        time_limit=time_limit,
        control_timestep=CONTROL_TIMESTEP,
        **environment_kwargs,
    )


def _shape_bowl(physics: Physics) -> None:
    """The bowl, once for the model: a spring of stiffness m (2 pi / BOWL_PERIOD)^2 pulling
    the ball towards its centre, and no friction."""
    joints = list(BALL_JOINTS)
    model = physics.named.model
    model.jnt_stiffness[joints] = float(model.body_mass["ball"]) * (2 * np.pi / BOWL_PERIOD) ** 2
    model.qpos_spring[joints] = BOWL_CENTRE
    model.dof_damping[joints] = 0.0
    model.dof_frictionloss[joints] = 0.0
