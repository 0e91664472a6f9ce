"""The project's own tasks, run like dm-control's suite (`worldplan run DOMAIN TASK`):
section 3's arm and rolling ball (on the table, or circling in a bowl), and section 4's pole
with the paper's failure signal."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from worldplan.sims import arm_ball, pole

POLE_TIME_LIMIT = 200.0
"""Seconds of a pole episode: 20,000 control steps of 0.01 s, the paper's success."""

ARM_BALL_STEPS = round(arm_ball.TIME_LIMIT / arm_ball.CONTROL_TIMESTEP)
"""Control steps of an arm-ball episode that runs to its limit, in either setting."""

TASKS: dict[tuple[str, str], tuple[Callable[[int], Any], int]] = {
    ("arm_ball", "reach"): (arm_ball.load, ARM_BALL_STEPS),
    ("arm_ball", "bowl"): (lambda seed: arm_ball.load(seed, setting="bowl"), ARM_BALL_STEPS),
    ("pole", "balance"): (
        lambda seed: pole.load(seed, time_limit=POLE_TIME_LIMIT),
        round(POLE_TIME_LIMIT / 0.01),
    ),
}
"""(domain, task) -> (load(seed), control steps in an episode that runs to its limit)."""


def load(domain: str, task: str, seed: int) -> Any:
    """One of TASKS, seeded, with its episode length as `episode_steps`."""
    make, steps = TASKS[(domain, task)]
    env = make(seed)
    env.episode_steps = steps
    return env
