"""`worldplan experiment suite`: eight dm-control tasks through the service with its
defaults, three seeds each, beside TD-MPC2's published 100k scores and a random policy.

Each (task, seed) is one `worldplan run` (the runner, over HTTP) whose results land in
runs/suite/DOMAIN-TASK/seedS/; a run whose results exist with the same budget and the same
effective agent configuration (the service's defaults filled in) is not run again, so the
experiment can be spread over several invocations (`--tasks`, `--seeds`).
A task's score is the mean over its seeds of each seed's last five episode returns.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from dm_control import suite
from filelock import FileLock

from worldplan.sims import runner

TDMPC2_100K: dict[str, float] = {
    "cartpole-balance": 997.8,
    "cartpole-balance_sparse": 1000.0,
    "cartpole-swingup": 839.4,
    "pendulum-swingup": 724.0,
    "ball_in_cup-catch": 981.2,
    "finger-spin": 947.5,
    "reacher-easy": 936.9,
    "cheetah-run": 519.1,
}
"""TD-MPC2's episode return at 100,000 environment steps, the mean of its three seeds, from
the results CSVs of github.com/nicklashansen/tdmpc2 (results/ and results/tdmpc2/: rows
step = 100000). Chosen for variety: sparse rewards (balance_sparse, pendulum, ball_in_cup),
contacts (ball_in_cup, finger), more than one action (reacher 2, finger 2, cheetah 6) and
locomotion (cheetah)."""
LAST_EPISODES = 5
PER_SEED = ("eval", "wall_s", "plan_ms", "calibration")
"""What results.json keeps per seed besides the learning returns (`seeds`): the frozen
agent's returns, the learning's wall time in seconds, its median plan time in ms, and J
beside the realized cost-to-go over the last five episodes (`_calibration`)."""
EPISODE_KEYS = (
    "return",
    "steps",
    "first_state",
    "last_state",
    "mean_abs_action",
    "value",
    "realized",
)
"""What returns.json keeps of each episode besides its return (the runner's results.json,
with its per-step trace, is large): where an episode started and ended, how hard it
pushed, and J beside the cost-to-go the episode realized (`sims/calibration.py`)."""


@dataclass
class Args:
    """Which tasks and seeds, and for how long."""

    tasks: tuple[str, ...] = tuple(TDMPC2_100K)
    seeds: tuple[int, ...] = (0, 1, 2)
    steps: int = 100_000
    """Simulator steps per (task, seed)."""
    action_repeat: int = 1
    eval_episodes: int = 10
    """Episodes of the frozen agent after learning, per seed (TD-MPC2's scores are such
    evaluation episodes); 0 for screens that read the learning episodes only."""
    agent: dict[str, Any] = field(default_factory=dict)
    """A named override laid over the service's defaults (empty: the defaults)."""
    runs_dir: Path = Path("runs")

    def __post_init__(self) -> None:
        for task in self.tasks:
            if task not in TDMPC2_100K:
                raise ValueError(f"tasks: {task!r} is not one of {sorted(TDMPC2_100K)}")


def _split(task: str) -> tuple[str, str]:
    domain, name = task.split("-", 1)
    return domain, name


def _settings(args: Args, task: str, seed: int, url: str) -> dict[str, Any]:
    """What makes a run the same run: the budget and the agent's effective configuration,
    every default filled in by the service (so a changed default is a different run)."""
    domain, name = _split(task)
    env = suite.load(domain, name, task_kwargs={"random": seed})
    config = runner.effective_config(url, runner.agent_body(env, seed, args.agent))
    settings = {"steps": args.steps, "action_repeat": args.action_repeat, "config": config}
    if args.eval_episodes:  # runs saved before evaluation episodes existed had none
        settings["eval_episodes"] = args.eval_episodes
    return settings


def args_from(flags: Any) -> Args:
    """The settings from `worldplan experiment suite`'s flags."""
    return Args(
        tasks=flags.tasks or tuple(TDMPC2_100K),
        seeds=flags.seeds or Args().seeds,
        steps=flags.steps,
        action_repeat=flags.action_repeat,
        eval_episodes=flags.eval_episodes,
        agent=flags.agent,
        runs_dir=flags.runs_dir,
    )


def run_one(args: Args, task: str, seed: int, url: str) -> dict[str, Any]:
    """One (task, seed): its episode returns, the frozen agent's returns and what the run
    cost (`PER_SEED`), from the saved run if its settings match."""
    folder = args.runs_dir / "suite" / task / f"seed{seed}"
    saved = folder / "returns.json"
    settings = _settings(args, task, seed, url)
    if saved.exists():
        data = json.loads(saved.read_text())
        if data["settings"] == settings or _same_run(
            data["settings"],
            settings,
            _settings(replace(args, agent={}), task, seed, url),
        ):
            return data
    domain, name = _split(task)
    result = runner.run(
        runner.Args(
            domain=domain,
            task=name,
            episodes=-(-args.steps // 1000),
            steps=args.steps,
            seed=seed,
            url=url,
            name=str(Path("suite") / task / f"seed{seed}"),
            runs_dir=args.runs_dir,
            agent=args.agent,
            action_repeat=args.action_repeat,
            eval_episodes=args.eval_episodes,
        )
    )
    learning = result["episodes"]
    data = {
        "settings": settings,
        "returns": [float(e["return"]) for e in learning],
        "eval": [float(e["return"]) for e in result["evaluation"]],
        "episodes": [{key: e[key] for key in EPISODE_KEYS} for e in learning],
        "wall_s": float(sum(e["wall_s"] for e in learning)),
        "plan_ms": float(np.nanmedian(result["trace"]["plan_ms"])),
        "calibration": _calibration(learning),
    }
    saved.write_text(json.dumps(data) + "\n")
    return data


def _calibration(episodes: list[dict[str, Any]]) -> list[float] | None:
    """[J, realized]: the means over the last five episodes of the mean J the replies
    reported at their states and of the cost-to-go the episodes realized from them (None if
    any of them has none): J far below what failing episodes cost is an optimistic J."""
    last = episodes[-LAST_EPISODES:]
    if not last or any(e["value"] is None for e in last):
        return None
    return [float(np.mean([e[key] for e in last])) for key in ("value", "realized")]


def _same_run(saved: Any, current: Any, defaults: Any) -> bool:
    """Whether settings saved by a run are `current`, where a setting the saved run lacks
    is the same if it holds its default (`defaults`: the settings without the override): a
    setting added to the service after the run, at the value that does what the service
    did before."""
    if not isinstance(saved, dict) or not isinstance(current, dict):
        return saved == current
    if set(saved) - set(current):
        return False  # a setting the service no longer has
    for key, value in current.items():
        default = defaults.get(key) if isinstance(defaults, dict) else None
        if key not in saved:
            if value != default:
                return False
        elif not _same_run(saved[key], value, default):
            return False
    return True


def score(returns_by_seed: dict[str, list[float]]) -> float:
    """Mean over seeds of each seed's mean return over its last five episodes."""
    return float(np.mean([np.mean(r[-LAST_EPISODES:]) for r in returns_by_seed.values()]))


def _score(entry: dict[str, Any]) -> None:
    """A task's scores beside TD-MPC2's: the last learning episodes', and the frozen
    agent's (the mean of each seed's evaluation episodes, averaged over seeds) when every
    seed has them; what the seeds cost, in hours of this machine and median milliseconds."""
    target = 0.9 * entry["tdmpc2_100k"]
    entry["score"] = score(entry["seeds"])
    entry["within_10_percent"] = bool(entry["score"] >= target)
    evaluated = entry.get("eval", {})
    if evaluated and all(evaluated.get(seed) for seed in entry["seeds"]):
        entry["eval_score"] = float(np.mean([np.mean(evaluated[s]) for s in entry["seeds"]]))
        entry["eval_within_10_percent"] = bool(entry["eval_score"] >= target)
    else:
        entry.pop("eval_score", None)
        entry.pop("eval_within_10_percent", None)
    walls = entry.get("wall_s", {})
    if walls:
        entry["hours"] = float(sum(walls.values()) / 3600)
        steps = entry["settings"]["steps"]
        entry["step_ms"] = float(np.median([1e3 * w / steps for w in walls.values()]))
        entry["plan_ms_median"] = float(np.median(list(entry["plan_ms"].values())))
    judged = [c for c in entry.get("calibration", {}).values() if c is not None]
    if judged:
        entry["value_realized"] = np.mean(judged, axis=0).tolist()
    else:
        entry.pop("value_realized", None)


def run(args: Args, url: str) -> dict[str, Any]:
    """Run what is missing; write runs/suite/results.json and curves.png. Invocations may run
    side by side into one runs folder (other tasks or seeds): each merges what it ran into
    results.json under a file lock, re-read there, so none overwrites another's seeds."""
    folder = args.runs_dir / "suite"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "results.json"
    overrides = {"steps": args.steps, "action_repeat": args.action_repeat, "agent": args.agent}
    if args.eval_episodes:
        overrides["eval_episodes"] = args.eval_episodes
    for task in args.tasks:
        runs = {str(seed): run_one(args, task, seed, url) for seed in args.seeds}
        with FileLock(folder / ".results.lock"):
            results = _read(path)
            entry = results["tasks"].setdefault(task, {"seeds": {}})
            if entry.get("settings") not in (None, overrides):
                for key in ("seeds", *PER_SEED):  # other settings: not comparable
                    entry[key] = {}
            entry["settings"] = overrides
            entry["tdmpc2_100k"] = TDMPC2_100K[task]
            if "random" not in entry:
                entry["random"] = float(np.mean(runner.random_returns(*_split(task))))
            for key, column in (("seeds", "returns"), *((key, key) for key in PER_SEED)):
                found = {s: r[column] for s, r in runs.items() if column in r}  # older: no cost
                merged = {**entry.get(key, {}), **found}
                entry[key] = dict(sorted(merged.items(), key=lambda item: int(item[0])))
            _score(entry)
            _write(path, results, args.runs_dir)  # after every task: resumable
    with FileLock(folder / ".results.lock"):
        results = _read(path)
        _write(path, results, args.runs_dir)
        _plot(folder / "curves.png", results)
    return results


def _read(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text()) if path.exists() else {"tasks": {}}


def _write(path: Path, results: dict[str, Any], runs_dir: Path) -> None:
    """results.json with the tasks in the suite's own order, whichever invocations ran which."""
    order = list(TDMPC2_100K)
    results["tasks"] = dict(sorted(results["tasks"].items(), key=lambda i: order.index(i[0])))
    results["runs_dir"] = str(runs_dir)
    partial = path.with_suffix(".json.tmp")
    partial.write_text(json.dumps(results, indent=2) + "\n")
    partial.replace(path)  # a reader never sees half a file


def summary(results: dict[str, Any]) -> str:
    """A table row per task: score (seeds), the frozen agent's, random, TD-MPC2 at 100k, and
    what the task cost."""
    lines = [
        "| task | score (mean of seeds' last 5) | seeds | frozen agent (mean of seeds) | "
        "random | TD-MPC2 100k | hours | step ms | plan ms | J / realized cost-to-go |"
    ]
    lines.append("|---|---|---|---|---|---|---|---|---|---|")
    met, frozen_met, hours = 0, 0, 0.0
    for task, entry in results["tasks"].items():
        per_seed = [np.mean(r[-LAST_EPISODES:]) for r in entry["seeds"].values()]
        spread = ", ".join(f"{v:.0f}" for v in per_seed)
        frozen = f"{entry['eval_score']:.1f}" if "eval_score" in entry else ""
        cost = (
            f"{entry['hours']:.2f} | {entry['step_ms']:.2f} | {entry['plan_ms_median']:.2f}"
            if "hours" in entry
            else " | | "
        )
        judged = entry.get("value_realized")
        calibrated = "" if judged is None else f"{judged[0]:.2f} / {judged[1]:.2f}"
        lines.append(
            f"| {task} | {entry['score']:.1f} | {spread} | {frozen} | {entry['random']:.1f} | "
            f"{entry['tdmpc2_100k']:.1f} | {cost} | {calibrated} |"
        )
        met += entry["within_10_percent"]
        frozen_met += entry.get("eval_within_10_percent", False)
        hours += entry.get("hours", 0.0)
    folder = Path(results["runs_dir"]) / "suite"
    lines.append(
        f"within 10 % of TD-MPC2's 100k score on {met} of {len(results['tasks'])} tasks "
        f"({frozen_met} frozen); {hours:.2f} hours of learning; results in "
        f"{folder / 'results.json'}, curves in {folder / 'curves.png'}"
    )
    return "\n".join(lines)


def _plot(path: Path, results: dict[str, Any]) -> None:
    plt = runner.pyplot()
    tasks = list(results["tasks"])
    columns = min(4, len(tasks))
    rows = -(-len(tasks) // columns)
    figure, axes = plt.subplots(rows, columns, figsize=(4.5 * columns, 3.4 * rows), squeeze=False)
    for axis, task in zip(axes.ravel(), tasks, strict=False):
        entry = results["tasks"][task]
        for seed, returns in entry["seeds"].items():
            steps = np.arange(1, len(returns) + 1) * 1000
            axis.plot(steps, returns, "o-", ms=2, lw=1, label=f"seed {seed}")
        axis.axhline(entry["tdmpc2_100k"], color="green", ls="--", lw=0.8, label="TD-MPC2 100k")
        axis.axhline(entry["random"], color="grey", ls=":", lw=0.8, label="random")
        axis.set(title=task, xlabel="environment steps", ylabel="episode return", ylim=(0, 1000))
        axis.legend(fontsize=6)
    for axis in axes.ravel()[len(tasks) :]:
        axis.set_visible(False)
    runner.save_figure(figure, path)
