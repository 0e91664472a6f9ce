"""The engine benchmark's yardstick for the cost-to-go: one descent step's instructions, and
the ratios of the plan with it against the plan without it."""

from __future__ import annotations

from bench import engine


def test_the_cost_to_go_adds_instructions_to_a_descent_step_and_the_table_divides():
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
    (table,) = engine.cost_to_go_table(rows)
    assert table["plan_ratio"] == 1.25 and table["kernel_ratio"] == 1.3
    assert table["instruction_ratio"] == closed / plain
