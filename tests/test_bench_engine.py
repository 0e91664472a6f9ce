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


def test_the_width_table_grows_with_j_and_its_default_width_is_the_cost_to_go_row():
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
