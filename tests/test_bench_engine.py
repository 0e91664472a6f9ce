"""The engine benchmark's yardstick for the cost-to-go: one descent step's instructions, and
the ratios of the plan with it against the plan without it."""

from __future__ import annotations

import numpy as np
import pytest

from worldplan.bench import engine
from worldplan.models import networks


def test_the_value_term_adds_instructions_to_a_descent_step_and_the_table_divides():
    case = engine.Case("tiny", 3, 1, 8, 3, 2, 0)
    model = engine.trained_looking_model(case)
    plain = engine._step_instructions(engine._planner(model, case, jit=False))
    closed = engine._step_instructions(engine._planner(model, case, value=True, jit=False))
    assert 0 < plain < closed
    assert engine._step_instructions(engine._planner(model, case, solver="ipopt")) is None

    def row(variant: str, p50: float, n: int | None = None) -> dict:
        return {"case": "tiny", "variant": variant, "p50_us": p50, "step_instructions": n}

    rows = [
        row("reverse", 40.0, plain),
        row("reverse, kernel only", 20.0),
        row("reverse, cost-to-go", 50.0, closed),
        row("reverse, cost-to-go, kernel only", 26.0),
    ]
    (table,) = engine.value_table(rows)
    assert table["plan_ratio"] == 1.25 and table["kernel_ratio"] == 1.3
    assert table["instruction_ratio"] == closed / plain


def test_the_width_table_grows_with_j_and_its_default_width_is_the_value_row():
    case = engine.Case("tiny", 3, 1, 8, 3, 2, 0)
    rows = engine.value_width_table(case)
    assert [r["value_hidden"] for r in rows] == list(engine.VALUE_WIDTHS)
    counts = [r["step_instructions"] for r in rows]
    assert counts == sorted(counts) and len(set(counts)) == len(counts)
    model = engine.trained_looking_model(case)
    plain = engine._step_instructions(engine._planner(model, case, jit=False))
    default = engine._step_instructions(engine._planner(model, case, value=True, jit=False))
    (row,) = [r for r in rows if (r["value_hidden"],) == engine.ValueConfig().hidden_sizes]
    assert row["plain_instructions"] == plain and row["step_instructions"] == default
    assert row["instruction_ratio"] == default / plain


def test_the_kernel_of_before_plans_as_today_to_rounding_and_leaves_today_s_graphs(
    monkeypatch, tmp_path
):
    monkeypatch.setenv("WORLDPLAN_CACHE_DIR", str(tmp_path))
    case = engine.Case("tiny", 3, 1, 8, 3, 2, 0)
    reverse = engine._planner(engine.trained_looking_model(case), case, jit=False)
    state = np.array([0.3, -0.2, 0.1])
    reverse.plan(state)
    before = engine._contracted(case, reverse, state)
    today = reverse.solver.kernel
    today.trigger()
    before.trigger()
    assert before.function.name() == today.function.name()
    assert before.function.class_name() == "External"
    for ours, theirs in zip(today.outputs, before.outputs, strict=True):
        np.testing.assert_allclose(ours, theirs, rtol=1e-9, atol=1e-12)
    assert networks.ACTIVATIONS["tanh"].function is networks.tanh
    again = engine._planner(engine.trained_looking_model(case), case, jit=False)
    assert again.chain is reverse.chain  # today's shared graphs are found again

    rows = [
        {"case": "tiny", "variant": "reverse, kernel only", "p50_us": 21.0},
        {"case": "tiny", "variant": engine.BEFORE, "p50_us": 20.0},
    ]
    assert engine.bitwise_table(rows)[0]["ratio"] == 21.0 / 20.0


def test_the_learning_table_is_per_update_and_against_the_jax_peer():
    seconds = {
        "world model": [4e-4, 4e-4],
        "world model, kernel only": [2e-4],
        "world model, jax": [1e-4],
        "cost-to-go + novelty": [8e-3],
    }
    times = {("training", label): values for label, values in seconds.items()}
    times[("scaling", "4")] = [1.0]
    rows = {row["learning"]: row for row in engine.learning_table(times)}
    assert rows.keys() == seconds.keys()
    assert rows["world model"]["per_update_p50_us"] == 400.0 / engine.UPDATES
    assert rows["world model"]["time_vs_jax_p50"] == 4.0
    assert rows["world model, kernel only"]["time_vs_jax_p50"] == 2.0
    assert "time_vs_jax_p50" not in rows["world model, jax"]
    assert "time_vs_jax_p50" not in rows["cost-to-go + novelty"]


@pytest.mark.slow
def test_the_jax_peers_of_learning_agree_with_ours():
    pytest.importorskip("jax")

    case = engine.Case("tiny", 3, 1, 8, 3, 2, 0)
    model = engine.trained_looking_model(case)
    rng = np.random.default_rng(4)
    states = rng.normal(size=(201, 3))
    actions, rewards = rng.uniform(-1, 1, (200, 1)), rng.random((200, 1))
    starts = model.record(states[:-1], actions, states[1:], rewards)
    value = engine.ValueFunction(engine.ValueConfig(hidden_sizes=(8,), jit=False), 3)
    norm_s = tuple(model.graph.split_norm(model.norm_vector())[:2])
    stage = engine._objective(3).stage_arrays(3, 1, 2)
    timed = engine._jax_learning_peers(model, starts[-4:], value, norm_s, stage)  # asserts
    assert len(timed) == 2
    with pytest.raises(AssertionError, match="disagrees"):
        engine._agree("J", value.phi + 1e-6, value.phi)
