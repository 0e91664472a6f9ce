"""`worldplan experiment arm-ball --seeds 0-4`: the arm-ball experiment over several seeds,
for each row of settings, judged against the fewest steps any controller could take.

Each (row, seed) is one run of `arm_ball_experiment.run` (its own learning episodes, agent
seed and evaluation episodes, its figures under `arm-ball/ROW/seedS/`, or `arm-ball-bowl/`
for the bowl); a run already there
with the same settings is read back, so a long invocation can be resumed. The table gives, per
seed and as the mean over seeds with a 95 % interval (Student's t): greedy's and planning's
mean steps, the bound's, each one's excess over the bound (and the ideal follower's of
`arm_ball_bound.follow_steps`: the room a prediction can win), episodes at the bound, stalls
(episodes over 1.5x the bound), time-outs (episodes that never reached the ball) and how many
of those ended with the ball stopped at the table's edge, and the from-above fractions.
`arm-ball/results.json` keeps, per row, one entry per seed with the per-episode lists.
"""

from __future__ import annotations

import atexit
import contextlib
import copy
import dataclasses
import functools
import json
import math
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from worldplan.client import LocalServer
from worldplan.experiments import arm_ball_experiment
from worldplan.experiments.arm_ball_bound import STEP_LIMIT
from worldplan.sims import arm_ball
from worldplan.sims.runner import merged

TARGET_2 = {"objective": {"reinforcement_target": 2.0}}
"""The reinforcement target 2 instead of 1: the energy (2 - r)^2 keeps its slope as the
reinforcement reaches 1 at contact, where (1 - r)^2, the squared distance, flattens and the
plan stalls a few centimetres short of the ball."""
ADAM = {"planner": {"step_rule": "adam", "step_size": None, "step_decay": 1.0}}
"""The service's default step rule (Adam, 0.2 half ranges), in place of the paper's fixed
eta(tau) = 0.05 * 0.9^tau."""
N_8 = {"planner": {"horizon": 8}}
"""Eight model copies in the chain instead of the paper's four: a look-ahead of 0.4 s (eight
0.05 s control steps), about a quarter of a typical approach."""
FLAT = {"objective": {"stage_weight_base": 1.0}}
"""Every stage of the chain weighs alike in the energy, instead of the paper's g(tau) =
1.3^tau, which puts the last stage's distance 2.2x (N = 4) to 6.3x (N = 8) above the first's:
a plan that meets a moving ball soon gains as much as one that is near it at the chain's
end. In the bowl, where the ball keeps moving, the look-ahead then aims at the intercept."""
_PAPER = arm_ball_experiment.paper_agent()
_TARGET_2_ADAM = merged(merged(_PAPER, TARGET_2), ADAM)
MORE_EPISODES = 150
"""Learning episodes of the `-150` rows, instead of the experiment's `--episodes` (60)."""
ROWS = {
    "paper": _PAPER,
    "target-2": merged(_PAPER, TARGET_2),
    "target-2-adam": _TARGET_2_ADAM,
    "target-2-adam-n8": merged(_TARGET_2_ADAM, N_8),
    f"target-2-adam-{MORE_EPISODES}": _TARGET_2_ADAM,
    f"target-2-adam-n8-{MORE_EPISODES}": merged(_TARGET_2_ADAM, N_8),
    f"target-2-adam-n8-flat-{MORE_EPISODES}": merged(merged(_TARGET_2_ADAM, N_8), FLAT),
}
ROWS = {name: copy.deepcopy(settings) for name, settings in ROWS.items()}  # none shares a dict
"""The paper's settings (N = 4, 9 fixed steps, g = 1.3^tau, eta = 0.05 * 0.9^tau); the same
with the reinforcement target 2; that with Adam steps as well; that at N = 8; the third
and fourth rows learning from MORE_EPISODES episodes instead of 60 (LEARN_EPISODES); and the
last of those with every stage weighed alike (FLAT), the energy the bowl's circling ball
asks for. The model and its learning settings are the paper row's in all seven."""
DEFAULT_ROWS = {
    "table": ("paper", f"target-2-adam-{MORE_EPISODES}"),
    "bowl": ("paper", f"target-2-adam-n8-flat-{MORE_EPISODES}"),
}
"""What `--seeds` runs without `--rows`, per setting: the paper's row and the best one there."""
LEARN_EPISODES = {name: MORE_EPISODES for name in ROWS if name.endswith(f"-{MORE_EPISODES}")}
"""Rows that learn from more episodes than the experiment's `--episodes`: more of the
transitions near the workspace's edges (the table, the arm's reach, the ball at a wall),
where the model's errors made the arm time out or stall."""
STALL = 1.5
"""An episode over this times its bound is a stall."""
EDGE = 0.01
"""A ball that ends within this (m) of its slides' range has stopped at the table's edge."""
STALLS = "at most 1 planning stall in 30 episodes on every seed"
FROM_ABOVE = "from above at least 80 %"
TARGETS = {
    "table": {
        "planning within 2 steps of the bound": lambda m: m["planning_excess"] <= 2,
        "planning no worse than greedy": lambda m: m["planning_excess"] <= m["greedy_excess"],
        STALLS: lambda m: m["max_planning_stalls"] <= 1,
        FROM_ABOVE: lambda m: m["from_above"] >= 0.8,
        "from above at least 70 % on every seed": lambda m: m["min_from_above"] >= 0.7,
        "default objective from above at most 20 %": lambda m: m["default_above"] <= 0.2,
    },
    "bowl": {
        "planning's excess over the bound at most half of greedy's": lambda m: (
            m["planning_excess"] <= 0.5 * m["greedy_excess"]
        ),
        "planning's excess below greedy's on 4 of 5 seeds": lambda m: (
            m["seeds_planning_below_greedy"] >= math.ceil(0.8 * m["seeds"])
        ),
        STALLS: lambda m: m["max_planning_stalls"] <= 1,
        FROM_ABOVE: lambda m: m["from_above"] >= 0.8,
    },
}
"""Per setting of the ball, on the mean over seeds (or on every seed where they say so); they
must hold for at least one row. The table's: planning near the bound, since following is
already within a few steps of it there; the bowl's: planning's short cut."""
T_975 = {2: 12.706, 3: 4.303, 4: 3.182, 5: 2.776, 6: 2.571, 7: 2.447, 8: 2.365, 9: 2.306}
"""Student's t at 97.5 % by number of seeds (n - 1 degrees of freedom); 1.96 past 9."""


def entry(seed: int, results: dict[str, Any]) -> dict[str, Any]:
    """What results.json keeps of one seed, and the measures of the table."""
    bound = results["min_steps"]
    reach = [k for k, b in enumerate(bound) if b is not None]

    def excess(steps: list[int]) -> float:
        return float(np.mean([steps[k] - bound[k] for k in reach])) if reach else math.nan

    def count(steps: list[int], test) -> int:
        return sum(1 for k in reach if test(steps[k], bound[k]))

    greedy, planning = results["greedy_steps"], results["planning_steps"]
    follower = [STEP_LIMIT if f is None else f for f in results.get("follow_steps", [])]
    timeouts = {
        who: [k for k in reach if not results[f"{who}_reached"][k]]
        for who in ("greedy", "planning")
    }
    edge = _at_edge()
    return {
        "seed": seed,
        "greedy_steps": greedy,
        "planning_steps": planning,
        "min_steps": bound,
        "from_above_fraction": results["from_above_fraction"],
        "default_above_fraction": results["default_above_fraction"],
        "greedy_mean": float(np.mean(greedy)),
        "planning_mean": float(np.mean(planning)),
        "bound_mean": float(np.mean([bound[k] for k in reach])) if reach else math.nan,
        "greedy_excess": excess(greedy),
        "planning_excess": excess(planning),
        "follower_excess": excess(follower) if follower else None,  # older runs: none
        "greedy_at_bound": count(greedy, lambda s, b: s == b),
        "planning_at_bound": count(planning, lambda s, b: s == b),
        "greedy_stalls": count(greedy, lambda s, b: s > STALL * b),
        "planning_stalls": count(planning, lambda s, b: s > STALL * b),
        **{f"{who}_timeouts": len(ks) for who, ks in timeouts.items()},
        **{
            f"{who}_timeouts_at_edge": sum(
                edge(results["trajectories"][who][k]["ball"][-1]) for k in ks
            )
            for who, ks in timeouts.items()
        },
    }


@functools.cache
def _at_edge():
    """Whether a ball position (x, y) lies at the end of its slides' range: the table's edge."""
    ranges = arm_ball.load(0).physics.named.model.jnt_range[list(arm_ball.BALL_JOINTS)]

    def test(ball: list[float]) -> bool:
        return bool(np.any(np.minimum(ball - ranges[:, 0], ranges[:, 1] - ball) < EDGE))

    return test


MEASURES = (
    "greedy_mean",
    "planning_mean",
    "bound_mean",
    "greedy_excess",
    "planning_excess",
    "follower_excess",
    "greedy_at_bound",
    "planning_at_bound",
    "greedy_stalls",
    "planning_stalls",
    "greedy_timeouts",
    "planning_timeouts",
    "greedy_timeouts_at_edge",
    "planning_timeouts_at_edge",
    "from_above_fraction",
    "default_above_fraction",
)


def over_seeds(entries: list[dict[str, Any]]) -> dict[str, Any]:
    """Each measure's mean over seeds and the half-width of its 95 % interval."""
    n = len(entries)
    t = T_975.get(n, 1.96)
    mean, interval = {}, {}
    for name in MEASURES:
        values = np.array([np.nan if e[name] is None else e[name] for e in entries])
        mean[name] = float(values.mean())
        interval[name] = float(t * values.std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan
    return {"mean": mean, "interval": interval}


def judged(
    entries: list[dict[str, Any]], mean: dict[str, float], setting: str = "table"
) -> dict[str, bool]:
    """Each target of TARGETS[setting], on this row."""
    measures = {
        "seeds": len(entries),
        "seeds_planning_below_greedy": sum(
            e["planning_excess"] < e["greedy_excess"] for e in entries
        ),
        "planning_excess": mean["planning_excess"],
        "greedy_excess": mean["greedy_excess"],
        "max_planning_stalls": max(e["planning_stalls"] for e in entries),
        "from_above": mean["from_above_fraction"],
        "min_from_above": min(e["from_above_fraction"] for e in entries),
        "default_above": mean["default_above_fraction"],
    }
    return {name: bool(test(measures)) for name, test in TARGETS[setting].items()}


WORKERS = min(2, os.cpu_count() or 1)
"""(row, seed) runs at once by default: one per core, each with its own server."""


def run_seeds(
    args: arm_ball_experiment.Args,
    seeds: tuple[int, ...],
    url: str | None = None,
    overrides: dict[str, Any] | None = None,
    rows: dict[str, dict[str, Any]] | None = None,
    workers: int = WORKERS,
) -> dict[str, Any]:
    """Every row for every seed; `overrides` (--agent) go over every row's settings. The
    runs are independent (each its own agent, learning and evaluation episodes), so up to
    `workers` go at once, each in a process of its own with its own server (or on `url`,
    if given); the results are the same as one after the other."""
    table: dict[str, Any] = {"rows": {}, "seeds": list(seeds)}
    settings = {
        name: merged(copy.deepcopy(s), overrides or {}) for name, s in (rows or ROWS).items()
    }
    runs = [
        dataclasses.replace(
            args,
            seed=seed,
            name=f"{arm_ball_experiment.runs_folder(args.setting)}/{name}/seed{seed}",
            agent=agent,
            video=False,
            learn_episodes=LEARN_EPISODES.get(name, args.learn_episodes),
        )
        for name, agent in settings.items()
        for seed in seeds
    ]
    results = _run_all(runs, url, workers)
    for name, agent in settings.items():
        entries = [entry(seed, results.pop(0)) for seed in seeds]
        stats = over_seeds(entries)
        table["rows"][name] = {
            "agent": agent,
            "seeds": entries,
            **stats,
            "targets": judged(entries, stats["mean"], args.setting),
        }
    table["targets_met_by"] = [
        name for name, row in table["rows"].items() if all(row["targets"].values())
    ]
    table["setting"] = args.setting
    folder = args.runs_dir / arm_ball_experiment.runs_folder(args.setting)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "results.json").write_text(json.dumps(table, indent=1) + "\n")
    (folder / "seeds.md").write_text(summary(table) + "\n")
    return table


def _run_all(
    runs: list[arm_ball_experiment.Args], url: str | None, workers: int
) -> list[dict[str, Any]]:
    """The results of `runs`, in order: finished ones read back, the rest run by up to
    `workers` processes."""
    results: list[dict[str, Any] | None] = [_finished(run) for run in runs]
    todo = [k for k, done in enumerate(results) if done is None]
    if todo and workers > 1:
        context = multiprocessing.get_context("spawn")  # no fork of a threaded process
        with ProcessPoolExecutor(min(workers, len(todo)), context, _start_worker, (url,)) as pool:
            for k, done in zip(todo, pool.map(_run_one, [runs[k] for k in todo]), strict=True):
                results[k] = done
    elif todo:
        with LocalServer() if url is None else contextlib.nullcontext(url) as here:
            for k in todo:
                results[k] = arm_ball_experiment.run(runs[k], here)
    return results


_worker_url: str | None = None
"""In a worker process: the server its runs use (its own, or the one given)."""


def _start_worker(url: str | None) -> None:
    """A worker process's start: point it at `url`, or start a server of its own that stops
    when the worker exits (and on its own should the worker be killed)."""
    global _worker_url
    if url is None:
        server = LocalServer()
        url = server.start()
        atexit.register(server.stop)
    _worker_url = url


def _run_one(run: arm_ball_experiment.Args) -> dict[str, Any]:
    return arm_ball_experiment.run(run, _worker_url)


def _finished(args: arm_ball_experiment.Args) -> dict[str, Any] | None:
    """The results of this (row, seed) if an earlier invocation ran it with the same settings
    (so that a long run can be resumed), else None; a ValueError, before anything runs, if
    its folder holds a run with other settings (an override, other episodes), which running
    would overwrite."""
    path = args.runs_dir / args.name / "results.json"
    if not path.exists():
        return None
    results = json.loads(path.read_text())
    ran = {k: v for k, v in results["args"].items() if k != "runs_dir"}  # moved: the same run
    ran.setdefault("setting", "table")  # runs from before the bowl
    if {k: v for k, v in dataclasses.asdict(args).items() if k != "runs_dir"} != ran:
        raise ValueError(
            f"{path.parent} holds a run with other settings; give another --runs-dir, or "
            "remove that folder to run it again"
        )
    return results


def summary(table: dict[str, Any]) -> str:
    """The table: per row, one line per seed and the mean with its 95 % interval; then the
    targets."""
    head = (
        "| row | seed | greedy | planning | bound | greedy excess | planning excess | "
        "ideal follower's excess | "
        "at bound (greedy, planning) | stalls (greedy, planning) | time-outs (greedy, planning) "
        "| of them, ball at the table's edge | from above | default above |"
    )
    lines = [head, "|" + "---|" * 14]
    for name, row in table["rows"].items():
        for e in row["seeds"]:
            lines.append(_line(name, str(e["seed"]), e, None))
        lines.append(_line(name, "mean ± 95 %", row["mean"], row["interval"]))
    for name, row in table["rows"].items():
        for target, met in row["targets"].items():
            lines.append(f"{name}: {target}: {'met' if met else 'not met'}")
    met = table["targets_met_by"]
    lines.append(f"all targets met by: {', '.join(met) if met else 'no row'}")
    return "\n".join(lines)


def _line(row: str, seed: str, values: dict, interval: dict | None) -> str:
    def cell(name: str, digits: int = 1, percent: bool = False) -> str:
        scale = 100 if percent else 1
        if values[name] is None or math.isnan(values[name]):
            return "-"  # not measured in this run
        text = f"{values[name] * scale:.{digits}f}"
        if interval is not None and not math.isnan(interval[name]):
            text += f" ± {interval[name] * scale:.{digits}f}"
        return text + (" %" if percent else "")

    count = 0 if interval is None else 1  # episodes: whole numbers per seed
    return (
        f"| {row} | {seed} | {cell('greedy_mean')} | {cell('planning_mean')} | "
        f"{cell('bound_mean')} | {cell('greedy_excess')} | {cell('planning_excess')} | "
        f"{cell('follower_excess')} | "
        f"{cell('greedy_at_bound', count)}, {cell('planning_at_bound', count)} | "
        f"{cell('greedy_stalls', count)}, {cell('planning_stalls', count)} | "
        f"{cell('greedy_timeouts', count)}, {cell('planning_timeouts', count)} | "
        f"{cell('greedy_timeouts_at_edge', count)}, {cell('planning_timeouts_at_edge', count)} | "
        f"{cell('from_above_fraction', 0, True)} | {cell('default_above_fraction', 0, True)} |"
    )
