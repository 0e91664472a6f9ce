"""Receding-horizon control (section 2.2): plan, execute the first action, shift, plan again."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from worldplan.models import validation as check
from worldplan.models.planner import Planner, PlanResult


class RecedingHorizon:
    """Turns a planner into a controller that warm-starts each plan from the previous one."""

    def __init__(
        self,
        planner: Planner,
        exploration_noise: float = 0.0,
        seed: int = 0,
        train_experience: bool = True,
        critic: Callable[[], tuple[NDArray, ...] | None] | None = None,
    ) -> None:
        self.planner = planner
        self.critic = critic
        """The experience network's value-term inputs at each step (None: none)."""
        self.exploration_noise = check.finite_float("exploration_noise", exploration_noise, low=0.0)
        self.train_experience = train_experience
        self.rng = np.random.default_rng(seed)
        self.next_plan: NDArray[np.float64] | None = None

    def reset(self) -> None:
        """Forget the previous plan: the next one starts from the planner's default."""
        self.next_plan = None

    def act(
        self, state: ArrayLike, context: ArrayLike | None = None, explore: bool = True
    ) -> tuple[NDArray[np.float64], PlanResult]:
        """Plan from `state` and return the action to execute, with the plan behind it.

        The executed action is the plan's first, disturbed by Gaussian noise of standard
        deviation `exploration_noise` (footnote 1) and clipped to the bounds. The experience
        network, if any, learns the optimised first action. Without `explore` (a frozen
        agent's evaluation), neither: the plan's first action, and nothing learned.
        """
        planner = self.planner
        result = planner.plan(state, context, self.next_plan)
        first = result.actions[0]
        experience = planner.experience
        if experience is not None and self.train_experience and explore:
            c0 = np.zeros(0) if context is None else np.asarray(context, dtype=np.float64)
            critic = None if self.critic is None else self.critic()
            experience.train(np.asarray(state, dtype=np.float64), c0, first, critic)
        self.next_plan = self.shifted(result)
        action = first
        if self.exploration_noise > 0 and explore:
            action = first + self.rng.normal(0.0, self.exploration_noise, first.shape)
        return np.clip(action, planner.low, planner.high), result

    def shifted(self, result: PlanResult) -> NDArray[np.float64]:
        """The previous plan shifted by one stage, with the experience network's action for
        the last predicted state appended (else the last action repeated)."""
        experience = self.planner.experience
        if experience is not None and experience.ready:
            appended = experience.propose_action(result.states[-1], result.contexts[-1])
        else:
            appended = result.actions[-1]
        shifted = np.vstack([result.actions[1:], appended[None, :]])
        return np.clip(shifted, self.planner.low, self.planner.high)
