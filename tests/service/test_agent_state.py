"""An agent's whole state is serialisable: a restored agent continues exactly alike."""

from __future__ import annotations

import numpy as np
import pytest

from worldplan.models.agent import Agent
from worldplan.service.schemas import AgentCreate


def _agent(planner: dict | None = None) -> Agent:
    body = AgentCreate(
        state_dim=2,
        action_dim=1,
        seed=4,
        model={"kind": "elman", "window": 3, "smoothing_weight_decay": 0.5},
        planner={"exploration_noise": 0.1, **(planner or {})},
        experience={"enabled": True, "min_samples": 2},
        value={"min_transitions": 4},  # the cost-to-go is in the energy from step 5 on
    )
    return Agent("a", body.to_core(jit=False))


def _drive(agent: Agent, steps: int, seed: int) -> list[list[float]]:
    rng, actions = np.random.default_rng(seed), []
    for k in range(steps):
        result = agent.step(rng.uniform(-1, 1, 2).tolist(), None if k == 0 else [0.5], False)
        actions.append(result.action.tolist())
    return actions


@pytest.mark.parametrize(
    "planner", [{}, {"solver": "cem", "samples": 16}], ids=["descent", "cem-generator"]
)
@pytest.mark.slow
def test_a_restored_agent_continues_exactly_like_the_original(planner):
    original = _agent(planner)
    _drive(original, 12, seed=0)
    assert original.value.ready
    state = original.state_dict()
    restored = _agent(planner)
    restored.load_state_dict(state)
    assert restored.stats.steps == 12 and restored.previous is not None
    np.testing.assert_array_equal(restored.controller.next_plan, original.controller.next_plan)
    assert _drive(restored, 6, seed=1) == _drive(original, 6, seed=1)
    np.testing.assert_array_equal(restored.model.theta, original.model.theta)


@pytest.mark.parametrize(
    "model", [{"kind": "elman"}, {"observe_change": True}], ids=["elman", "observed-change"]
)
def test_a_frozen_agent_tracks_its_context_without_learning(model):
    body = AgentCreate(state_dim=2, action_dim=1, learning=False, model=model)
    agent = Agent("frozen", body.to_core(jit=False))
    weights = agent.model.theta.copy()
    for k in range(5):
        agent.step([0.1 * k, -0.2], None if k == 0 else [0.5], False)
    np.testing.assert_array_equal(agent.model.theta, weights)
    assert np.any(agent.model.context != 0)  # the context moved past the 4 transitions
    if body.model.observe_change:  # it ends with the last transition's state and its flag
        np.testing.assert_allclose(agent.model.context[-3:], [0.3, -0.2, 1.0])
    assert agent.model.transitions == 0 and agent.stats.transitions == 4
    agent.step([0.0, 0.0], [0.0], True)
    np.testing.assert_array_equal(agent.model.context, 0.0)
