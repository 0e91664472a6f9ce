"""`worldplan bench plans` measures every solver against IPOPT on the same states."""

from __future__ import annotations

import numpy as np
import pytest
from tqdm import tqdm

from tests.conftest import random_model
from worldplan.bench import plans


@pytest.mark.slow
def test_every_solver_is_measured_against_the_reference(monkeypatch):
    monkeypatch.setattr(plans, "ROUNDS", 1)
    monkeypatch.setattr(plans, "HORIZON", 3)
    model = random_model("mlp", seed=2)
    states = np.random.default_rng(0).normal(size=(4, 3))
    task = plans.Task("random", model, states, action_dim=2)
    with tqdm(disable=True) as progress:
        rows = plans.measure(task, plans._planners(task), progress)
    by_solver = {row["solver"]: row for row in rows}
    assert set(plans.SOLVERS) <= set(by_solver)  # and the JAX peers, where installed
    assert by_solver["ipopt (reference)"]["median_gap_vs_ipopt"] == 0.0
    assert by_solver["cem 500 x 5"]["time_vs_cem"] == pytest.approx(1.0)
    for row in rows:
        assert row["median_gap_vs_best"] >= 0.0, row
        assert row["p50_ms"] > 0
