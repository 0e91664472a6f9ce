"""The experience network (section 2.3) shortens planning as it learns."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from tests.conftest import linear_model
from worldplan.models import (
    ExperienceConfig,
    ExperienceNetwork,
    Objective,
    Planner,
    PlannerConfig,
    RecedingHorizon,
    StateTerm,
)

OBJECTIVE = Objective(terms=(StateTerm((0.0, 1.0), weight=0.5),))


def _setup():
    dt = 0.5
    model = linear_model(
        np.array([[1.0, dt], [0.0, 1.0]]),
        np.array([[0.5 * dt**2], [dt]]),
        np.array([[1.0, dt]]),
        np.array([[0.5 * dt**2]]),
    )
    config = PlannerConfig(
        horizon=4,
        iterations=300,
        step_rule="fixed",
        step_size=0.5,
        min_improvement=1e-4,
        action_low=-3.0,
        action_high=3.0,
        jit=False,
    )
    experience = ExperienceNetwork(
        ExperienceConfig(hidden_sizes=(16,), learning_rate=1e-2, min_samples=1, seed=0, jit=False),
        state_dim=2,
        context_dim=0,
        action_low=config.bounds(1)[0],
        action_high=config.bounds(1)[1],
    )
    return model, Planner(model, config, OBJECTIVE, experience), experience


def test_trained_experience_network_shortens_planning():
    model, planner, experience = _setup()
    rng = np.random.default_rng(0)
    probes = rng.uniform(-1, 1, (10, 2))
    before = [planner.plan(s, initial_plan=np.zeros((4, 1))).iterations for s in probes]

    controller = RecedingHorizon(planner)
    for _ in range(60):  # short episodes from random states; each plan trains the network
        controller.reset()
        state = rng.uniform(-1, 1, 2)
        for _ in range(5):
            action, _ = controller.act(state)
            state = model.predict(state, action).next_state
    after = [planner.plan(s).iterations for s in probes]
    assert experience.samples == 300
    assert np.mean(after) < 0.5 * np.mean(before)
    for s in probes[:3]:  # and the plans it starts from reach the same energy
        warm, cold = planner.plan(s), planner.plan(s, initial_plan=np.zeros((4, 1)))
        assert warm.energy <= cold.energy * 1.05


def test_experience_proposes_a_whole_plan_through_the_model_chain():
    model, planner, experience = _setup()
    for _ in range(50):
        experience.train(np.array([0.0, 0.0]), np.zeros(0), np.array([0.7]))
    plan = planner.default_plan(np.zeros(2))
    assert plan.shape == (4, 1)
    assert abs(plan[0, 0] - 0.7) < 0.1
    assert np.all(plan >= -3.0) and np.all(plan <= 3.0)


def test_the_batched_proposals_are_the_one_state_proposals_side_by_side():
    _, _, experience = _setup()
    rng = np.random.default_rng(4)
    for _ in range(5):
        experience.train(rng.normal(size=2), np.zeros(0), rng.uniform(-3, 3, size=1))
    states = rng.normal(size=(2, 7))
    one_by_one = [experience.propose_action(s, np.zeros(0)) for s in states.T]
    proposer = experience.proposer()
    np.testing.assert_allclose(proposer(states), np.hstack(one_by_one)[None])
    experience.train(rng.normal(size=2), np.zeros(0), rng.uniform(-3, 3, size=1))
    np.testing.assert_array_equal(proposer(states), proposer(states))  # apart from learning
    assert not np.allclose(experience.proposer()(states), proposer(states))


def test_two_threads_proposing_at_once_get_what_each_would_alone():
    """A re-fit's thread and learning may propose at once: each thread has its own kernel."""
    _, _, experience = _setup()
    rng = np.random.default_rng(5)
    for _ in range(5):
        experience.train(rng.normal(size=2), np.zeros(0), rng.uniform(-3, 3, size=1))
    proposer = experience.proposer()
    batches = [rng.normal(size=(2, 64)) for _ in range(2)]
    alone = [proposer(states).copy() for states in batches]
    with ThreadPoolExecutor(2) as pool:
        answers = list(pool.map(lambda k: proposer(batches[k % 2]), range(400)))
    for k, answer in enumerate(answers):
        np.testing.assert_array_equal(answer, alone[k % 2])
