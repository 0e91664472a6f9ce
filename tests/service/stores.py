"""Helpers of the store's tests: registries on a real store, and an agent driven through a
damped point mass."""

from __future__ import annotations

import numpy as np

from worldplan.service.registry import DurableRegistry
from worldplan.service.schemas import AgentCreate
from worldplan.service.store import PostgresStore, SqliteStore


def build(request: dict):
    return AgentCreate.model_validate(request).to_core(jit=False)


def opened(where):
    return PostgresStore(where) if isinstance(where, str) else SqliteStore(where)


def registry(where, every=1000) -> DurableRegistry:
    durable = DurableRegistry(8, lambda: opened(where), build, snapshot_every=every)
    durable.open()
    return durable


def kept_ids(durable: DurableRegistry) -> list[str]:
    """Every agent the registry keeps, in memory or in the store alone."""
    return [agent.id for agent in durable.all()] + [row[0] for row in durable.unloaded()]


REQUEST = AgentCreate.model_validate(
    {"state_dim": 2, "action_dim": 1, "seed": 3, "planner": {"horizon": 6}}
).model_dump()


def drive(
    agent, steps: int, start: int = 0, episode: int = 40, evaluate: bool = False
) -> list[list[float]]:
    """A damped point mass, stepped through the agent in episodes cut by a time limit after
    `episode` steps (`evaluate`: as the frozen agent); the actions it answered."""
    rng = np.random.default_rng(start)
    state, reinforcement, actions = rng.normal(size=2), None, []
    for t in range(steps):
        cut = t % episode == episode - 1
        with agent.lock:
            result = agent.step(state.tolist(), reinforcement, False, cut, None, evaluate)
        if result is None:
            state, reinforcement = rng.normal(size=2), None
            continue
        action = result.action
        actions.append(action.tolist())
        state = np.array([state[0] + 0.1 * state[1], 0.9 * state[1] + 0.1 * action[0]])
        reinforcement = [float(np.exp(-(state[0] ** 2)))]
    return actions


def same(a, b) -> None:
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    for key in sa:
        if key == "stats":  # last_plan_ms is a timing
            continue
        assert np.array_equal(sa[key], sb[key]), key
