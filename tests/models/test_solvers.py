"""Every solver behind the seam: bounds, seeds, never worse than the warm start, and the
closed-form optimum of a convex quadratic case."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import random_model
from tests.models.known_plans import OBJECTIVE, least_squares_plan
from worldplan.models import Planner, PlannerConfig
from worldplan.models.solvers import SOLVERS

# Settings that let each solver converge on the 4-action convex case (not the defaults).
CONVERGED = {
    "gradient": {"iterations": 300},
    "ipopt": {"iterations": 100},
    "cem": {"samples": 1000, "sampling_iterations": 40, "elites": 50},
    "mppi": {"samples": 1000, "sampling_iterations": 60, "initial_std": 0.01, "temperature": 0.1},
    "cem+gradient": {"iterations": 300},
    "mppi+gradient": {"iterations": 300},
}
SAMPLING = ("cem", "mppi", "cem+gradient", "mppi+gradient")


def _planner(model, solver: str, **settings) -> Planner:
    config = PlannerConfig(horizon=4, solver=solver, jit=False, **settings)
    return Planner(model, config, OBJECTIVE)


def test_every_solver_is_tested():
    assert set(CONVERGED) == set(SOLVERS)


@pytest.mark.parametrize("solver", sorted(SOLVERS))
def test_every_solver_reaches_the_closed_form_optimum(double_integrator, solver):
    state = np.array([0.3, -0.2])
    optimum, best_energy = least_squares_plan(double_integrator, state)
    config = {"action_low": -10.0, "action_high": 10.0, **CONVERGED[solver]}
    result = _planner(double_integrator, solver, **config).plan(state)
    assert result.energy == pytest.approx(best_energy, rel=1e-3, abs=1e-9)
    # MPPI's noise never shrinks: along the flattest direction of this energy a plan 3e-3
    # off costs 1e-6 of energy, below what its weights can tell apart.
    np.testing.assert_allclose(result.actions, optimum, atol=5e-3 if solver == "mppi" else 1e-3)


@pytest.mark.parametrize("solver", sorted(SOLVERS))
def test_every_solver_respects_the_bounds_and_never_worsens_the_warm_start(solver):
    model = random_model("mlp", seed=3)
    low, high = (-0.3, -0.5), (0.2, 0.4)
    planner = Planner(
        model,
        PlannerConfig(horizon=5, solver=solver, action_low=low, action_high=high, jit=False),
    )
    rng = np.random.default_rng(0)
    for _ in range(5):
        state = rng.normal(size=3)
        warm = rng.uniform(low, high, (5, 2))
        result = planner.plan(state, initial_plan=warm)
        assert np.all(result.actions >= np.array(low) - 1e-12)
        assert np.all(result.actions <= np.array(high) + 1e-12)
        start, _ = planner.energy_and_gradient(state, warm)
        assert result.energy <= start + 1e-12
        energy, _ = planner.energy_and_gradient(state, result.actions)
        assert result.energy == pytest.approx(energy, rel=1e-9)


@pytest.mark.parametrize("solver", SAMPLING)
def test_sampling_solvers_reproduce_from_the_seed(solver):
    model = random_model("mlp", seed=1)
    state = np.array([0.1, -0.4, 0.7])

    def plans(seed: int) -> list[np.ndarray]:
        config = PlannerConfig(horizon=3, solver=solver, seed=seed, samples=32, jit=False)
        planner = Planner(model, config)
        return [planner.plan(state).actions for _ in range(2)]

    first, again, other = plans(5), plans(5), plans(6)
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(first[0], other[0])


def test_the_adam_rule_descends_where_the_paper_step_barely_moves():
    # Gradients of order 1e-2: the paper's eta = 0.05 moves the plan by about 1e-3 per step.
    model = random_model("mlp", seed=2)
    model.theta *= 0.1
    state = np.array([0.5, -0.5, 0.2])
    ipopt = Planner(model, PlannerConfig(horizon=4, solver="ipopt", iterations=200, jit=False))
    best = ipopt.plan(state, initial_plan=np.zeros((4, 2))).energy
    adam = Planner(model, PlannerConfig(horizon=4, jit=False)).plan(state)
    fixed = Planner(model, PlannerConfig(horizon=4, step_rule="fixed", jit=False)).plan(state)
    start = adam.energies[0]
    assert start - adam.energy > 0.9 * (start - best)
    assert start - fixed.energy < 0.5 * (start - best)


def test_fused_and_stepwise_adam_give_the_same_plan():
    model = random_model("mlp", seed=4)
    state = np.array([0.2, 0.1, -0.3])
    fused = Planner(model, PlannerConfig(horizon=4, jit=False))
    stepwise = Planner(model, PlannerConfig(horizon=4, tolerance=1e-300, jit=False))
    assert fused.solver.fused and not stepwise.solver.fused
    a, b = fused.plan(state), stepwise.plan(state)
    np.testing.assert_allclose(a.energies, b.energies, rtol=1e-12)
    np.testing.assert_allclose(a.actions, b.actions, rtol=1e-12)
    np.testing.assert_allclose(a.states, b.states, rtol=1e-12)


@pytest.mark.parametrize(
    ("solver", "settings"),
    [
        ("gradient", {"iterations": 1000, "tolerance": 1e-300}),  # the stepwise descent
        ("cem", {"sampling_iterations": 50}),
        ("mppi", {"sampling_iterations": 50}),
        ("cem+gradient", {"sampling_iterations": 50}),
        ("mppi+gradient", {"sampling_iterations": 50}),
    ],
    ids=["stepwise-descent", "cem", "mppi", "cem+gradient", "mppi+gradient"],
)
def test_a_plan_past_its_time_limit_answers_its_best_so_far(solver, settings):
    model = random_model("mlp", seed=3)
    state = np.array([0.2, -0.1, 0.4])
    config = PlannerConfig(horizon=5, solver=solver, jit=False, time_limit=1e-3, **settings)
    result = Planner(model, config).plan(state)
    assert result.status == "time_limit"
    limit = settings.get("iterations", settings.get("sampling_iterations"))
    assert 1 <= result.iterations < limit
    assert result.energy <= result.energies[0] + 1e-12
    energy, _ = Planner(model, config).energy_and_gradient(state, result.actions)
    assert result.energy == pytest.approx(energy, rel=1e-9)
