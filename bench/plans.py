"""`worldplan bench plans`: plan quality against plan time, every solver on equal footing.

World models are trained on real transitions of dm-control suite tasks (random actions),
then every solver plans from the same recorded states, from the same warm start (the
resting plan), over the same chain and energy. IPOPT with a generous iteration limit is
the reference optimum; it is a local solver too, so each row also gives the gap to the best
plan any solver found from that state. Each row gives the median (and 90th percentile)
energy gap over the states and the p50 time per decision, all timed in the same interleaved
rounds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from worldplan.bench import jax_planner
from worldplan.bench.report import print_table, write_json
from worldplan.models import ModelConfig, Planner, PlannerConfig, WorldModel

TASKS = (("cartpole", "swingup"), ("reacher", "easy"), ("cheetah", "run"))
"""Variety: an underactuated swing-up, a two-joint arm, a six-joint runner."""
TRAINING_STEPS = 3000
"""Random-action transitions each world model learns from."""
STATES = 64
"""Recorded states planned from, per task."""
HORIZON = 8
ROUNDS = 5
SOLVERS: dict[str, dict[str, Any]] = {
    "ipopt (reference)": {"solver": "ipopt", "iterations": 300, "ipopt_max_wall_time": 5.0},
    "gradient, paper step 0.05, 10 it": {"step_rule": "fixed"},
    "gradient, adam, 10 it": {},
    "gradient, adam, 30 it": {"iterations": 30},
    "cem 500 x 5": {"solver": "cem"},
    "mppi 500 x 5": {"solver": "mppi"},
    "cem+gradient 64 x 2 + 10 it": {"solver": "cem+gradient"},
}


@dataclass
class Task:
    """One suite task's trained model and the states to plan from."""

    name: str
    model: WorldModel
    states: np.ndarray
    action_dim: int


MODEL = {"hidden_sizes": (32,), "updates_per_transition": 1}
"""32 tanh units, one gradient step per transition."""


def record(domain: str, task: str, seed: int = 0) -> Task:
    """Random-action transitions of the task, a world model trained on them (MODEL: the
    model every run of this benchmark has used), and every (steps / STATES)-th state."""
    from dm_control import suite

    env = suite.load(domain, task, task_kwargs={"random": seed})
    spec = env.action_spec()
    rng = np.random.default_rng(seed)
    time_step = env.reset()
    observation = _flat(time_step.observation)
    model = WorldModel(
        ModelConfig(state_dim=observation.size, action_dim=spec.shape[0], seed=seed, **MODEL)
    )
    states = []
    for step in range(TRAINING_STEPS):
        action = rng.uniform(spec.minimum, spec.maximum)
        time_step = env.step(action)
        following = _flat(time_step.observation)
        model.update(observation, action, following, [time_step.reward or 0.0])
        if step % (TRAINING_STEPS // STATES) == 0 and len(states) < STATES:
            states.append(following)
        observation = following
        if time_step.last():
            model.reset_context()
            observation = _flat(env.reset().observation)
    return Task(f"{domain}-{task}", model, np.array(states), spec.shape[0])


def _flat(observation: dict) -> np.ndarray:
    return np.concatenate([np.ravel(np.asarray(v, dtype=float)) for v in observation.values()])


def _planners(task: Task) -> dict[str, Planner]:
    base = {"horizon": HORIZON}
    planners = {
        label: Planner(task.model, PlannerConfig(**{**base, **settings}))
        for label, settings in SOLVERS.items()
    }
    for planner in planners.values():
        planner.wait_compiled()
    return planners


def _jax_peers(planners: dict[str, Planner]) -> dict[str, Any]:
    """JAX's CEM and MPPI at our settings, on the same numbers (when JAX is installed)."""
    if not jax_planner.available():
        return {}
    peers = {}
    for label, method in (("cem 500 x 5", "cem"), ("mppi 500 x 5", "mppi")):
        sampler = jax_planner.JaxSampling(planners[label])
        peers[f"jax {label}"] = (planners[label], sampler, method)
    return peers


def measure(task: Task, planners: dict[str, Planner], progress: tqdm) -> list[dict[str, Any]]:
    """Energies from each state and times per decision, solvers interleaved per round; the
    JAX peers' plans are scored by our energy. Call it once every planner is compiled: the
    compiler runs in forked processes, and forking beside JAX's threads can deadlock."""
    zero = np.zeros((HORIZON, task.action_dim))
    solvers = {
        label: (lambda p: lambda s: p.plan(s, initial_plan=zero).energy)(planner)
        for label, planner in planners.items()
    }
    peers = _jax_peers(planners)
    for label, (ours, sampler, method) in peers.items():
        solvers[label] = (lambda o, m, j: lambda s: _scored(o, j.plan(m, s, zero), s))(
            ours, method, sampler
        )
    energies = {label: [] for label in solvers}
    times = {label: [] for label in solvers}
    for round_ in range(ROUNDS):
        for label, solve in solvers.items():
            for state in task.states:
                start = time.perf_counter()
                energy = solve(state)
                times[label].append(time.perf_counter() - start)
                if round_ == 0:
                    energies[label].append(energy)
        progress.update()
    reference = np.array(energies["ipopt (reference)"])
    best = np.min([energies[label] for label in solvers], axis=0)  # IPOPT is local too
    cem = np.array(energies["cem 500 x 5"])
    cem_time = float(np.median(times["cem 500 x 5"]))
    rows = []
    for label in solvers:
        energy = np.array(energies[label])
        gap = (energy - reference) / np.maximum(np.abs(reference), 1e-12)
        p50 = float(np.median(times[label]))
        rows.append(
            {
                "task": task.name,
                "solver": label,
                "median_energy": float(np.median(energy)),
                "median_gap_vs_ipopt": float(np.median(gap)),
                "median_gap_vs_best": float(
                    np.median((energy - best) / np.maximum(np.abs(best), 1e-12))
                ),
                "p90_gap_vs_ipopt": float(np.percentile(gap, 90)),
                "median_vs_cem": float(np.median(energy - cem)),
                "p50_ms": p50 * 1e3,
                "time_vs_cem": p50 / cem_time,
            }
        )
    return rows


def _scored(planner: Planner, plan: np.ndarray, state: np.ndarray) -> float:
    """Our energy of a plan found elsewhere (timed with the search, as a user would)."""
    return planner.energy_and_gradient(state, plan)[0]


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    """Energy gap to IPOPT against time per decision, one panel per task."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = sorted({row["task"] for row in rows})
    figure, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 4), squeeze=False)
    for axis, name in zip(axes[0], tasks, strict=True):
        for row in (r for r in rows if r["task"] == name):
            axis.scatter(row["p50_ms"], max(row["median_gap_vs_ipopt"], 1e-6))
            axis.annotate(
                row["solver"], (row["p50_ms"], max(row["median_gap_vs_ipopt"], 1e-6)), fontsize=7
            )
        axis.set(
            xscale="log",
            yscale="log",
            title=f"{name}, N = {HORIZON}",
            xlabel="p50 time per decision (ms)",
            ylabel="median energy gap to IPOPT (floored at 1e-6)",
        )
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def main(output: Path) -> dict[str, Any]:
    """Train, plan, print the table, write JSON and a PNG beside it."""
    rows = []
    with tqdm(total=len(TASKS) * (ROUNDS + 1), unit="step", leave=False) as progress:
        prepared = []
        for domain, task_name in TASKS:
            progress.set_description(f"{domain}-{task_name}: training and compiling")
            task = record(domain, task_name)
            prepared.append((task, _planners(task)))
            progress.update()
        for task, planners in prepared:
            progress.set_description(f"{task.name}: planning")
            rows += measure(task, planners, progress)
    print_table(
        f"Plan quality against time, N = {HORIZON}, {STATES} states per task, warm start 0",
        rows,
        [
            "task",
            "solver",
            "median_gap_vs_ipopt",
            "p90_gap_vs_ipopt",
            "median_gap_vs_best",
            "p50_ms",
            "time_vs_cem",
        ],
    )
    result = {
        "horizon": HORIZON,
        "states_per_task": STATES,
        "training_steps": TRAINING_STEPS,
        "rows": rows,
    }
    write_json(output, result)
    plot(rows, output.with_suffix(".png"))
    print(f"wrote {output} and {output.with_suffix('.png')}")
    return result
