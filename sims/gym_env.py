"""Any Gymnasium environment as a dm_env environment, so that the runner drives it as it
drives a dm-control task: `worldplan run gym:Pendulum-v1 --reward-range=-16.3,0`.

Gymnasium's API (`reset(seed=)` -> (observation, info); `step` -> (observation, reward,
terminated, truncated, info)) maps onto dm_env's time steps: a terminated episode ends with
discount 0 (`dm_env.termination`), a truncated one (the time limit) with discount 1
(`dm_env.truncation`), which the runner passes on as the step's `terminal` and `truncated`
flags. Observations are flattened by `gymnasium.spaces.flatten` (Box, Dict, Tuple, ...); the
actions must be a bounded Box, whose bounds become the agent's. Gymnasium does not declare a
reward's range (it dropped `Env.reward_range` in 1.0), so the runner's `reward_range` scales
the reward into the service's [0, 1].
"""

from __future__ import annotations

from typing import Any

import dm_env
import numpy as np
from dm_env import specs

PREFIX = "gym:"
"""`worldplan run gym:ENV_ID` names a registered Gymnasium environment."""


class GymEnvironment(dm_env.Environment):
    """A Gymnasium environment behind dm_env's interface; `seed` seeds its first reset (its
    own generator carries on from there, as Gymnasium intends)."""

    def __init__(self, env: Any, seed: int = 0) -> None:
        import gymnasium

        self._gym, self._env, self._seed = gymnasium, env, seed
        space = env.action_space
        if not isinstance(space, gymnasium.spaces.Box):
            raise ValueError(f"action_space: {space} is not a Box (continuous actions)")
        low, high = np.ravel(space.low).astype(float), np.ravel(space.high).astype(float)
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            raise ValueError(f"action_space: {space} is unbounded; the planner needs bounds")
        self._action = specs.BoundedArray(low.shape, float, low, high, name="action")
        self._observation = {
            "observation": specs.Array(
                (gymnasium.spaces.flatdim(env.observation_space),), float, name="observation"
            )
        }
        self._needs_reset = True
        spec = getattr(env, "spec", None)
        self.episode_steps: int | None = getattr(spec, "max_episode_steps", None)
        """The time limit Gymnasium registered for the environment, if any."""

    @classmethod
    def make(cls, env_id: str, seed: int = 0) -> GymEnvironment:
        """`gymnasium.make(env_id)`, with a one-line error for an unknown id."""
        import gymnasium

        try:
            env = gymnasium.make(env_id)
        except gymnasium.error.Error as exc:
            raise ValueError(f"{PREFIX}{env_id}: {exc}") from None
        return cls(env, seed)

    def _observed(self, observation: Any) -> dict[str, np.ndarray]:
        flat = self._gym.spaces.flatten(self._env.observation_space, observation)
        return {"observation": np.asarray(flat, dtype=float)}

    def reset(self) -> dm_env.TimeStep:
        seed, self._seed = self._seed, None
        observation, _ = self._env.reset(seed=seed)
        self._needs_reset = False
        return dm_env.restart(self._observed(observation))

    def step(self, action: Any) -> dm_env.TimeStep:
        if self._needs_reset:
            return self.reset()
        shape = self._env.action_space.shape
        observation, reward, terminated, truncated, _ = self._env.step(
            np.asarray(action, dtype=self._env.action_space.dtype).reshape(shape)
        )
        observed, reward = self._observed(observation), float(reward)
        self._needs_reset = terminated or truncated
        if terminated:
            return dm_env.termination(reward, observed)
        if truncated:
            return dm_env.truncation(reward, observed)
        return dm_env.transition(reward, observed)

    def action_spec(self) -> specs.BoundedArray:
        return self._action

    def observation_spec(self) -> dict[str, specs.Array]:
        return self._observation

    def close(self) -> None:
        self._env.close()
