"""`worldplan bench engine`: warm in-process plan latency of the CasADi planner, side by side
with the numpy reference, and plan time against the horizon N."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from bench.numpy_planner import NumpyPlanner
from bench.report import percentiles, print_table
from models import ModelConfig, Objective, Planner, PlannerConfig, StateTerm, WorldModel


@dataclass(frozen=True, slots=True)
class Case:
    """One benchmark configuration."""

    name: str
    state_dim: int
    action_dim: int
    hidden: int
    horizon: int
    iterations: int
    repeats: int


CASES = (
    Case("small", 5, 1, 32, 4, 10, 3000),
    Case("large", 6, 2, 64, 30, 50, 200),
)
SCALING_HORIZONS = (4, 8, 16, 32, 48, 64)
ROUNDS = 25
"""Interleaved timing rounds: each variant (or horizon) is timed once per round."""
SCALING_PLANS_PER_ROUND = 40


def trained_looking_model(case: Case, seed: int = 0) -> WorldModel:
    """A model with random weights and normalisation statistics from random data."""
    model = WorldModel(
        ModelConfig(
            state_dim=case.state_dim,
            action_dim=case.action_dim,
            hidden_sizes=(case.hidden,),
            seed=seed,
        )
    )
    rng = np.random.default_rng(seed)
    model.theta[:] = rng.normal(0.0, 1.0 / np.sqrt(case.hidden), model.theta.size)
    model.normalizers["s"].observe(rng.normal(size=(100, case.state_dim)))
    model.normalizers["a"].observe(rng.uniform(-1, 1, (100, case.action_dim)))
    model.normalizers["y"].observe(0.1 * rng.normal(size=(100, case.state_dim)))
    model.normalizers["r"].observe(rng.uniform(0, 1, (100, 1)))
    model._norm = None
    return model


def _objective(state_dim: int) -> Objective:
    coefficients = tuple(1.0 if k == 0 else 0.0 for k in range(state_dim))
    return Objective(stage_weight_base=1.3, terms=(StateTerm(coefficients, weight=0.1),))


def _time(function, states: np.ndarray, repeats: int, warmup: int = 20) -> list[float]:
    """Wall times in seconds of `function(state)`, cycling through `states`."""
    for k in range(warmup):
        function(states[k % len(states)])
    times = []
    for k in range(repeats):
        start = time.perf_counter()
        function(states[k % len(states)])
        times.append(time.perf_counter() - start)
    return times


def _planner(model: WorldModel, case: Case, **overrides) -> Planner:
    config = PlannerConfig(horizon=case.horizon, iterations=case.iterations, **overrides)
    return Planner(model, config, _objective(case.state_dim))


def bench_case(case: Case, progress: tqdm) -> list[dict]:
    """Reverse, forward, IPOPT and numpy for one case, timed side by side.

    Every planner is built and compiled first; then the variants are timed in interleaved
    rounds (each once per round, ROUNDS rounds), so a drift of the shared machine's speed
    falls on all of them alike and the speedups compare plans timed minutes apart at most.
    """
    model = trained_looking_model(case)
    states = np.random.default_rng(1).normal(size=(16, case.state_dim))
    zeros = np.zeros((case.horizon, case.action_dim))
    planners, rows = {}, {}
    for variant, overrides in (
        ("reverse", {"gradient": "reverse"}),
        ("forward", {"gradient": "forward"}),
        ("ipopt", {"solver": "ipopt"}),
    ):
        progress.set_description(f"{case.name} {variant}: compiling")
        planner = planners[variant] = _planner(model, case, **overrides)
        start = time.perf_counter()
        planner.plan(states[0])  # the first plan never waits for the compiler
        cold = time.perf_counter() - start
        compiled = planner.wait_compiled() if variant != "ipopt" else False
        rows[variant] = {"compiled": compiled, "first_plan_ms": cold * 1e3}
        progress.update()
    reverse = planners["reverse"]
    reference = NumpyPlanner(reverse)
    ours = reverse.plan(states[0])
    theirs, _ = reference.plan(states[0], np.zeros_like(ours.actions))
    rows["reverse"]["max_abs_diff_vs_numpy"] = float(np.abs(ours.actions - theirs).max())
    timed = {
        "reverse": (reverse.plan, case.repeats),
        "forward": (planners["forward"].plan, case.repeats),
        "ipopt": (planners["ipopt"].plan, max(case.repeats // 20, ROUNDS)),
        "numpy": (lambda s: reference.plan(s, zeros), max(case.repeats // 10, 2 * ROUNDS)),
    }
    if reverse._fused:  # the compiled fused descent alone, on the inputs of the last plan
        trigger = reverse._descent.trigger
        timed["reverse, kernel only"] = (lambda _: trigger(), case.repeats)
        rows["reverse, kernel only"] = {"compiled": rows["reverse"]["compiled"]}
    rows["numpy"] = {"compiled": False}
    times: dict[str, list[float]] = {variant: [] for variant in timed}
    progress.set_description(f"{case.name}: timing")
    for _ in range(ROUNDS):
        for variant, (function, repeats) in timed.items():
            times[variant] += _time(function, states, repeats // ROUNDS, warmup=2)
    progress.update()
    numpy_p50 = percentiles(times["numpy"])["p50_us"]
    table = []
    for variant in ("reverse", "reverse, kernel only", "forward", "ipopt", "numpy"):
        if variant in timed:
            row = {"case": case.name, "variant": variant, **rows[variant]}
            row.update(percentiles(times[variant]))
            row["speedup_vs_numpy_p50"] = numpy_p50 / row["p50_us"]
            table.append(row)
    return table


def bench_scaling(progress: tqdm) -> tuple[list[dict], dict]:
    """Reverse-mode plan time against N, small network, 10 iterations.

    The horizons are timed in interleaved rounds (every N once per round, ROUNDS
    rounds), so a drift of the shared machine's speed during the run falls on all of them
    alike instead of bending the curve.
    """
    planners = {}
    for horizon in SCALING_HORIZONS:
        progress.set_description(f"scaling N={horizon}: compiling")
        case = Case(f"N={horizon}", 5, 1, 32, horizon, 10, 0)
        planners[horizon] = _planner(trained_looking_model(case), case)
        planners[horizon].wait_compiled()
        progress.update()
    states = np.random.default_rng(1).normal(size=(16, 5))
    times: dict[int, list[float]] = {horizon: [] for horizon in SCALING_HORIZONS}
    progress.set_description("scaling: timing")
    for _ in range(ROUNDS):
        for horizon, planner in planners.items():
            times[horizon] += _time(planner.plan, states, SCALING_PLANS_PER_ROUND, warmup=5)
    rows = [
        {"horizon": h, "compiled": planners[h].compiled, **percentiles(times[h])}
        for h in SCALING_HORIZONS
    ]
    horizons = np.array([r["horizon"] for r in rows], dtype=float)
    p50 = np.array([r["p50_us"] for r in rows])
    slope, intercept = np.polyfit(horizons, p50, 1)
    fitted = slope * horizons + intercept
    r2 = 1 - np.sum((p50 - fitted) ** 2) / np.sum((p50 - p50.mean()) ** 2)
    exponent = np.polyfit(np.log(horizons), np.log(p50), 1)[0]
    for row, fit in zip(rows, fitted, strict=True):
        row["linear_fit_us"] = float(fit)
    return rows, {
        "us_per_stage": float(slope),
        "intercept_us": float(intercept),
        "linear_r2": float(r2),
        "loglog_exponent": float(exponent),
    }


def main(output: Path) -> dict:
    """Run everything, print tables, write JSON to `output`."""
    total = len(CASES) * 4 + len(SCALING_HORIZONS)
    with tqdm(total=total, unit="bench", leave=False) as progress:
        rows = [row for case in CASES for row in bench_case(case, progress)]
        scaling, fit = bench_scaling(progress)
    print_table(
        "Plan latency, warm, in process (microseconds)",
        rows,
        [
            "case",
            "variant",
            "compiled",
            "p50_us",
            "p99_us",
            "speedup_vs_numpy_p50",
            "first_plan_ms",
        ],
    )
    print_table(
        "Plan time against N (reverse, hidden 32, 10 iterations)",
        scaling,
        ["horizon", "p50_us", "p99_us", "linear_fit_us"],
    )
    print(
        f"linear fit: {fit['us_per_stage']:.2f} us per stage + {fit['intercept_us']:.1f} us, "
        f"R^2 = {fit['linear_r2']:.4f}; log-log exponent {fit['loglog_exponent']:.2f}"
    )
    result = {"machine": _machine(), "latency": rows, "scaling": scaling, "scaling_fit": fit}
    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {output}")
    return result


def _machine() -> dict:
    import os
    import platform

    import casadi

    return {
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "casadi": casadi.__version__,
        "numpy": np.__version__,
        "processor": platform.processor() or platform.machine(),
    }
