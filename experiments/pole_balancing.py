"""`worldplan experiment pole-balancing`: section 4 of the paper on dm-control's cartpole.

Binary reinforcement as in the paper's source task: 1 while the pole stays within 12 degrees
of upright and the cart short of the end of its rail, 0 at a failure, which ends the trial;
the cart-pole then restarts near upright. No time limit, control step 0.01 s, look-ahead
N = 4, the world model learned online from scratch with a weight-decayed smoothed twin
supplying the plan gradients. After learning, 10 evaluation runs with learning frozen; and
a baseline that moves the cart at random. The results also hold the linear case of the
look-ahead (`experiments/pole_horizon.py`): which N could hold the cart at all.
"""

from __future__ import annotations

import json
import math
import os
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MUJOCO_GL", "disable")

from tqdm import tqdm  # noqa: E402

from worldplan.client import PlannerClient  # noqa: E402
from worldplan.experiments import pole_horizon  # noqa: E402
from worldplan.sims.figures import pyplot, save_figure  # noqa: E402
from worldplan.sims.pole import failure  # noqa: E402
from worldplan.sims.pole import load as environment  # noqa: E402
from worldplan.sims.runner import flatten, merged  # noqa: E402

TRACE_STEPS = 2000
"""Steps of the first evaluation run recorded in the results (lean, cart position)."""


@dataclass
class Args:
    """The experiment's settings (defaults as in the paper where it gives them)."""

    seed: int = 0
    balance_steps: int = 20_000
    """A trial this long counts as balanced."""
    max_failures: int = 50
    """Learning stops after this many failures if no trial was balanced."""
    evaluation_runs: int = 10
    baseline_runs: int = 100
    runs_dir: Path = Path("runs")
    agent: dict[str, Any] = field(
        # The best of the settings tried so far; it does not yet balance (docs/results/status.md).
        default_factory=lambda: {
            "preset": "paper",  # the paper's planner and energy: fixed steps, no cost-to-go
            "model": {
                "hidden_sizes": [32],
                "activation": "softplus",
                "binary_reinforcement": True,
                "reinforcement_from_state": True,
                "smoothing_weight_decay": 0.01,
                "learning_rate": 3e-3,
                "updates_per_transition": 2,
            },
            "planner": {
                "horizon": 4,
                "iterations": 10,
                "step_size": 1e4,
                "exploration_noise": 0.2,
            },
        }
    )


def trial(env: Any, act, limit: int) -> int:
    """Run one trial from a fresh random start; return the steps before failure (or limit).

    `act(state, reinforcement, terminal)` answers the next action (None when terminal).
    """
    time_step = env.reset()
    action = act(flatten(time_step.observation), None, False)
    for step in range(1, limit + 1):
        time_step = env.step(np.asarray(action))
        if time_step.last():  # the task's failure signal (no time limit)
            act(flatten(time_step.observation), time_step.reward, True)
            return step - 1
        action = act(flatten(time_step.observation), time_step.reward, False)
    act(flatten(time_step.observation), time_step.reward, True)
    return limit


def args_from(flags: Any) -> Args:
    """The settings from `worldplan experiment pole-balancing`'s flags."""
    return Args(
        seed=flags.seed,
        max_failures=flags.max_failures,
        runs_dir=flags.runs_dir,
        agent=merged(Args().agent, flags.agent),
    )


def run(args: Args, url: str) -> dict[str, Any]:
    """Learn, evaluate and compare with the random baseline; write results.json."""
    body = {"state_dim": 5, "action_dim": 1, "seed": args.seed, **args.agent}
    with PlannerClient(url) as planner:
        learner, failures, learn_steps, lengths = _learn(planner, body, args)
        evaluation, causes, trace = _evaluate(planner, learner, args)
        planner.delete_agent(learner)  # leave a shared service as it was found
    rng = np.random.default_rng(args.seed)
    baseline = [
        trial(
            environment(args.seed + 5000 + k),
            lambda *_: rng.uniform(-1.0, 1.0, 1).tolist(),
            args.balance_steps,
        )
        for k in tqdm(range(args.baseline_runs), desc="random baseline", unit="run")
    ]
    print("the linear case: costs at N = 4 and N = 100 (a few seconds)", file=sys.stderr)
    results = {
        "failures_to_learn": failures,
        "learn_steps": learn_steps,
        "balanced_while_learning": bool(lengths and lengths[-1] >= args.balance_steps),
        "trial_lengths": lengths,
        "eval_steps": evaluation,
        "eval_balanced": sum(s >= args.balance_steps for s in evaluation),
        "eval_failures": causes,
        "eval_trace": trace,
        "random_baseline_mean_steps": float(np.mean(baseline)),
        "linear_horizon": pole_horizon.analysis(environment(args.seed)),
        "args": {**asdict(args), "runs_dir": str(args.runs_dir)},
    }
    folder = args.runs_dir / "pole-balancing"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    _plot(folder / "trials.png", results, args.balance_steps)
    return results


def _learn(planner: PlannerClient, body: dict[str, Any], args: Args) -> tuple:
    """Trials until one balances or `max_failures` failed: the learner, the failures, the
    steps learned from and each trial's length."""
    env = environment(args.seed)
    learner = planner.create_agent(**body)["agent_id"]
    planner.wait_settled(learner)  # plan times of compiled code from the first step
    failures, learn_steps, lengths = 0, 0, []
    with planner.stream(learner) as stream, tqdm(desc="learning", unit="trial") as bar:

        def act(state, reinforcement, terminal):
            return stream.step(state, reinforcement, terminal).action

        while failures < args.max_failures:
            steps = trial(env, act, args.balance_steps)
            learn_steps += steps
            lengths.append(steps)
            bar.update()
            bar.set_postfix(failures=failures, last=steps)
            if steps >= args.balance_steps:
                break
            failures += 1
    return learner, failures, learn_steps, lengths


def _evaluate(planner: PlannerClient, learner: str, args: Args) -> tuple:
    """`evaluation_runs` trials of the learner frozen (`evaluate` steps: its plans played as
    they are, without exploration noise, nothing learned): their lengths, how each failed,
    and the first run's trace."""
    evaluation, causes = [], []
    trace: dict[str, list[float]] = {"cart_position": [], "cart_velocity": [], "lean": []}
    with planner.stream(learner) as stream:

        def act(state, reinforcement, terminal):
            if not evaluation and len(trace["lean"]) < TRACE_STEPS:  # the first run
                trace["cart_position"].append(state[0])
                trace["cart_velocity"].append(state[3])
                trace["lean"].append(math.atan2(state[2], state[1]))
            return stream.step(state, reinforcement, terminal, evaluate=True).action

        for k in tqdm(range(args.evaluation_runs), desc="evaluation", unit="run"):
            env = environment(args.seed + 1000 + k)
            evaluation.append(trial(env, act, args.balance_steps))
            causes.append(failure(env.physics))
    return evaluation, causes, trace


def summary(results: dict[str, Any]) -> str:
    """One line: failures to learn, steps balanced, the random baseline, where the files are."""
    folder = Path(results["args"]["runs_dir"]) / "pole-balancing"
    return (
        f"failures to learn: {results['failures_to_learn']} "
        f"({results['learn_steps']} steps); evaluation: {results['eval_balanced']} of "
        f"{len(results['eval_steps'])} runs balanced, steps {results['eval_steps']}; "
        f"random baseline: {results['random_baseline_mean_steps']:.1f} steps on average; "
        f"{pole_horizon.summary(results['linear_horizon'])}; "
        f"results in {folder / 'results.json'}, plot in {folder / 'trials.png'}"
    )


def _plot(path: Path, results: dict[str, Any], balance_steps: int) -> None:
    """Steps balanced per learning trial and per evaluation run, against the random baseline."""
    plt = pyplot()

    figure, axes = plt.subplots(1, 3, figsize=(15, 3.6))
    lengths, evaluation = results["trial_lengths"], results["eval_steps"]
    axes[0].plot(range(1, len(lengths) + 1), lengths, "o-", ms=3, label="learning trial")
    axes[1].bar(range(1, len(evaluation) + 1), evaluation, label="frozen evaluation run")
    for axis in axes[:2]:
        axis.axhline(balance_steps, color="green", ls="--", label="balanced")
        axis.axhline(results["random_baseline_mean_steps"], color="red", ls=":", label="random")
        axis.set(yscale="log")
        axis.legend(fontsize=8)
    axes[0].set(xlabel="trial", ylabel="steps before failure", title="Learning")
    axes[1].set(xlabel="evaluation run", title="Evaluation (learning frozen)")
    trace = results["eval_trace"]
    seconds = np.arange(len(trace["lean"])) * 0.01
    axes[2].plot(seconds, np.degrees(trace["lean"]), label="lean (degrees)")
    axes[2].plot(seconds, trace["cart_position"], label="cart position (m)")
    axes[2].plot(seconds, trace["cart_velocity"], label="cart velocity (m/s)")
    axes[2].set(xlabel="time (s)", title="Evaluation run 1")
    axes[2].legend(fontsize=8)
    save_figure(figure, path)
