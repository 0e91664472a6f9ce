"""`worldplan bench engine`: warm in-process plan latency of the CasADi planner, side by side
with the numpy reference, and plan time against the horizon N."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np
from tqdm import tqdm

from worldplan.bench import contracted_kernel, jax_learning, jax_planner
from worldplan.bench.numpy_planner import NumpyPlanner
from worldplan.bench.report import percentiles, print_table, write_json
from worldplan.models import ModelConfig, Objective, Planner, PlannerConfig, StateTerm, WorldModel
from worldplan.models.kernel import Kernel
from worldplan.models.solvers.descent import descent_step
from worldplan.models.value import Backup, ValueConfig, ValueFunction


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
NOVELTY_WEIGHT = 0.1
"""The drive's weight in the rows that time it (its cost does not depend on it)."""
BACKUP_ACTIONS = 8
"""K of the TD step with one-step backups through the world model (`value.model_actions`)."""
BEFORE = "reverse, kernel only, before bit-for-bit"
"""The fused kernel with CasADi's tanh, the exp-based C tanh and fused multiply-adds."""
VALUE_WIDTHS = (16, 32, 40, 48, 64)
"""J's hidden units in the table of a descent step's instructions against J's width."""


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


def _time(function, states: np.ndarray, repeats: int, warmup: int) -> list[float]:
    """Wall times in seconds of `function(state)`, cycling through `states`."""
    for k in range(warmup):
        function(states[k % len(states)])
    times = []
    for k in range(repeats):
        start = time.perf_counter()
        function(states[k % len(states)])
        times.append(time.perf_counter() - start)
    return times


def _planner(
    model: WorldModel,
    case: Case,
    value: bool = False,
    novelty: bool = False,
    value_hidden: tuple[int, ...] | None = None,
    **overrides,
) -> Planner:
    """The paper's fixed step, which the numpy reference implements, unless overridden;
    with `value`, the chain closed by a ready cost-to-go of the service's default size (or
    of `value_hidden`), and with `novelty` also the drive towards unvisited states at every
    stage."""
    settings = {"step_rule": "fixed", **overrides}
    config = PlannerConfig(horizon=case.horizon, iterations=case.iterations, **settings)
    j = None
    if value:
        weight = NOVELTY_WEIGHT if novelty else 0.0
        size = {} if value_hidden is None else {"hidden_sizes": value_hidden}
        config_value = ValueConfig(min_transitions=0, novelty_weight=weight, **size)
        j = ValueFunction(config_value, case.state_dim)
        if novelty:
            j.novelty.mean_error = 1.0  # as if trained: the drive is in the energy
    return Planner(model, config, _objective(case.state_dim), value=j)


Timed = dict[tuple[str, str], tuple[Callable[[np.ndarray], object], np.ndarray, int]]
"""(group, label) -> (function of a state, the states to cycle through, calls per round)."""


def _states(dim: int) -> np.ndarray:
    return np.random.default_rng(1).normal(size=(16, dim))


def prepare_case(case: Case, progress: tqdm) -> tuple[dict[str, dict], Timed, Planner]:
    """Build and compile the reverse, forward and IPOPT planners and the numpy reference
    for one case; return their table rows so far and what to time."""
    model = trained_looking_model(case)
    states = _states(case.state_dim)
    zeros = np.zeros((case.horizon, case.action_dim))
    planners, rows = {}, {}
    for variant, overrides in (
        ("reverse", {"gradient": "reverse"}),
        ("reverse, adam step", {"step_rule": "adam"}),
        ("reverse, cost-to-go", {"value": True}),
        ("reverse, cost-to-go + novelty", {"value": True, "novelty": True}),
        ("forward", {"gradient": "forward"}),
        ("ipopt", {"solver": "ipopt"}),
    ):
        progress.set_description(f"{case.name} {variant}: compiling")
        planner = planners[variant] = _planner(model, case, **overrides)
        start = time.perf_counter()
        planner.plan(states[0])  # the first plan never waits for the compiler
        cold = time.perf_counter() - start
        compiled = planner.wait_compiled() if variant != "ipopt" else False
        rows[variant] = {
            "compiled": compiled,
            "first_plan_ms": cold * 1e3,
            "step_instructions": _step_instructions(planner),
        }
        progress.update()
    reverse = planners["reverse"]
    reference = NumpyPlanner(reverse)
    ours = reverse.plan(states[0])
    theirs, _ = reference.plan(states[0], np.zeros_like(ours.actions))
    rows["reverse"]["max_abs_diff_vs_numpy"] = float(np.abs(ours.actions - theirs).max())
    timed = {
        "reverse": (reverse.plan, case.repeats),
        "reverse, adam step": (planners["reverse, adam step"].plan, case.repeats),
        "reverse, cost-to-go": (planners["reverse, cost-to-go"].plan, case.repeats),
        "reverse, cost-to-go + novelty": (
            planners["reverse, cost-to-go + novelty"].plan,
            case.repeats,
        ),
        "forward": (planners["forward"].plan, case.repeats),
        "ipopt": (planners["ipopt"].plan, max(case.repeats // 20, ROUNDS)),
        "numpy": (lambda s: reference.plan(s, zeros), max(case.repeats // 10, 2 * ROUNDS)),
    }
    for variant in ("reverse", "reverse, cost-to-go"):  # the compiled fused descent alone,
        solver = planners[variant].solver  # on the inputs of its last plan
        if solver.fused:
            timed[f"{variant}, kernel only"] = (_trigger(solver.kernel), case.repeats)
            rows[f"{variant}, kernel only"] = {"compiled": rows[variant]["compiled"]}
    before = _contracted(case, reverse, states[0])
    if before is not None:
        timed[BEFORE] = (_trigger(before), case.repeats)
        rows[BEFORE] = {"compiled": True}
    rows["numpy"] = {"compiled": False}
    progress.update()
    timed = {(case.name, v): (f, states, n // ROUNDS) for v, (f, n) in timed.items()}
    return rows, timed, reverse


def _contracted(case: Case, reverse: Planner, state: np.ndarray):
    """The reverse planner's fused kernel built as before compiled equalled interpreted
    (`bench.contracted_kernel`), on the same inputs; None where it is not fused."""
    if not reverse.solver.fused:
        return None
    with contracted_kernel.libm_tanh():
        old = _planner(trained_looking_model(case), case, jit=False)
        old.plan(state)
    return contracted_kernel.contracted(reverse.solver.kernel, old.solver.kernel.function)


def _trigger(kernel) -> Callable[[np.ndarray], None]:
    return lambda _: kernel.trigger()


def _step_instructions(planner: Planner) -> int | None:
    """Instructions of one expanded descent step (energy, gradient and update), the
    arithmetic a plan repeats per iteration; None for other solvers or unexpanded chains."""
    if planner.config.solver != "gradient":
        return None
    config = planner.config
    step = descent_step(planner.chain, config.gradient, config.step_rule)
    return step.n_instructions() if step.is_a("SXFunction") else None


def value_width_table(case: Case) -> list[dict]:
    """One descent step's instructions with a cost-to-go of each of VALUE_WIDTHS units,
    against the step without one: the arithmetic the plan time ratio follows, for each
    width J could have. Built, not compiled, so it prints at once."""
    model = trained_looking_model(case)
    plain = _step_instructions(_planner(model, case, jit=False))
    rows = []
    for width in VALUE_WIDTHS:
        planner = _planner(model, case, value=True, value_hidden=(width,), jit=False)
        count = _step_instructions(planner)
        rows.append(
            {
                "case": case.name,
                "value_hidden": width,
                "step_instructions": count,
                "plain_instructions": plain,
                "instruction_ratio": count / plain,
            }
        )
    return rows


def add_jax_peer(case: Case, rows: dict[str, dict], timed: Timed, reverse: Planner) -> None:
    """The same planner in JAX, when installed, checked against ours to 1e-6 and timed in
    the same rounds. Built after every CasADi kernel is compiled: the compiler runs in
    forked processes, and forking beside JAX's threads can deadlock."""
    if not jax_planner.available():
        return
    states = _states(case.state_dim)
    zeros = np.zeros((case.horizon, case.action_dim))
    peer = jax_planner.JaxPlanner(reverse)
    ours = reverse.plan(states[0])
    theirs, trace = peer.plan(states[0], zeros)
    difference = float(np.abs(ours.actions - theirs).max())
    if difference > 1e-6 or not np.allclose(trace, ours.energies, rtol=1e-6):
        raise AssertionError(f"the JAX peer disagrees with our plan by {difference}")
    rows["jax"] = {"compiled": True, "max_abs_diff_vs_ours": difference}
    timed[(case.name, "jax")] = (lambda s: peer.plan(s, zeros), states, case.repeats // ROUNDS)


UPDATES = 4
"""Gradient steps per transition of the bench's agent, for the world model and J alike (the
defaults' `updates_per_transition`): one compiled call each."""
TRAINING_LABELS = (
    "world model",
    "cost-to-go",
    "cost-to-go + novelty",
    f"cost-to-go + {BACKUP_ACTIONS} model backups",
)


def prepare_training(progress: tqdm) -> Timed:
    """One transition's learning, UPDATES steps each: the world model's gradient steps (the
    service's default model, 5 states) and J's TD steps (its default size and batch), on
    2,000 replayed transitions."""
    case = Case("training", 5, 1, 32, 4, 10, 0)
    model = trained_looking_model(case)
    value = ValueFunction(ValueConfig(), case.state_dim)
    driven = ValueFunction(ValueConfig(novelty_weight=NOVELTY_WEIGHT), case.state_dim)
    backed = ValueFunction(ValueConfig(model_actions=BACKUP_ACTIONS), case.state_dim)
    backup = Backup(model.graph.step, model.theta, model.norm_vector(), -np.ones(1), np.ones(1))
    rng = np.random.default_rng(2)
    states = rng.normal(size=(2001, case.state_dim))
    actions, rewards = rng.uniform(-1, 1, (2000, 1)), rng.uniform(0, 1, (2000, 1))
    starts = model.record(states[:-1], actions, states[1:], rewards)
    norm_s = tuple(model.graph.split_norm(model.norm_vector())[:2])
    stage = _objective(case.state_dim).stage_arrays(case.state_dim, 1, 8)
    value.prepare(1, 8)
    driven.prepare(1, 8)
    backed.prepare(1, 8, backup)
    for kernel in (*model.kernels, *value.kernels, *driven.kernels, *backed.kernels):
        kernel.wait_compiled()
    progress.update()
    newest = starts[-UPDATES:]
    world, plain, drive, backed_label = TRAINING_LABELS
    peers = _jax_learning_peers(model, newest, value, norm_s, stage)
    return {
        **peers,
        ("training", f"{world}, kernel only"): (_trigger(model.kernels[-1]), states[:1], 40),
        ("training", f"{plain}, kernel only"): (_trigger(value.kernels[-1]), states[:1], 40),
        ("training", world): (lambda _: model.train(newest), states[:1], 40),
        ("training", plain): (
            lambda _: value.train(model.replay, norm_s, stage, UPDATES),
            states[:1],
            40,
        ),
        ("training", drive): (
            lambda _: driven.train(model.replay, norm_s, stage, UPDATES),
            states[:1],
            40,
        ),
        ("training", backed_label): (
            lambda _: backed.train(model.replay, norm_s, stage, UPDATES, backup),
            states[:1],
            40,
        ),
    }


def _jax_learning_peers(model, newest, value, norm_s, stage) -> Timed:
    """The JAX peers of the world model's and J's learning, checked against one call of
    ours on the same batches from the same weights (then ours has moved on: a warm-up)."""
    if not jax_planner.available():
        return {}
    world, plain = TRAINING_LABELS[:2]
    model_peer = jax_learning.JaxModelSteps(model)
    optimizer = model.optimizers[0]
    start = (model.theta.copy(), optimizer.m.copy(), optimizer.v.copy(), float(optimizer.t))
    batches = jax_learning.model_batches(model, newest)
    model.train(newest)
    _agree(world, model_peer.steps(*start, batches)[0], model.theta)
    td_peer = jax_learning.JaxTDSteps(value, norm_s, stage)
    optimizer = value.optimizer
    td_start = (value.phi.copy(), value.phi_target.copy(), optimizer.m.copy(), optimizer.v.copy())
    td_start = (*td_start, float(optimizer.t))
    td_batches = jax_learning.value_batches(value, model.replay, UPDATES)
    value.train(model.replay, norm_s, stage, UPDATES)
    ends = td_peer.steps(*td_start, td_batches)
    _agree(plain, ends[0], value.phi)
    _agree(f"{plain} target copy", ends[1], value.phi_target)
    return {
        ("training", f"{world}, jax"): (lambda _: model_peer.steps(*start, batches), [0], 40),
        ("training", f"{plain}, jax"): (lambda _: td_peer.steps(*td_start, td_batches), [0], 40),
    }


def _agree(name: str, theirs, ours: np.ndarray) -> None:
    difference = float(np.abs(np.asarray(theirs) - ours).max())
    if difference > 1e-10 * max(1.0, float(np.abs(ours).max())):
        raise AssertionError(f"the JAX peer of {name} disagrees with ours by {difference}")


MX_PROBE = ("copies as expanded SX (the planner's)", "copies as MX, dense products")


def prepare_mx_probe(progress: tqdm) -> Timed:
    """The large plan's network (8 inputs, 64 tanh units, 7 outputs) at its N = 30 stages:
    an energy and its gradients in the input and the weights, per copy, mapped over the
    stages, compiled once as the planner builds it (expanded to scalar SX) and once as an
    MX graph, whose generated C does the layer products as loops over dense matrices."""
    case = CASES[1]
    network = trained_looking_model(case).graph.network
    timed: Timed = {}
    rng = np.random.default_rng(3)
    for label, symbol in zip(MX_PROBE, (ca.SX, ca.MX), strict=True):
        x, weights = symbol.sym("x", network.sizes[0]), symbol.sym("theta", network.n_weights)
        c = symbol.sym("c", network.sizes[-1])
        out = network.forward(weights, x)[0][-1]
        energy = ca.dot(c, out) + ca.sumsqr(out)
        copy = ca.Function(
            "copy", [x, weights, c], [energy, ca.gradient(energy, x), ca.gradient(energy, weights)]
        )
        if symbol is ca.SX:
            copy = copy.expand("copy", {"cse": True})
        kernel = Kernel(copy.map(case.horizon, "serial"), jit=True)
        if not kernel.wait_compiled():
            raise AssertionError(f"{label}: the compile failed")
        for i, array in enumerate(kernel.inputs):
            kernel.set(i, rng.uniform(-1, 1, array.size))
        timed[("mx probe", label)] = (_trigger(kernel), [0], 200)
    progress.update()
    return timed


def mx_probe_table(times: dict) -> list[dict]:
    """Both forms' times, and MX's against SX's."""
    rows = [{"form": label, **percentiles(times[("mx probe", label)])} for label in MX_PROBE]
    rows[1]["time_vs_sx_p50"] = round(rows[1]["p50_us"] / rows[0]["p50_us"], 2)
    return rows


def prepare_scaling(progress: tqdm) -> tuple[dict[int, Planner], Timed]:
    """Reverse-mode planners for every N of SCALING_HORIZONS: small network, 10 iterations."""
    planners = {}
    for horizon in SCALING_HORIZONS:
        progress.set_description(f"scaling N={horizon}: compiling")
        case = Case(f"N={horizon}", 5, 1, 32, horizon, 10, 0)
        planners[horizon] = _planner(trained_looking_model(case), case)
        planners[horizon].wait_compiled()
        progress.update()
    states, per_round = _states(5), SCALING_PLANS_PER_ROUND
    timed = {("scaling", str(h)): (p.plan, states, per_round) for h, p in planners.items()}
    return planners, timed


def interleaved(timed: Timed, progress: tqdm) -> dict[tuple[str, str], list[float]]:
    """Time everything in ROUNDS rounds, each entry once per round, so a drift of the shared
    machine's speed during the run falls on every row alike and ratios compare like with
    like."""
    times: dict[tuple[str, str], list[float]] = {key: [] for key in timed}
    for _ in range(ROUNDS):
        for key, (function, states, repeats) in timed.items():
            times[key] += _time(function, states, repeats, warmup=2)
        progress.update()
    return times


def case_table(case: Case, rows: dict[str, dict], times: dict) -> list[dict]:
    """The latency rows of one case, with speedups over its numpy reference."""
    numpy_p50 = percentiles(times[(case.name, "numpy")])["p50_us"]
    table = []
    jax_p50 = percentiles(times[(case.name, "jax")])["p50_us"] if "jax" in rows else None
    reverse_p50 = percentiles(times[(case.name, "reverse")])["p50_us"]
    variants = ("reverse", "reverse, kernel only", BEFORE, "reverse, adam step")
    variants += ("reverse, cost-to-go",)
    variants += ("reverse, cost-to-go, kernel only", "reverse, cost-to-go + novelty")
    variants += ("forward", "ipopt", "jax", "numpy")
    for variant in variants:
        if variant in rows:
            row = {"case": case.name, "variant": variant, **rows[variant]}
            row.update(percentiles(times[(case.name, variant)]))
            row["speedup_vs_numpy_p50"] = numpy_p50 / row["p50_us"]
            row["time_vs_reverse_p50"] = row["p50_us"] / reverse_p50
            if jax_p50 is not None:
                row["time_vs_jax_p50"] = row["p50_us"] / jax_p50
            table.append(row)
    return table


def value_table(rows: list[dict]) -> list[dict]:
    """Per case, the plan with the cost-to-go against the plan without it: whole plan and
    compiled kernel (p50 time), and one descent step's instructions, the arithmetic yardstick
    the kernel's time ratio follows."""
    by = {(r["case"], r["variant"]): r for r in rows}
    table = []
    for case in dict.fromkeys(r["case"] for r in rows):
        plain, value = by.get((case, "reverse")), by.get((case, "reverse, cost-to-go"))
        if plain is None or value is None:
            continue
        kernels = (
            by.get((case, "reverse, kernel only")),
            by.get((case, "reverse, cost-to-go, kernel only")),
        )
        counts = plain.get("step_instructions"), value.get("step_instructions")
        table.append(
            {
                "case": case,
                "plan_ratio": value["p50_us"] / plain["p50_us"],
                "kernel_ratio": kernels[1]["p50_us"] / kernels[0]["p50_us"]
                if None not in kernels
                else None,
                "instruction_ratio": counts[1] / counts[0] if None not in counts else None,
            }
        )
    return table


def learning_table(times: dict) -> list[dict]:
    """Each learning row's time per transition and per update, and against its JAX peer."""
    labels = [label for case, label in times if case == "training"]
    rows = []
    for label in labels:
        row = {"learning": label, **percentiles(times[("training", label)])}
        row["per_update_p50_us"] = round(row["p50_us"] / UPDATES, 1)
        peer = f"{label.split(',')[0]}, jax"
        if peer in labels and peer != label:
            jax_p50 = percentiles(times[("training", peer)])["p50_us"]
            row["time_vs_jax_p50"] = round(row["p50_us"] / jax_p50, 2)
        rows.append(row)
    return rows


def bitwise_table(rows: list[dict]) -> list[dict]:
    """Per case, today's fused kernel against the one built before compiled and interpreted
    kernels agreed bit for bit, timed in the same rounds (target: at most 1.1x)."""
    by = {(r["case"], r["variant"]): r for r in rows}
    return [
        {
            "case": case,
            "kernel_p50_us": by[(case, "reverse, kernel only")]["p50_us"],
            "before_p50_us": by[(case, BEFORE)]["p50_us"],
            "ratio": by[(case, "reverse, kernel only")]["p50_us"] / by[(case, BEFORE)]["p50_us"],
        }
        for case in dict.fromkeys(r["case"] for r in rows)
        if (case, BEFORE) in by and (case, "reverse, kernel only") in by
    ]


def scaling_table(planners: dict[int, Planner], times: dict) -> tuple[list[dict], dict]:
    """Plan time against N and its linear and log-log fits."""
    rows = [
        {"horizon": h, "compiled": p.compiled, **percentiles(times[("scaling", str(h))])}
        for h, p in planners.items()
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
    """Build and compile everything, time it in interleaved rounds, print tables, write JSON
    to `output`."""
    widths = value_width_table(CASES[0])
    print_table(
        f"One descent step's instructions against J's width, {CASES[0].name} plan (without "
        f"J: {widths[0]['plain_instructions']}; target for the plan time: at most 1.2x)",
        widths,
        ["value_hidden", "step_instructions", "instruction_ratio"],
    )
    prepared, planners, times = _timed_rounds()
    result = {
        "machine": _machine(),
        **_tables(prepared, planners, times),
        "value_widths": widths,
    }
    write_json(output, result)
    print(f"wrote {output}")
    return result


def _timed_rounds() -> tuple[list, dict, dict]:
    """Build and compile every case, the scaling planners, the learning kernels and the MX
    probe, then time them all in the same interleaved rounds."""
    total = len(CASES) * 7 + len(SCALING_HORIZONS) + 2 + ROUNDS
    with tqdm(total=total, unit="step", leave=False) as progress:
        prepared = [(case, *prepare_case(case, progress)) for case in CASES]
        planners, scaling_timed = prepare_scaling(progress)
        training_timed = prepare_training(progress)
        probe_timed = prepare_mx_probe(progress)
        for case, case_rows, case_timed, reverse in prepared:
            add_jax_peer(case, case_rows, case_timed, reverse)
        timed = {key: entry for _, _, t, _ in prepared for key, entry in t.items()}
        progress.set_description("timing")
        times = interleaved({**timed, **scaling_timed, **training_timed, **probe_timed}, progress)
    return prepared, planners, times


LATENCY_COLUMNS = [
    "case",
    "variant",
    "compiled",
    "p50_us",
    "p99_us",
    "speedup_vs_numpy_p50",
    "time_vs_reverse_p50",
    "time_vs_jax_p50",
    "first_plan_ms",
    "step_instructions",
]
"""The plan latency table's columns."""


def _tables(prepared: list, planners: dict, times: dict) -> dict:
    """Print the tables of one run's times; return them by their JSON names."""
    rows = [row for case, case_rows, *_ in prepared for row in case_table(case, case_rows, times)]
    scaling, fit = scaling_table(planners, times)
    print_table("Plan latency, warm, in process (microseconds)", rows, LATENCY_COLUMNS)
    print_table(
        "Plan time against N (reverse, hidden 32, 10 iterations)",
        scaling,
        ["horizon", "p50_us", "p99_us", "linear_fit_us"],
    )
    print(
        f"linear fit: {fit['us_per_stage']:.2f} us per stage + {fit['intercept_us']:.1f} us, "
        f"R^2 = {fit['linear_r2']:.4f}; log-log exponent {fit['loglog_exponent']:.2f}"
    )
    training = learning_table(times)
    print_table(
        f"Learning cost of one transition, {UPDATES} steps in one compiled call (microseconds; "
        "targets per update: world model 25, TD step 60, at most 1.0x JAX's)",
        training,
        ["learning", "p50_us", "p99_us", "per_update_p50_us", "time_vs_jax_p50"],
    )
    probe = mx_probe_table(times)
    print_table(
        f"The large plan's {CASES[1].horizon} copies (energy and gradients), compiled as SX and as "
        "MX with dense products (microseconds)",
        probe,
        ["form", "p50_us", "p99_us", "time_vs_sx_p50"],
    )
    bitwise = bitwise_table(rows)
    print_table(
        "The plan's kernel, bit for bit with the interpreter, against the kernel before "
        "(p50 microseconds, same rounds; target: at most 1.1x)",
        bitwise,
        ["case", "kernel_p50_us", "before_p50_us", "ratio"],
    )
    value_cost = value_table(rows)
    print_table(
        "The cost-to-go's cost: plan, kernel and one descent step's instructions, against the "
        "same without it (target for the plan: at most 1.2x)",
        value_cost,
        ["case", "plan_ratio", "kernel_ratio", "instruction_ratio"],
    )
    return {
        "latency": rows,
        "bit_for_bit_cost": bitwise,
        "value": value_cost,
        "scaling": scaling,
        "scaling_fit": fit,
        "training": training,
        "large_plan_as_mx": probe,
    }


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
