"""Section 4's pole balancing as a dm-control task: cartpole balance with the paper's failure
signal.

`load(seed)` is dm-control's cartpole balance (the same physics, start states and random
stream) whose reward is the paper's binary reinforcement, 1 while the pole stays within 12
degrees of upright and the cart short of the end of its rail, and 0 at a failure, which ends
the episode as a terminal step (discount 0). There is no time limit unless one is given.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

os.environ.setdefault("MUJOCO_GL", "disable")

from dm_control.rl import control  # noqa: E402
from dm_control.suite import cartpole  # noqa: E402

FAILURE_ANGLE = math.radians(12.0)
"""The pole has fallen beyond this angle from upright."""
RAIL_END = 1.75
"""|cart position| at which the cart has reached the end of its rail (joint limit 1.8)."""


def failure(physics: Any) -> str | None:
    """The paper's failure signal: "rail" with the cart at the end of its rail, "lean" with
    the pole beyond 12 degrees from upright, None while neither."""
    if abs(float(physics.cart_position())) >= RAIL_END:
        return "rail"
    cosine = float(np.clip(physics.pole_angle_cosine()[0], -1.0, 1.0))
    return "lean" if math.acos(cosine) > FAILURE_ANGLE else None


def failed(physics: Any) -> bool:
    """Whether the trial has failed (either way)."""
    return failure(physics) is not None


class PoleBalancing(cartpole.Balance):
    """Cartpole balance with the paper's binary reinforcement and failure as termination."""

    def __init__(self, random: Any = None) -> None:
        super().__init__(swing_up=False, sparse=False, random=random)

    def get_reward(self, physics: Any) -> float:
        return 0.0 if failed(physics) else 1.0

    def get_termination(self, physics: Any) -> float | None:
        return 0.0 if failed(physics) else None


def load(seed: int, time_limit: float = float("inf")) -> control.Environment:
    """The task as `suite.load("cartpole", "balance", ...)` builds balance, from `seed`."""
    physics = cartpole.Physics.from_xml_string(*cartpole.get_model_and_assets())
    return control.Environment(physics, PoleBalancing(random=seed), time_limit=time_limit)
