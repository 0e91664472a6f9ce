"""Compiled kernels compute what the interpreted graphs compute, and planning never waits."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from models import ModelConfig, Planner, PlannerConfig, WorldModel

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


def test_compiled_planner_matches_the_interpreted_one(monkeypatch, tmp_path):
    monkeypatch.setenv("WORLDPLAN_JIT", "1")
    monkeypatch.setenv("WORLDPLAN_CACHE_DIR", str(tmp_path))
    model = WorldModel(ModelConfig(state_dim=3, action_dim=1, hidden_sizes=(8,), jit=False))
    config = PlannerConfig(horizon=3, iterations=5, tolerance=1e-300)  # the stepwise kernel
    compiled = Planner(model, config)
    interpreted = Planner(
        model, PlannerConfig(horizon=3, iterations=5, tolerance=1e-300, jit=False)
    )
    state = np.array([0.3, -0.2, 0.1])
    first = compiled.plan(state)  # answers at once, before the compiler is done
    assert compiled.wait_compiled(timeout=120)
    assert any(tmp_path.glob("descent_reverse-*.so")), "the build is cached on disk"
    again, reference = compiled.plan(state), interpreted.plan(state)
    np.testing.assert_allclose(again.actions, reference.actions, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(again.energies, reference.energies, rtol=1e-12)
    np.testing.assert_allclose(first.actions, reference.actions, rtol=1e-12, atol=1e-14)
