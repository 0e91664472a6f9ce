"""`worldplan bench step-time`: every case is an agent the cap admits, and the near-cap agents
are built and stepped (on the interpreted graph) with finite answers; the times themselves
are the benchmark's to report, not a test's."""

from __future__ import annotations

import math

import pytest

from worldplan.bench import step_time
from worldplan.service.schemas import AgentCreate
from worldplan.service.step_time import MAX_STEP_SECONDS


@pytest.mark.parametrize("name", sorted(step_time.CASES))
def test_every_case_is_admitted_and_the_near_cap_ones_are_near_it(name):
    request = AgentCreate(**step_time.CASES[name])
    core = request.to_core(jit=False)
    predicted = request.step_time(core.model.architecture, core.planner).total
    assert predicted <= MAX_STEP_SECONDS
    if name.startswith("near the cap"):
        assert predicted >= 0.7 * MAX_STEP_SECONDS


@pytest.mark.slow
def test_the_largest_case_is_built_and_steps_in_a_child_process():
    result = step_time.measure(step_time.CASES["near the cap: hidden 256 x 256, N 12"])
    assert math.isfinite(result["step_p50_s"]) and result["step_p50_s"] > 0
    assert result["peak_mb"] > 0 and result["created_s"] > 0
    assert result["finite"]  # every plan's energies and actions
