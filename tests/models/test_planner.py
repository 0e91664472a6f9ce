"""Plan optimisation (section 2.2) on models whose optimal plan is known."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import linear_model
from tests.models.known_plans import HORIZON, OBJECTIVE, least_squares_plan
from worldplan.models import (
    Objective,
    Planner,
    PlannerConfig,
    RecedingHorizon,
)


def _config(**overrides) -> PlannerConfig:
    settings = {
        "horizon": HORIZON,
        "iterations": 400,
        "step_rule": "fixed",  # the paper's eta; the Adam rule has its own tests
        "step_size": 0.5,
        "action_low": -10.0,
        "action_high": 10.0,
        "jit": False,
    }
    settings.update(overrides)
    return PlannerConfig(**settings)


@pytest.mark.parametrize("gradient", ["reverse", "forward"])
def test_gradient_descent_reaches_the_closed_form_optimum(double_integrator, gradient):
    state = np.array([0.0, 0.0])
    optimum, best_energy = least_squares_plan(double_integrator, state)
    planner = Planner(double_integrator, _config(gradient=gradient, iterations=3000), OBJECTIVE)
    result = planner.plan(state)
    energies = np.array(result.energies)
    assert len(energies) == 3001
    assert np.all(np.diff(energies) <= 1e-12), "energy must decrease at every iteration"
    assert result.energy == pytest.approx(best_energy, rel=1e-6)
    np.testing.assert_allclose(result.actions, optimum, atol=1e-4)
    assert result.status == "max_iterations"


def test_ipopt_is_no_worse_than_gradient_descent_on_a_convex_case(double_integrator):
    state = np.array([0.2, -0.1])
    optimum, best_energy = least_squares_plan(double_integrator, state)
    descent = Planner(double_integrator, _config(iterations=20), OBJECTIVE).plan(state)
    ipopt = Planner(double_integrator, _config(solver="ipopt", iterations=100), OBJECTIVE).plan(
        state
    )
    assert ipopt.status == "Solve_Succeeded"
    assert ipopt.energy <= descent.energy + 1e-9
    assert ipopt.energy == pytest.approx(best_energy, rel=1e-6)
    np.testing.assert_allclose(ipopt.actions, optimum, atol=1e-4)


@pytest.mark.parametrize("solver", ["gradient", "ipopt"])
def test_plans_respect_the_action_bounds(double_integrator, solver):
    config = _config(solver=solver, action_low=-0.3, action_high=0.2, iterations=50)
    result = Planner(double_integrator, config, OBJECTIVE).plan(np.zeros(2))
    assert np.all(result.actions >= -0.3 - 1e-7) and np.all(result.actions <= 0.2 + 1e-7)
    assert np.isclose(result.actions.max(), 0.2, atol=1e-6), "the unconstrained optimum is larger"


def test_fused_and_stepwise_descent_give_the_same_plan(double_integrator):
    fused = Planner(double_integrator, _config(iterations=10), OBJECTIVE)
    stepwise = Planner(double_integrator, _config(iterations=10, tolerance=1e-300), OBJECTIVE)
    assert fused.solver.fused and not stepwise.solver.fused
    a, b = fused.plan(np.zeros(2)), stepwise.plan(np.zeros(2))
    np.testing.assert_allclose(a.energies, b.energies, rtol=1e-12)
    np.testing.assert_allclose(a.actions, b.actions, rtol=1e-12)
    np.testing.assert_allclose(a.states, b.states, rtol=1e-12)
    np.testing.assert_allclose(a.reinforcements, b.reinforcements, rtol=1e-12)


def test_tolerance_stops_early_and_reports_it(double_integrator):
    result = Planner(double_integrator, _config(iterations=5000, tolerance=1e-9), OBJECTIVE).plan(
        np.zeros(2)
    )
    assert result.status == "converged"
    assert result.iterations < 5000
    assert len(result.energies) == result.iterations + 1


def test_recorded_plans_show_the_refinement(double_integrator):
    result = Planner(double_integrator, _config(iterations=9, record_plans=True), OBJECTIVE).plan(
        np.zeros(2)
    )
    assert len(result.plans) == 10
    np.testing.assert_array_equal(result.plans[0], result.initial_plan)
    np.testing.assert_allclose(result.plans[-1], result.actions)


def test_a_diverging_step_size_returns_the_best_plan_and_says_so(double_integrator):
    result = Planner(double_integrator, _config(iterations=30, step_size=50.0), OBJECTIVE).plan(
        np.zeros(2)
    )
    assert result.status == "diverged"
    assert result.energy == min(result.energies)
    assert np.all(np.isfinite(result.actions))


def test_the_fused_descent_returns_the_lowest_energy_plan_and_its_rollout(double_integrator):
    # Just past the stable step size, from near the optimum: the energy falls for a few
    # steps, then the one unstable direction takes over.
    planner = Planner(
        double_integrator, _config(iterations=30, step_size=0.51, record_plans=True), OBJECTIVE
    )
    assert planner.solver.fused
    optimum, _ = least_squares_plan(double_integrator, np.zeros(2))
    result = planner.plan(np.zeros(2), initial_plan=optimum + [[0.0], [0.0], [0.0], [1.0]])
    lowest = int(np.argmin(result.energies))
    assert 0 < lowest < len(result.energies) - 1  # neither the first nor the last plan
    np.testing.assert_array_equal(result.actions, result.plans[lowest])
    assert result.energy == result.energies[lowest]
    rollout = Planner(double_integrator, _config(iterations=0), OBJECTIVE).plan(
        np.zeros(2), initial_plan=result.actions
    )
    np.testing.assert_allclose(result.states, rollout.states, rtol=1e-12)
    np.testing.assert_allclose(result.reinforcements, rollout.reinforcements, rtol=1e-12)


def test_the_objective_can_be_swapped_without_touching_the_model(double_integrator):
    planner = Planner(double_integrator, _config(iterations=200), OBJECTIVE)
    weights = double_integrator.theta.copy()
    up = planner.plan(np.zeros(2)).actions
    planner.objective = Objective(reinforcement_target=-1.0, terms=OBJECTIVE.terms)
    down = planner.plan(np.zeros(2)).actions
    np.testing.assert_array_equal(double_integrator.theta, weights)
    assert up[0, 0] > 0 > down[0, 0]
    np.testing.assert_allclose(up, -down, atol=1e-8)


def test_receding_horizon_shifts_the_previous_plan(double_integrator):
    planner = Planner(double_integrator, _config(iterations=0), OBJECTIVE)
    controller = RecedingHorizon(planner)
    first = np.array([[0.1], [0.2], [0.3], [0.4]])
    controller.next_plan = first
    action, result = controller.act(np.zeros(2))
    assert action[0] == pytest.approx(0.1)
    np.testing.assert_allclose(controller.next_plan, [[0.2], [0.3], [0.4], [0.4]])
    controller.reset()
    assert controller.next_plan is None


def test_exploration_noise_is_reproducible_from_the_seed(double_integrator):
    planner = Planner(double_integrator, _config(iterations=5), OBJECTIVE)
    actions = [
        [
            RecedingHorizon(planner, exploration_noise=0.1, seed=s).act(np.zeros(2))[0][0]
            for s in (1, 1, 2)
        ]
    ][0]
    assert actions[0] == actions[1] != actions[2]


def test_variable_horizon_looks_ahead_only_while_the_first_action_matters():
    # s' = 0.5 s + a, r = s': the first action moves the predictions by 1, 0.5, 0.25, 0.125.
    model = linear_model(np.array([[0.5]]), np.array([[1.0]]), np.array([[0.5]]), np.array([[1.0]]))
    planner = Planner(model, _config(iterations=5, variable_horizon=True), Objective())
    state = np.zeros(1)
    assert planner.plan(state).horizon == HORIZON  # no error estimate yet: full look-ahead
    for error, horizon in ((0.3, 2), (0.2, 3), (2.0, 1), (0.01, HORIZON)):
        model.reinforcement_error = error
        result = planner.plan(state)
        assert result.horizon == horizon, error
        np.testing.assert_array_equal(result.actions[horizon:], 0.0)  # no gradient there


@pytest.mark.parametrize(
    "trace, index",
    [
        ([3.0, 1.0, 2.0, 1.0], 1),  # the first of equals
        ([3.0, float("nan"), 2.0], 2),  # NaN never wins
        ([float("inf"), 5.0, 7.0], 1),  # nor does inf
        ([1e308, 5.0, 1e308], 1),  # finite energies whose sum overflows
        ([float("nan"), float("inf")], 0),  # nothing finite: the initial plan
    ],
)
def test_the_lowest_energy_plan_is_the_first_finite_minimum(trace, index):
    from worldplan.models.solvers.base import best_index

    assert best_index(trace, "max_iterations")[0] == index
