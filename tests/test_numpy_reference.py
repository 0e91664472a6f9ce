"""The benchmark's numpy reference computes the same plans as the CasADi planner."""

from __future__ import annotations

import numpy as np

from worldplan.bench.numpy_planner import NumpyPlanner
from worldplan.models import ModelConfig, Objective, Planner, PlannerConfig, StateTerm, WorldModel


def test_numpy_reference_matches_the_casadi_planner():
    model = WorldModel(ModelConfig(state_dim=3, action_dim=2, hidden_sizes=(8, 6), seed=4))
    rng = np.random.default_rng(0)
    model.theta[:] = rng.normal(0, 0.5, model.theta.size)
    states = rng.normal(size=(50, 3))
    model.normalizers["s"].observe(states)
    model.normalizers["y"].observe(0.1 * states)
    model.invalidate_norm()
    objective = Objective(stage_weight_base=1.3, terms=(StateTerm((1.0, 0.0, -1.0), weight=0.3),))
    planner = Planner(
        model, PlannerConfig(horizon=5, iterations=7, step_rule="fixed", jit=False), objective
    )
    reference = NumpyPlanner(planner)
    x0 = rng.normal(size=3)
    ours = planner.plan(x0)
    plan, trace = reference.plan(x0, np.zeros((5, 2)))
    np.testing.assert_allclose(trace, ours.energies, rtol=1e-10)
    np.testing.assert_allclose(plan, ours.actions, atol=1e-10)
