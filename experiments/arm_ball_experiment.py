"""`worldplan experiment arm-ball`: section 3 of the paper, a robot arm approaching a ball.

Through the service, like any simulator: an agent learns its recurrent world model (which
must infer the ball's unobserved velocity) and its experience network online; then frozen
copies of what it learned are compared on the same seeded episodes:
- greedy: look-ahead N = 1, which follows the ball (Fig. 4);
- planning: look-ahead N = 4, which predicts the ball and cuts the corner (Fig. 5);
- from above: the objective replaced at run time through PUT .../objective, no network
  retrained, iterations doubled (Fig. 6). As the paper puts it, "before the arm was to
  approach the ball, the energy was minimal if the arm reached a position exactly above the
  ball": an objective whose minimum is the hand hovering over the ball, then, once the hand
  is over it, one whose minimum is the ball itself with the hand kept over it.
Each episode is also measured against the fewest steps any controller could take in it
(`experiments/arm_ball_bound.py`). Writes `runs/arm-ball/results.json` and PNG figures.

`run_seeds` (`--seeds 0-4`) repeats it for several seeds and for each row of ROWS (the
paper's settings, and the project's present defaults), and writes one table: per seed and
the mean over seeds with a 95 % interval, against the targets of TARGETS.
"""

from __future__ import annotations

import copy
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from worldplan.client import PlannerClient
from worldplan.experiments.arm_ball_bound import follow_steps, min_steps
from worldplan.sims.arm_ball import load
from worldplan.sims.figures import pyplot, save_figure
from worldplan.sims.runner import agent_body, flatten, merged

BALL_HEIGHT = 0.04
"""Height of the ball's centre above the table."""
EVALUATION_SEED = 10_000
"""Evaluation episodes of seed S use seeds from EVALUATION_SEED + 100 S on; learning uses
seeds from S (`Args.seed`)."""
MOVING = 0.003
"""A ball that moved more than this (m) in a step still rolls."""


def paper_agent() -> dict[str, Any]:
    """The paper's settings: Elman model, experience network, N = 4, 9 iterations,
    g(tau) = 1.3^tau, step size 0.05 * 0.9^tau. The model also sees each step's observed
    change (`observe_change`): trained by gradient descent, the Elman context alone
    predicted the ball's next position barely better than "it stays where it is"."""
    return {
        "preset": "paper",  # fixed steps, no cost-to-go; the settings below on top
        "model": {
            "kind": "elman",
            "observe_change": True,
            "reinforcement_from_state": True,
            "learning_rate": 3e-3,
            "updates_per_transition": 2,
        },
        "planner": {
            "horizon": 4,
            "iterations": 9,
            "step_size": 0.05,
            "step_decay": 0.9,
            "exploration_noise": 0.02,
        },
        "objective": {"stage_weight_base": 1.3},
        "experience": {"enabled": True},
    }


def _hand_at(
    height: float, horizontal: float, vertical: float, base: float = 1.3
) -> dict[str, Any]:
    """Energy terms minimal with the hand exactly over the ball at `height`, the squared
    horizontal offset weighted `horizontal` and the squared height error `vertical`, each
    stage weighted base^tau (the agent's own stage weights: the paper's 1.3 by default); no
    reinforcement term. State: hand x, y, z, hand angle, ball x, y."""
    g = {"stage_weight_base": base}
    return {
        **g,
        "reinforcement_weight": 0.0,
        "terms": [
            {"coefficients": [1, 0, 0, 0, -1, 0], "weight": horizontal, **g},
            {"coefficients": [0, 1, 0, 0, 0, -1], "weight": horizontal, **g},
            {"coefficients": [0, 0, 1, 0, 0, 0], "target": height, "weight": vertical, **g},
        ],
    }


def hover_objective(height: float, base: float = 1.3) -> dict[str, Any]:
    """First phase of the approach from above: the hand exactly over the ball, `height` up
    (out of contact), the height weighted more than the offset so the hand stays up."""
    return _hand_at(height, horizontal=1.0, vertical=5.0, base=base)


def descent_objective(base: float = 1.3) -> dict[str, Any]:
    """Second phase: the hand at the ball's centre, the offset weighted more than the
    height so that the hand stays over the ball on its way down."""
    return _hand_at(BALL_HEIGHT, horizontal=3.0, vertical=1.0, base=base)


class FromAbove:
    """The approach from above, driven through PUT .../objective: hover over the ball,
    descend once the observed hand is within `switch_offset` of being over it, and hover
    again should the rolling ball leave it more than `tolerance` off on the way down. Both
    objectives weigh their stages by `base`^tau, the agent's own objective's."""

    def __init__(
        self,
        planner: PlannerClient,
        agent: str,
        height: float,
        switch_offset: float,
        tolerance: float,
        base: float = 1.3,
    ) -> None:
        self.planner, self.agent = planner, agent
        self.height, self.switch_offset, self.tolerance = height, switch_offset, tolerance
        self.base = base
        self.descending = False

    def start(self) -> None:
        """Before an episode: hover first."""
        self.planner.set_objective(self.agent, **hover_objective(self.height, self.base))
        self.descending = False

    def observe(self, state: list[float]) -> None:
        """After each observation: descend once the hand is over the ball, hover again if
        it is no longer."""
        offset = float(np.linalg.norm(np.subtract(state[:2], state[4:6])))
        if not self.descending and offset <= self.switch_offset:
            self.planner.set_objective(self.agent, **descent_objective(self.base))
            self.descending = True
        elif self.descending and offset > self.tolerance:
            self.planner.set_objective(self.agent, **hover_objective(self.height, self.base))
            self.descending = False


@dataclass
class Args:
    """The experiment's settings."""

    seed: int = 0
    learn_episodes: int = 60
    eval_episodes: int = 30
    hover_height: float = 0.16
    """Height of the hand over the ball while it aligns (0.12 m from the ball's centre,
    out of contact)."""
    switch_offset: float = 0.02
    """Horizontal offset (m) at which the approach from above starts its descent."""
    above_tolerance: float = 0.04
    """Horizontal hand-ball offset (m) within which the hand counts as above the ball: the
    ball's radius."""
    above_steps: int = 3
    """The hand must be above the ball over this many steps before contact."""
    runs_dir: Path = Path("runs")
    name: str = "arm-ball"
    """The folder under `runs_dir` the results and figures go to."""
    video: bool = False
    """Also render the episode of `approaches.png`, for each strategy, as `approaches.gif`
    (MuJoCo offscreen rendering: needs $MUJOCO_GL=egl or osmesa before dm_control loads)."""
    agent: dict[str, Any] = field(default_factory=paper_agent)
    setting: str = "table"
    """The ball's: "table" (the paper's, rolling to rest) or "bowl" (circling without rest,
    faster than the hand: `sims.arm_ball`)."""


def episode(
    env: Any, stream: Any, trace: bool = False, objective: FromAbove | None = None
) -> dict[str, Any]:
    """One episode through the stream: steps to reach the ball, and what happened.
    With `objective`, it sees every observation before the agent plans from it."""
    time_step = env.reset()
    state = flatten(time_step.observation)
    if objective is not None:
        objective.start()
        objective.observe(state)
    reply = stream.step(state, None, False)
    hands, balls, ball_errors, ball_moves = [state[:3]], [state[4:6]], [], []
    poses = [env.physics.data.qpos.copy()]  # for replaying the episode in a video
    while not time_step.last():
        predicted = reply.predicted_states[0]
        time_step = env.step(np.asarray(reply.action))
        state = flatten(time_step.observation)
        ball_errors.append(float(np.linalg.norm(np.subtract(predicted[4:6], state[4:6]))))
        ball_moves.append(float(np.linalg.norm(np.subtract(balls[-1], state[4:6]))))
        hands.append(state[:3])
        balls.append(state[4:6])
        poses.append(env.physics.data.qpos.copy())
        if objective is not None and not time_step.last():
            objective.observe(state)
        reply = stream.step(state, [float(time_step.reward)], time_step.last())
    result = {
        "steps": len(hands) - 1,
        "reached": env.physics.reached(),
        "ball_error": float(np.mean(ball_errors)),
        # Against the guess that the ball stays where it is: below 1 once the model infers
        # the hidden velocity.
        "ball_error_ratio": float(np.sum(ball_errors) / max(np.sum(ball_moves), 1e-12)),
        # The same over the steps where the ball still rolls: once it has stopped, any model
        # error counts against a zero move and the ratio above overstates the error.
        "ball_error_ratio_moving": _ratio_where(
            ball_errors, ball_moves, np.asarray(ball_moves) > MOVING
        ),
    }
    if trace:
        result["hand"], result["ball"], result["qpos"] = hands, balls, poses
    return result


def _ratio_where(errors: list[float], moves: list[float], where: np.ndarray) -> float | None:
    """sum(errors) / sum(moves) over the steps `where` is true; None if there are none."""
    if not where.any():
        return None
    return float(np.sum(np.asarray(errors)[where]) / np.sum(np.asarray(moves)[where]))


def from_above(result: dict[str, Any], tolerance: float, steps: int) -> bool:
    """Whether the hand was over the ball, higher than its centre, in the last `steps` steps
    before contact."""
    if not result["reached"]:
        return False
    hand, ball = np.asarray(result["hand"]), np.asarray(result["ball"])
    last = slice(-steps - 1, -1)
    offsets = np.linalg.norm(hand[last, :2] - ball[last], axis=1)
    heights = hand[last, 2] - BALL_HEIGHT
    return bool(np.all(offsets <= tolerance) and np.all(heights > 0))


def args_from(flags: Any) -> Args:
    """The settings from `worldplan experiment arm-ball`'s flags (one seed; `--seeds` runs
    `arm_ball_seeds` over them)."""
    return Args(
        seed=flags.seed,
        learn_episodes=Args.learn_episodes if flags.episodes is None else flags.episodes,
        video=flags.video,
        runs_dir=flags.runs_dir,
        agent=merged(paper_agent(), flags.agent),
        setting=flags.setting,
        name=runs_folder(flags.setting),
    )


def runs_folder(setting: str) -> str:
    """Where a setting's runs go under the runs folder: arm-ball (the table), arm-ball-bowl."""
    return "arm-ball" if setting == "table" else f"arm-ball-{setting}"


def run(args: Args, url: str) -> dict[str, Any]:
    """Learn, compare greedy and planning, switch the objective; write results and plots."""
    body = agent_body(load(args.seed, setting=args.setting), args.seed, args.agent)
    seeds = [EVALUATION_SEED + 100 * args.seed + k for k in range(args.eval_episodes)]
    with PlannerClient(url) as planner:
        runs = _strategies(planner, body, args, seeds)
    results = _measured(args, seeds, runs)
    folder = args.runs_dir / args.name
    folder.mkdir(parents=True, exist_ok=True)
    greedy, planning, above = runs["greedy"], runs["planning"], runs["from above"]
    results["refinement"] = runs["refinement"]
    results["trajectories"] = _trajectories(greedy, planning, above)
    (folder / "results.json").write_text(json.dumps(results) + "\n")
    _plot(folder, results, greedy, planning, above, runs["refinement"])
    if args.video:
        _video(folder / "approaches.gif", _shown_episode(results), seeds, greedy, planning, above)
    return results


def _strategies(
    planner: PlannerClient, body: dict[str, Any], args: Args, seeds: list[int]
) -> dict[str, Any]:
    """Learn online, then run each strategy on frozen copies over the evaluation `seeds`;
    every agent made is deleted again (a shared service is left as it was found)."""
    created: list[str] = []
    learning, body, weights = _learned(planner, body, args, created)

    def frozen(horizon: int, iterations: int, step_scale: float = 1.0, record=False) -> str:
        settings = copy.deepcopy(body)
        settings["planner"].update(horizon=horizon, iterations=iterations, record_plans=record)
        if settings["planner"].get("step_size") is not None:  # Adam's steps: as they are
            settings["planner"]["step_size"] *= step_scale
        settings["planner"]["exploration_noise"] = 0.0
        settings["learning"] = False
        agent = planner.create_agent(**settings)["agent_id"]
        created.append(agent)
        planner.wait_settled(agent)
        planner.put_model(agent, weights)
        return agent

    def evaluate(agent: str, name: str, objective: FromAbove | None = None) -> list:
        with planner.stream(agent) as stream:
            return [
                episode(load(seed, setting=args.setting), stream, trace=True, objective=objective)
                for seed in tqdm(seeds, desc=name, unit="episode")
            ]

    iterations, horizon = body["planner"]["iterations"], body["planner"]["horizon"]
    # Greedy again, its step size scaled by the planning energy's total stage weight over
    # its own, so that both move the hand about as far per iteration: what is left of the
    # difference is prediction.
    base = body["objective"]["stage_weight_base"]
    scale = sum(base**tau for tau in range(1, horizon + 1)) / base
    runs: dict[str, Any] = {
        "learning": learning,
        "scale": scale,
        "greedy": evaluate(frozen(1, iterations), "greedy"),
        "planning": evaluate(frozen(horizon, iterations), "planning"),
        "greedy, matched step": evaluate(frozen(1, iterations, scale), "greedy, matched step"),
    }
    switched = frozen(horizon, 2 * iterations)
    runs["default objective"] = evaluate(switched, "default objective, doubled iterations")
    approach = FromAbove(
        planner,
        switched,
        args.hover_height,
        args.switch_offset,
        args.above_tolerance,
        base,  # the agent's own stage weights
    )
    runs["from above"] = evaluate(switched, "from above", approach)
    runs["untouched"] = planner.get_model(switched) == weights
    recording, rollout = frozen(horizon, iterations, record=True), frozen(horizon, 0)
    start = flatten(load(seeds[0], setting=args.setting).reset().observation)
    runs["refinement"] = plan_refinement(planner, recording, rollout, start)
    runs["agent"] = body
    for agent in created:
        planner.delete_agent(agent)
    return runs


def _learned(planner: PlannerClient, body: dict[str, Any], args: Args, created: list) -> tuple:
    """Learn online over `args.learn_episodes`: the episodes, every setting of the learner
    (the defaults filled in) and its weights; the learner's id joins `created`."""
    learner = planner.create_agent(**body)["agent_id"]
    created.append(learner)
    planner.wait_settled(learner)  # plan times of compiled code from the first step
    body = planner.get_agent(learner)["config"]
    env = load(args.seed, setting=args.setting)
    with planner.stream(learner) as stream:
        learning = [
            episode(env, stream)
            for _ in tqdm(range(args.learn_episodes), desc="learning", unit="episode")
        ]
    return learning, body, planner.get_model(learner)


def _measured(args: Args, seeds: list[int], runs: dict[str, Any]) -> dict[str, Any]:
    """The numbers of results.json: steps of each strategy, the bound, the from-above
    fractions."""

    def fraction(results: list[dict[str, Any]]) -> float:
        hits = [from_above(r, args.above_tolerance, args.above_steps) for r in results]
        return float(np.mean(hits))

    greedy, planning, matched = runs["greedy"], runs["planning"], runs["greedy, matched step"]
    greedy_steps = [r["steps"] for r in greedy]
    planning_steps = [r["steps"] for r in planning]
    bound = [min_steps(seed, setting=args.setting) for seed in seeds]  # None: timed out
    fewest = [math.inf if b is None else b for b in bound]
    reachable = [b for b in bound if b is not None]
    return {
        "greedy_steps": greedy_steps,
        "planning_steps": planning_steps,
        "greedy_reached": [r["reached"] for r in greedy],
        "planning_reached": [r["reached"] for r in planning],
        "greedy_mean_steps": float(np.mean(greedy_steps)),
        "planning_mean_steps": float(np.mean(planning_steps)),
        "planning_to_greedy": float(np.mean(planning_steps) / np.mean(greedy_steps)),
        "planning_faster_fraction": float(np.mean(np.less(planning_steps, greedy_steps))),
        "min_steps": bound,
        "follow_steps": [follow_steps(seed, args.setting) for seed in seeds],  # None: timed out
        "min_mean_steps": float(np.mean(reachable)) if reachable else None,
        "greedy_at_min": int(np.sum(np.equal(greedy_steps, fewest))),
        "planning_at_min": int(np.sum(np.equal(planning_steps, fewest))),
        # no controller can take fewer steps than the bound: beating greedy is possible only
        # where greedy took more
        "faster_fraction_bound": float(np.mean(np.greater(greedy_steps, fewest))),
        "greedy_matched_step_scale": runs["scale"],
        "greedy_matched_steps": [r["steps"] for r in matched],
        "greedy_matched_mean_steps": float(np.mean([r["steps"] for r in matched])),
        "from_above_fraction": fraction(runs["from above"]),
        "default_above_fraction": fraction(runs["default objective"]),
        "from_above_steps": [r["steps"] for r in runs["from above"]],
        "default_doubled_steps": [r["steps"] for r in runs["default objective"]],
        "models_untouched_by_the_switch": runs["untouched"],
        "learning": runs["learning"],
        "eval_seeds": seeds,
        "args": {**asdict(args), "runs_dir": str(args.runs_dir)},
    }


def summary(results: dict[str, Any]) -> str:
    """One line: mean steps of both strategies, their ratio, the from-above fractions."""
    fewest = "-" if results["min_mean_steps"] is None else f"{results['min_mean_steps']:.1f}"
    return (
        f"steps to reach the ball: greedy {results['greedy_mean_steps']:.1f}, planning "
        f"{results['planning_mean_steps']:.1f} on average (ratio "
        f"{results['planning_to_greedy']:.2f}; planning faster in "
        f"{results['planning_faster_fraction']:.0%} of the episodes; greedy with a matched "
        f"step size {results['greedy_matched_mean_steps']:.1f}; fewest steps any controller "
        f"could take {fewest} on average, planning at that bound in "
        f"{results['planning_at_min']} of {len(results['min_steps'])} episodes, greedy in "
        f"{results['greedy_at_min']}: no controller is faster than greedy in more than "
        f"{results['faster_fraction_bound']:.0%}); hand above the ball "
        f"before contact: {results['from_above_fraction']:.0%} from above, "
        f"{results['default_above_fraction']:.0%} with the default objective; "
        f"results and figures in {Path(results['args']['runs_dir']) / results['args']['name']}"
    )


def plan_refinement(
    planner: PlannerClient, recording: str, rollout: str, state: list[float]
) -> dict[str, Any]:
    """Fig. 3b: the initial plan and every optimised plan of the first step from `state`,
    as hand paths predicted by the learned model: `recording` (the frozen agent, with
    `planner.record_plans`) answers the descent's iterates, and `rollout` (its twin with no
    iterations) each iterate's predicted states."""
    result = planner.plan(recording, state)
    paths = [
        np.vstack(
            [state[:3], np.asarray(planner.plan(rollout, state, plan).predicted_states)[:, :3]]
        ).tolist()
        for plan in result.plans
    ]
    return {"paths": paths, "ball": list(state[4:6]), "energies": result.energy}


def _shown_episode(results: dict[str, Any]) -> int:
    """The evaluation episode the figures show: where planning gains most over greedy."""
    return int(np.argmax(np.subtract(results["greedy_steps"], results["planning_steps"])))


def _video(path: Path, episode: int, seeds: list[int], *runs: list[dict[str, Any]]) -> None:
    """Replay one episode of each strategy from its recorded joint positions, rendered by
    the side camera, side by side; a strategy that reached the ball holds its last frame."""
    from PIL import Image, ImageDraw

    panels = []
    for name, results in zip(("greedy", "planning", "from above"), runs, strict=True):
        physics = load(seeds[episode]).physics
        frames = []
        for qpos in results[episode]["qpos"]:
            physics.data.qpos[:] = qpos
            physics.forward()
            frame = Image.fromarray(physics.render(200, 240, camera_id="side"))
            ImageDraw.Draw(frame).text((6, 4), f"{name}: {len(frames)}", fill="white")
            frames.append(frame)
        panels.append(frames)
    length = max(len(frames) for frames in panels)
    movie = []
    for k in range(length):
        frame = Image.new("RGB", (3 * 240, 200))
        for column, frames in enumerate(panels):
            frame.paste(frames[min(k, len(frames) - 1)], (240 * column, 0))
        movie.append(frame.quantize(colors=255))
    movie[0].save(path, save_all=True, append_images=movie[1:], duration=50, loop=0)


def _trajectories(*runs: list[dict[str, Any]]) -> dict[str, Any]:
    names = ("greedy", "planning", "from_above")
    return {
        name: [{key: np.round(r[key], 4).tolist() for key in ("hand", "ball")} for r in results]
        for name, results in zip(names, runs, strict=True)
    }


def _plot(folder: Path, results, greedy, planning, above, refinement) -> None:
    """learning.png, refinement.png (Fig. 3b), steps.png (per episode, against the bound)
    and approaches.png (Figs. 4-6)."""
    plt = pyplot()
    _plot_learning(plt, folder, results["learning"])
    _plot_refinement(plt, folder, refinement)
    _plot_steps(plt, folder, results)
    _plot_approaches(plt, folder, results, (greedy, planning, above))


def _plot_learning(plt, folder: Path, learning: list[dict]) -> None:
    """learning.png: steps to the ball and the ball's relative prediction error per episode."""
    figure, axes = plt.subplots(1, 2, figsize=(10, 3.4))
    axes[0].plot([r["steps"] for r in learning], "o-", ms=3)
    axes[0].set(xlabel="learning episode", ylabel="steps to reach the ball", title="Learning")
    axes[1].plot([r["ball_error_ratio"] for r in learning], "o-", ms=3)
    axes[1].axhline(1.0, color="grey", ls=":", label="'the ball stays put'")
    axes[1].set(
        xlabel="learning episode",
        ylabel="error / ball's own step",
        yscale="log",
        title="Ball prediction error, relative",
    )
    axes[1].legend(fontsize=8)
    save_figure(figure, folder / "learning.png")


def _plot_refinement(plt, folder: Path, refinement: dict) -> None:
    """refinement.png (Fig. 3b): the predicted hand path of each intermediate plan."""
    figure, axis = plt.subplots(figsize=(5, 4))
    colours = plt.cm.viridis(np.linspace(0, 1, len(refinement["paths"])))
    for k, (path, colour) in enumerate(zip(refinement["paths"], colours, strict=True)):
        path = np.asarray(path)
        label = "initial plan" if k == 0 else ("optimised" if k == len(colours) - 1 else None)
        axis.plot(path[:, 0], path[:, 1], "o-", color=colour, ms=3, label=label)
    axis.plot(*refinement["ball"], "ro", ms=10, label="ball")
    points = np.vstack([np.asarray(p)[:, :2] for p in refinement["paths"]] + [refinement["ball"]])
    low, high = points.min(axis=0), points.max(axis=0)
    centre, half = (low + high) / 2, (high - low).max() / 2 + 0.05
    axis.set(
        xlim=(centre[0] - half, centre[0] + half),
        ylim=(centre[1] - half, centre[1] + half),
        xlabel="x (m)",
        ylabel="y (m)",
        title="Plan refinement (Fig. 3b): predicted hand paths",
        aspect="equal",
    )
    axis.legend(fontsize=8)
    save_figure(figure, folder / "refinement.png")


def _plot_steps(plt, folder: Path, results: dict) -> None:
    """steps.png: greedy's and planning's steps per evaluation episode, against the bound."""
    figure, axis = plt.subplots(figsize=(10, 3.4))
    bound = np.array([np.nan if b is None else b for b in results["min_steps"]])
    order = np.argsort(bound)
    episodes = np.arange(1, len(order) + 1)
    axis.plot(
        episodes,
        bound[order],
        "k_",
        ms=12,
        mew=2,
        label="fewest steps any controller could take",
    )
    axis.plot(
        episodes, np.asarray(results["greedy_steps"])[order], "o", mfc="none", label="greedy, N = 1"
    )
    label = f"planning, N = {_horizon(results)}"
    axis.plot(episodes, np.asarray(results["planning_steps"])[order], "x", label=label)
    axis.set(
        xlabel="evaluation episode (by its bound)",
        ylabel="steps to reach the ball",
        title="Steps per episode against the bound",
    )
    axis.legend(fontsize=8)
    save_figure(figure, folder / "steps.png")


def _horizon(results: dict) -> int:
    """The planning strategy's chain length."""
    return results["args"]["agent"]["planner"]["horizon"]


def _plot_approaches(plt, folder: Path, results: dict, strategies: tuple) -> None:
    """approaches.png (Figs. 4-6): one evaluation episode under each strategy, from the top."""
    episode = _shown_episode(results)
    figure, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    for axis, name, runs in zip(
        axes,
        ("greedy, N = 1", f"planning, N = {_horizon(results)}", "from above"),
        strategies,
        strict=True,
    ):
        hand, ball = np.asarray(runs[episode]["hand"]), np.asarray(runs[episode]["ball"])
        axis.plot(hand[:, 0], hand[:, 1], "o-", ms=2, label="hand (top view)")
        axis.plot(ball[:, 0], ball[:, 1], "s-", ms=2, color="red", label="ball")
        axis.set(
            xlim=(-0.1, 0.9),
            ylim=(-0.75, 0.75),
            xlabel="x (m)",
            ylabel="y (m)",
            aspect="equal",
            title=f"{name}: {runs[episode]['steps']} steps",
        )
        inset = axis.inset_axes([0.62, 0.04, 0.36, 0.3])
        inset.plot(np.asarray(hand)[:, 2], color="C0")
        inset.axhline(BALL_HEIGHT, color="red", lw=0.8)
        inset.set_title("hand height", fontsize=7)
        inset.tick_params(labelsize=6)
        axis.legend(fontsize=7, loc="upper left")
    figure.suptitle(f"Evaluation episode {episode + 1} (seed {results['eval_seeds'][episode]})")
    save_figure(figure, folder / "approaches.png")
