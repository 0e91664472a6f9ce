"""`worldplan experiment cartpole`: learning curves on dm-control's own cartpole rewards.

Each configuration runs `worldplan run cartpole TASK` (the runner, through the service) and
learns online from scratch; the return of every 1000-step episode is plotted against the
environment steps used so far, with the targets of the simulator issue: balance at least 990
by 10,000 steps, swingup at least 800 by 100,000.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from worldplan.sims import runner

PAPER = {"preset": "paper"}
"""The paper's descent: N = 4, 10 iterations of the fixed step eta = 0.05, no cost-to-go."""
LONG_HORIZON = {
    "preset": "paper",
    "planner": {"horizon": 50, "iterations": 20, "step_size": 1.0},
}
"""A longer look-ahead within the method: 0.5 s instead of the paper's 0.04 s."""
WHOLE_REPLAY = {**LONG_HORIZON, "model": {"replay_capacity": 100_000}}
"""The same, its world model replaying every transition of a 100,000-step run: with the
default 20,000 the swingup return peaked at 600 and then swung between 79 and 525 (a run of
session 3): our reading is that the swing-up data leaves the replay once the pole is up."""
MORE_UPDATES = {
    "preset": "paper",
    "planner": {"horizon": 50, "iterations": 50, "step_size": 1.0},
    "model": {"updates_per_transition": 4, "learning_rate": 3e-3},
}
"""The same look-ahead with more descent steps per plan and four model updates per
transition at a higher learning rate: the best balance settings of the scratch runs of
session 5, chosen on seeds 1 and 2 among seven; seeds 0, 3 and 4 are fresh."""
FIVE_SEEDS = (0, 1, 2, 3, 4)
TARGETS = {"balance": (990.0, 10_000), "swingup": (800.0, 100_000)}
"""Return to reach, and by how many environment steps."""


@dataclass
class Args:
    """Which configurations, and for how many steps each."""

    seed: int = 0
    runs_dir: Path = Path("runs")
    configurations: list[tuple[str, str, dict[str, Any], int, tuple[int, ...]]] = field(
        default_factory=lambda: [
            ("balance", "paper: N = 4, 10 iterations", PAPER, 10_000, (0,)),
            ("balance", "N = 50, 20 iterations, step 1", LONG_HORIZON, 10_000, (0,)),
            ("balance", "N = 50, 50 iterations, 4 updates", MORE_UPDATES, 10_000, FIVE_SEEDS),
            ("swingup", "paper: N = 4, 10 iterations", PAPER, 100_000, (0,)),
            ("swingup", "N = 50, 20 iterations, step 1, replay 100k", WHOLE_REPLAY, 100_000, (0,)),
        ]
    )
    """(task, label, extra agent settings, environment steps, seeds added to `seed`)."""


def args_from(flags: Any) -> Args:
    """The settings from `worldplan experiment cartpole`'s flags."""
    if flags.agent:
        raise ValueError("--agent: the cartpole experiment's configurations set their own agents")
    return Args(seed=flags.seed, runs_dir=flags.runs_dir)


def run(args: Args, url: str) -> dict[str, Any]:
    """Run every configuration; write runs/cartpole/results.json and curves.png."""
    folder = args.runs_dir / "cartpole"
    rows = []
    runs = [
        (k, offset, task, label, agent, steps)
        for k, (task, label, agent, steps, offsets) in enumerate(args.configurations)
        for offset in offsets
    ]
    for k, offset, task, label, agent, steps in runs:
        seed = args.seed + offset
        result = runner.run(
            runner.Args(
                domain="cartpole",
                task=task,
                episodes=-(-steps // 1000),  # the last one may be cut short
                steps=steps,
                seed=seed,
                url=url,
                name=f"cartpole/{task}-{k}" + (f"-seed{seed}" if offset else ""),
                runs_dir=args.runs_dir,
                agent=agent,
            )
        )
        episodes = result["episodes"]
        returns = [e["return"] for e in episodes]
        target, by = TARGETS[task]
        rows.append(
            {
                "task": task,
                "label": label,
                "seed": seed,
                "agent": agent,
                "steps": steps,
                "end_steps": [e["end_step"] for e in episodes],
                "returns": returns,
                "best_return": float(max(returns)),
                "last_return": float(returns[-1]),
                "target": target,
                "target_by_steps": by,
                "target_met": bool(
                    any(e["return"] >= target and e["end_step"] <= by for e in episodes)
                ),
                "plan_ms_median": float(np.median(result["trace"]["plan_ms"])),
            }
        )
    folder.mkdir(parents=True, exist_ok=True)
    results = {"seed": args.seed, "runs_dir": str(args.runs_dir), "runs": rows}
    (folder / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    _plot(folder / "curves.png", rows)
    return results


def summary(results: dict[str, Any]) -> str:
    """One line per configuration: best return against its target; where the files are."""
    lines = [
        f"cartpole {row['task']}, {row['label']}, seed {row['seed']}: best return "
        f"{row['best_return']:.0f} in "
        f"{row['steps']:,} steps (target {row['target']:.0f} by {row['target_by_steps']:,}: "
        f"{'met' if row['target_met'] else 'not met'})"
        for row in results["runs"]
    ]
    folder = Path(results["runs_dir"]) / "cartpole"
    files = f"results in {folder / 'results.json'}, plot in {folder / 'curves.png'}"
    return "\n".join([*lines, files])


def _plot(path: Path, rows: list[dict[str, Any]]) -> None:
    plt = runner.pyplot()

    tasks = sorted({row["task"] for row in rows})
    figure, axes = plt.subplots(1, len(tasks), figsize=(6 * len(tasks), 3.8), squeeze=False)
    for axis, task in zip(axes[0], tasks, strict=True):
        for row in (r for r in rows if r["task"] == task):
            label = f"{row['label']}, seed {row['seed']}"
            axis.plot(row["end_steps"], row["returns"], "o-", ms=3, label=label)
        target, by = TARGETS[task]
        axis.axhline(target, color="green", ls="--", lw=0.8, label=f"target by {by:,} steps")
        axis.set(xlabel="environment steps", ylabel="episode return", title=f"cartpole {task}")
        axis.set_ylim(0, 1000)
        axis.legend(fontsize=8)
    runner.save_figure(figure, path)
