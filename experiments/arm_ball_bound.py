"""The fewest control steps in which any controller could reach the ball (arm-ball).

A yardstick for greedy and planning: how many steps an episode needs at the least. The ball's
path does not depend on the arm (the arm never touches its physics), so it is simulated ahead
from the episode's start. After k steps each joint has turned by at most k * MAX_JOINT_CHANGE,
within its range, so the joint angles reachable at step k lie in a box. Step k can end the
episode only if some pose in that box, with the hand's tip above the table, puts the tip within
CONTACT_RADIUS of the ball's centre at that step. The smallest such k bounds every controller's
steps from below. Two relaxations keep it a bound: the path between poses is free, and the
shoulder may turn up (which lifts the hand) by any amount, since the table lifts the hand
through the shoulder by more than the action bound where a step would put it into the table.

"Some pose in the box" is decided by branch and bound over cells of joint space. Turning joint j
by at most w moves the tip by at most L_j * w, where L_j is the farthest the tip gets from that
joint's axis within the cell (`Kinematics.levers`), so no pose of a cell whose centre is farther
than CONTACT_RADIUS + sum_j L_j w_j (w_j its half-widths) reaches the ball, and those cells are
dropped; the others are split along the joint whose term is largest. A cell centre within
reach proves the step possible; if the search runs out of cells or depth undecided, the step
counts as possible, which can only lower the bound.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from worldplan.sims.arm_ball import (
    ARM_JOINTS,
    CONTACT_RADIUS,
    CONTROL_TIMESTEP,
    HAND_FLOOR,
    MAX_JOINT_CHANGE,
    TIME_LIMIT,
    load,
)

STEP_LIMIT = int(round(TIME_LIMIT / CONTROL_TIMESTEP))
"""Steps in an episode that times out."""
MAX_CELLS = 1_000_000
"""Cells of joint space the search holds at once; beyond, the step counts as possible."""
MAX_SPLITS = 200
"""Rounds of splitting before an undecided step counts as possible."""


class Kinematics:
    """The arm's forward kinematics, vectorised over poses, read from the MJCF model."""

    def __init__(self, physics: Any) -> None:
        named = physics.named.model
        self.base = named.body_pos["base"].copy()
        self.upper_arm = float(named.body_pos["forearm"][0])
        self.forearm = float(named.body_pos["hand"][0])
        self.hand = float(named.site_pos["hand"][0])
        reach = self.upper_arm + self.forearm + self.hand
        # farthest the tip gets from each joint's axis: yaw, shoulder, elbow, wrist
        self.lever = np.array([reach, reach, self.forearm + self.hand, self.hand])

    def levers(self, tips: np.ndarray, halves: np.ndarray) -> np.ndarray:
        """(n, 4): the farthest the tip gets from each joint's axis over cells of joint space
        with tips `tips` at their centres and half-widths `halves`. Yaw: the tip's distance
        from the vertical axis, which the pitch joints change by at most their levers times
        their half-widths; shoulder: its distance from the shoulder, which the elbow and
        wrist change so; elbow and wrist: their reach."""
        pitch = halves[:, 1:] * self.lever[1:]
        horizontal = np.linalg.norm(tips[:, :2] - self.base[:2], axis=1) + pitch.sum(axis=1)
        shoulder = np.linalg.norm(tips - self.base, axis=1) + pitch[:, 1:].sum(axis=1)
        levers = np.tile(self.lever, (len(tips), 1))
        levers[:, 0] = np.minimum(levers[:, 0], horizontal)
        levers[:, 1] = np.minimum(levers[:, 1], shoulder)
        return levers

    def tip(self, q: np.ndarray) -> np.ndarray:
        """(..., 3) positions of the hand's tip for (..., 4) joint angles."""
        yaw, pitch = q[..., 0], np.cumsum(q[..., 1:], axis=-1)  # pitch down is positive
        lengths = np.array([self.upper_arm, self.forearm, self.hand])
        radius = np.cos(pitch) @ lengths
        height = self.base[2] - np.sin(pitch) @ lengths
        return np.stack(
            [self.base[0] + radius * np.cos(yaw), self.base[1] + radius * np.sin(yaw), height],
            axis=-1,
        )


class Search(NamedTuple):
    """What the search found: whether a pose may reach, and one that does if it found one."""

    possible: bool
    pose: np.ndarray | None


def search(kin: Kinematics, low: np.ndarray, high: np.ndarray, ball: np.ndarray) -> Search:
    """Whether some pose in the box [low, high] may put the tip within CONTACT_RADIUS of the
    ball's centre `ball` (x, y, z) with the tip on or above the table: impossible only if
    proven, with a pose that does if one was found."""
    centres, halves = ((low + high) / 2)[None], ((high - low) / 2)[None]
    for _ in range(MAX_SPLITS):
        tips = kin.tip(centres)
        distance = np.linalg.norm(tips - ball, axis=1)
        found = (distance <= CONTACT_RADIUS) & (tips[:, 2] >= HAND_FLOOR)
        if found.any():
            return Search(True, centres[np.argmax(found)])
        moves = halves * kin.levers(tips, halves)  # how far each joint can move the tip
        keep = (distance - moves.sum(axis=1) <= CONTACT_RADIUS) & (
            tips[:, 2] + moves[:, 1:].sum(axis=1) >= HAND_FLOOR
        )
        if not keep.any():
            return Search(False, None)
        if 2 * keep.sum() > MAX_CELLS:
            break
        centres, halves = centres[keep], halves[keep]
        axis = np.argmax(moves[keep], axis=1)
        rows = np.arange(len(centres))
        halves[rows, axis] /= 2
        offset = np.zeros_like(halves)
        offset[rows, axis] = halves[rows, axis]
        centres = np.concatenate([centres - offset, centres + offset])
        halves = np.tile(halves, (2, 1))
    return Search(True, None)


def fewest_steps(env: Any, limit: int = STEP_LIMIT) -> tuple[int, np.ndarray | None] | None:
    """The fewest control steps in which any controller could reach the ball from the state
    of `env` (just reset), with a pose of the arm that then touches it if the search found
    one; None if not within `limit` steps. `env` itself is left as it was."""
    physics = env.physics
    kin = Kinematics(physics)
    joints = list(ARM_JOINTS)
    ranges = physics.named.model.jnt_range[joints]
    start = physics.named.data.qpos[joints].copy()
    ball = physics.copy(share_model=True)
    substeps = int(round(env.control_timestep() / ball.model.opt.timestep))
    for k in range(1, limit + 1):
        for _ in range(substeps):
            ball.step()
        low = np.maximum(ranges[:, 0], start - k * MAX_JOINT_CHANGE)
        high = np.minimum(ranges[:, 1], start + k * MAX_JOINT_CHANGE)
        low[1] = ranges[1, 0]  # the table may lift the hand by more than the action bound
        found = search(kin, low, high, ball.named.data.geom_xpos["ball"])
        if found.possible:
            return k, found.pose
    return None


def min_steps(seed: int, limit: int = STEP_LIMIT, setting: str = "table") -> int | None:
    """The fewest control steps in which any controller could reach the ball in the episode
    `load(seed, setting=setting)` starts (None if not within `limit` steps)."""
    env = load(seed, setting=setting)
    env.reset()
    fewest = fewest_steps(env, limit)
    return None if fewest is None else fewest[0]


def follow_steps(seed: int, setting: str = "table", limit: int = STEP_LIMIT) -> int | None:
    """Steps of an ideal follower in the episode `load(seed, setting=setting)` starts (None:
    not within `limit`): each step it takes, of a grid of five changes per joint, the one
    that puts the hand's tip nearest the ball where the ball is now, from the true
    kinematics. What following alone achieves without any model error: the bound's excess
    over it is the room a prediction of the ball can win."""
    env = load(seed, setting=setting)
    env.reset()
    kin = Kinematics(env.physics)
    grid = np.stack(
        np.meshgrid(*[np.linspace(-MAX_JOINT_CHANGE, MAX_JOINT_CHANGE, 5)] * 4, indexing="ij"),
        axis=-1,
    ).reshape(-1, 4)
    joints = list(ARM_JOINTS)
    for k in range(1, limit + 1):
        tips = kin.tip(env.physics.named.data.qpos[joints] + grid)
        distance = np.linalg.norm(tips - env.physics.named.data.geom_xpos["ball"], axis=1)
        below = np.maximum(HAND_FLOOR - tips[:, 2], 0.0)  # the table would lift the hand
        time_step = env.step(grid[np.argmin(distance + 10 * below)])
        if env.physics.reached():
            return k
        if time_step.last():
            return None
    return None
