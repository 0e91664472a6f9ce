"""The experience network (section 2.3) shortens planning as it learns."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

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
from worldplan.models.value import ValueConfig, ValueFunction, stage_energy_function

OBJECTIVE = Objective(terms=(StateTerm((0.0, 1.0), weight=0.5),))
MAX_TERMS = 2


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


@pytest.mark.parametrize("experience_start", [False, True])
def test_experience_start_begins_from_the_lower_energy_of_the_given_and_proposed_plans(
    experience_start,
):
    model, planner, experience = _setup()
    config = replace(planner.config, iterations=0, experience_start=experience_start)
    planner = Planner(model, config, OBJECTIVE, experience)
    state = np.array([0.3, -0.2])
    for _ in range(50):
        experience.train(state, np.zeros(0), np.array([0.7]))
    proposed = planner.default_plan(state)
    starts = {"proposed": proposed, "zeros": np.zeros((4, 1)), "far": np.full((4, 1), 3.0)}
    energy = {name: planner.energy_and_gradient(state, plan)[0] for name, plan in starts.items()}
    assert energy["zeros"] < energy["proposed"] < energy["far"]  # one start better, one worse
    kept = planner.plan(state, initial_plan=np.zeros((4, 1)))
    np.testing.assert_array_equal(kept.initial_plan, np.zeros((4, 1)))
    replaced = planner.plan(state, initial_plan=np.full((4, 1), 3.0))
    expected = proposed if experience_start else np.full((4, 1), 3.0)
    np.testing.assert_array_equal(replaced.initial_plan, expected)
    assert replaced.energy == pytest.approx(energy["proposed" if experience_start else "far"])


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


def _with_value_term(value_weight: float, steps: int = 1):
    """An experience network learning from the linear model and a random J through `steps`
    copies, its value term's inputs, and a batch of states."""
    model, _, _ = _setup()
    config = ExperienceConfig(
        hidden_sizes=(6,),
        batch_size=4,
        value_weight=value_weight,
        value_steps=steps,
        seed=1,
        jit=False,
    )
    experience = ExperienceNetwork(config, 2, 0, np.array([-3.0]), np.array([3.0]))
    value = ValueFunction(ValueConfig(hidden_sizes=(5,), seed=2, jit=False), state_dim=2)
    experience.learn_from_value(model.graph, value.graph, MAX_TERMS)
    stage = OBJECTIVE.stage_arrays(2, 1, MAX_TERMS)
    mean, std = np.array([0.1, -0.2]), np.array([1.5, 0.7])
    critic = (model.theta, model.norm_vector(), value.phi, mean, std, *stage, np.array(0.9))
    states = np.random.default_rng(4).normal(size=(2, 4))
    return model, value, experience, critic, states


@pytest.mark.parametrize("steps", [1, 3])
def test_the_value_term_is_the_policys_cost_to_go_and_its_gradient_central_differences(steps):
    """The mean over the batch of (1 - gamma) sum_k gamma^k c(s_k+1) + gamma^K net(s_K),
    the network acting through K copies of the model; its gradient against central
    differences."""
    model, value, experience, critic, states = _with_value_term(1.0, steps)
    stage, gamma = critic[5:11], 0.9
    norm, bounds = experience._norm_vector(), experience._bounds_vector()
    loss, grad = (
        x.copy() for x in experience._critic(experience.phi, norm, bounds, states, *critic)
    )
    energy = stage_energy_function(2, 1, MAX_TERMS)
    backups = []
    for s in states.T:
        backup = 0.0
        for k in range(steps):
            action = experience.propose_action(s, np.zeros(0))
            s, r, _ = model.graph.step(s, action, ca.DM(0, 1), model.theta, model.norm_vector())
            s = np.array(s).ravel()
            backup += gamma**k * (1 - gamma) * float(energy(s, r, *stage))
        net = value.graph.value(s, value.phi, critic[3], critic[4])
        backups.append(backup + gamma**steps * float(net))
    assert loss.item() == pytest.approx(np.mean(backups), rel=1e-12)

    def at(phi):
        return experience._critic(phi, norm, bounds, states, *critic)[0].item()

    h, phi = 1e-6, experience.phi
    central = [(at(phi + h * e) - at(phi - h * e)) / (2 * h) for e in np.eye(phi.size)]
    np.testing.assert_allclose(np.ravel(grad), central, rtol=1e-5, atol=1e-9)


def test_the_value_term_moves_the_proposals_to_lower_backups():
    """From the same start, on the same pairs, the network that also descends the value
    term ends with a lower backup on the pairs' states than the one that imitates alone."""
    ends = {}
    for weight in (0.0, 10.0):
        _, _, experience, critic, states = _with_value_term(weight)
        for k in range(200):
            s = states[:, k % 4]
            experience.train(s, np.zeros(0), np.array([0.0]), critic if weight else None)
        norm, bounds = experience._norm_vector(), experience._bounds_vector()
        (end, _) = experience._critic(experience.phi, norm, bounds, states, *critic)
        ends[weight] = end.item()
    assert ends[10.0] < ends[0.0]
