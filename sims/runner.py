"""`worldplan run DOMAIN TASK`: any dm-control suite task, or any Gymnasium environment
(`worldplan run gym:ENV_ID`), driven through the service.

One readable script with a typed `Args` (the cleanrl habit). The task's observation dict is
flattened into the state, its reward, scaled from `reward_range` into [0, 1], is the
reinforcement, the agent is sized from the task's specs and action bounds and learns online
from scratch. Without `--url` the
service is started on a free loopback port and stopped afterwards; either way the runner
talks to it over HTTP, as any user's simulator would.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MUJOCO_GL", "disable")  # no rendering: no OpenGL context wanted

from dm_control import suite  # noqa: E402
from tqdm import tqdm  # noqa: E402

from worldplan.client import LocalServer, PlannerClient, StepReply, version  # noqa: E402
from worldplan.sims import tasks  # noqa: E402
from worldplan.sims.calibration import calibration  # noqa: E402
from worldplan.sims.figures import pyplot, save_figure  # noqa: E402
from worldplan.sims.gym_env import PREFIX, GymEnvironment  # noqa: E402

RANDOM_EPISODES = 5
"""Episodes of random actions behind the baseline of a run's results and plot."""


@dataclass
class Args:
    """What to run."""

    domain: str
    """dm-control suite domain, e.g. cartpole; or gym:ENV_ID, e.g. gym:Pendulum-v1."""
    task: str | None = None
    """Task of a dm-control domain, e.g. balance (none for a Gymnasium environment)."""
    episodes: int = 3
    """Episodes to run (unless `steps` ends the run first)."""
    steps: int | None = None
    """Stop after this many environment steps in all."""
    seed: int = 0
    """Seeds the task's randomness and the agent."""
    url: str | None = None
    """A running worldplan service; None starts one on loopback."""
    name: str | None = None
    """Run folder under `runs_dir`; default DOMAIN-TASK."""
    runs_dir: Path = Path("runs")
    """Where results.json and the plots go."""
    agent: dict[str, Any] = field(default_factory=dict)
    """Extra fields of the agent-creation body (model, planner, objective, experience)."""
    action_repeat: int = 1
    """Simulator steps each action is held for (PlaNet, Dreamer and TD-MPC2 use 2-8). The
    service sees one transition per action, with the mean reward over the repeat as its
    reinforcement; returns and budgets count simulator steps."""
    eval_episodes: int = 0
    """Episodes of the frozen agent after the learning ones (`evaluate` steps: the receding
    horizon kept, no exploration noise, nothing learned), as TD-MPC2 reports its scores;
    they do not count against `steps`."""
    reward_range: tuple[float, float] = (0.0, 1.0)
    """The lowest and highest reward per step; the service's reinforcement is the reward
    scaled from this range into its [0, 1] (clipped). dm-control's rewards are in [0, 1]
    already; Gymnasium environments do not declare theirs (Pendulum-v1: -16.3 to 0)."""

    def __post_init__(self) -> None:
        if not isinstance(self.action_repeat, int) or not 1 <= self.action_repeat <= 100:
            raise ValueError(f"action_repeat={self.action_repeat!r}: must be an integer 1-100")
        if not isinstance(self.eval_episodes, int) or not 0 <= self.eval_episodes <= 1000:
            raise ValueError(f"eval_episodes={self.eval_episodes!r}: must be an integer 0-1000")
        low, high = self.reward_range
        if not (np.isfinite(low) and np.isfinite(high) and low < high):
            raise ValueError(f"reward_range={self.reward_range!r}: must be finite, low < high")
        if self.domain.startswith(PREFIX) == (self.task is not None):
            raise ValueError(
                f"task={self.task!r}: a dm-control domain needs a task, gym:ENV_ID takes none"
            )

    @property
    def label(self) -> str:
        """The task's name in folders and titles: DOMAIN-TASK, or gym-ENV_ID."""
        if self.task is None:
            return self.domain.replace(":", "-", 1)
        return f"{self.domain}-{self.task}"

    def reinforcement(self, rewards: list[float]) -> float:
        """The mean reward over an action's simulator steps, scaled into [0, 1]."""
        low, high = self.reward_range
        return float(np.clip((np.mean(rewards) - low) / (high - low), 0.0, 1.0))


def load(domain: str, task: str | None, seed: int) -> Any:
    """A dm_env environment: the dm-control suite task, one of the project's own
    (`sims.tasks.TASKS`: arm_ball reach, pole balance), or the Gymnasium environment named
    gym:ENV_ID, seeded."""
    if domain.startswith(PREFIX):
        return GymEnvironment.make(domain.removeprefix(PREFIX), seed)
    if (domain, task) in tasks.TASKS:
        return tasks.load(domain, task, seed)
    return suite.load(domain, task, task_kwargs={"random": seed})


def flatten(observation: dict[str, Any]) -> list[float]:
    """The observation dict of a dm-control task as one state vector, in key order."""
    return np.concatenate(
        [np.ravel(np.asarray(v, dtype=float)) for v in observation.values()]
    ).tolist()


def merged(settings: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    """Agent settings with `extra` laid over them, section by section: `{"planner":
    {"horizon": 8}}` changes the horizon and keeps the other planner settings."""
    out = dict(settings)
    for key, value in extra.items():
        base = out.get(key)
        out[key] = (
            {**base, **value} if isinstance(base, dict) and isinstance(value, dict) else value
        )
    return out


def agent_body(env: Any, seed: int, extra: dict[str, Any]) -> dict[str, Any]:
    """The POST /v1/agents body sized from the task's specs."""
    spec = env.action_spec()
    state_dim = sum(int(np.prod(s.shape)) for s in env.observation_spec().values())
    return {
        "state_dim": state_dim,
        "action_dim": int(np.prod(spec.shape)),
        "action_low": np.ravel(spec.minimum).tolist(),
        "action_high": np.ravel(spec.maximum).tolist(),
        "seed": seed,
        **extra,
    }


def effective_config(url: str, body: dict[str, Any]) -> dict[str, Any]:
    """The configuration the service at `url` makes of the creation `body`, every default
    filled in (an agent is created and deleted to ask): what makes two runs the same run."""
    with PlannerClient(url) as client:
        info = client.create_agent(**body)
        client.delete_agent(info["agent_id"])
    return info["config"]


Observer = Callable[[str, int, int, list[float], StepReply], None]
"""Told of every reply within an episode: (agent id, episode, its steps so far, the state
sent, the reply). Experiments probe the agent with it between steps."""


def run(args: Args, observe: Observer | None = None) -> dict[str, Any]:
    """Run the episodes; write results.json and plots; return the results."""
    env = load(args.domain, args.task, args.seed)
    name = args.name or args.label
    folder = args.runs_dir / name
    folder.mkdir(parents=True, exist_ok=True)
    trace: dict[str, list[float]] = {"model_error": [], "plan_ms": []}
    server = LocalServer() if args.url is None else nullcontext(args.url)
    with server as url, PlannerClient(url) as planner:
        print(f"{name}: creating the agent on {url}", file=sys.stderr, flush=True)
        created = planner.create_agent(**agent_body(env, args.seed, args.agent))
        agent = created["agent_id"]
        try:
            if created["statistics"]["jit_pending"]:
                print(
                    f"{name}: waiting for the server to compile its kernels to C (the first "
                    "run of a shape only: the server caches them)",
                    file=sys.stderr,
                    flush=True,
                )
            planner.wait_settled(agent)  # plan times of compiled code from the first step
            discount = created["config"]["value"]["discount"]
            episodes = _learn(env, planner, agent, args, name, trace, observe, discount)
            total = sum(e["steps"] for e in episodes)
            evaluation = [
                _episode(env, planner, agent, args, total, None, None, k, None, discount, True)
                for k in range(args.eval_episodes)
            ]
            statistics = planner.get_agent(agent)["statistics"]
        finally:
            planner.delete_agent(agent)  # a run leaves nothing on a shared server
    results = {
        "args": {**asdict(args), "runs_dir": str(args.runs_dir)},
        "agent_config": created["config"],
        "version": version(),
        "commit": _commit(),
        "finished": datetime.now(UTC).isoformat(timespec="seconds"),
        "episodes": episodes,
        "evaluation": evaluation,
        "environment_steps": total,
        "statistics": statistics,
        "trace": trace,
        "folder": str(folder),
    }
    print(f"{name}: five episodes of random actions, the baseline", file=sys.stderr, flush=True)
    results["random_return"] = float(np.mean(random_returns(args.domain, args.task)))
    env.close()
    if (folder / "results.json").exists():
        print(f"{name}: replacing the earlier results in {folder}", file=sys.stderr, flush=True)
    (folder / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    settings = json.dumps(args.agent) if args.agent else "the service's defaults"
    title = f"{args.label}, seed {args.seed}, {settings}"
    if args.action_repeat > 1:
        title += f", action repeat {args.action_repeat}"
    _plot(folder, episodes, trace, title, results["random_return"])
    return results


def _learn(env, planner, agent, args, name, trace, observe, discount) -> list[dict[str, Any]]:
    """The learning episodes, until `args.episodes` or `args.steps` ends them, each with its
    wall time, under one progress bar (`discount`: J's, for the episodes' calibration)."""
    episodes: list[dict[str, Any]] = []
    total = 0
    episode_steps = getattr(env, "episode_steps", None) or 1000  # dm-control's: 1000
    limit = args.steps if args.steps is not None else args.episodes * episode_steps
    with tqdm(total=limit, unit="step", desc=name) as progress:
        for episode in range(args.episodes):
            if args.steps is not None and total >= args.steps:
                break
            started = time.perf_counter()
            result = _episode(
                env, planner, agent, args, total, trace, progress, episode, observe, discount
            )
            total += result["steps"]
            result["wall_s"] = time.perf_counter() - started
            episodes.append(result)
    return episodes


def random_returns(
    domain: str, task: str, episodes: int = RANDOM_EPISODES, seed: int = 0
) -> list[float]:
    """Returns of uniformly random actions, one per simulator step: the floor every learner
    must clear."""
    env = load(domain, task, seed)
    spec, rng, returns = env.action_spec(), np.random.default_rng(seed), []
    for _ in range(episodes):
        time_step, total = env.reset(), 0.0
        while not time_step.last():
            time_step = env.step(rng.uniform(spec.minimum, spec.maximum))
            total += float(time_step.reward)
        returns.append(total)
    env.close()
    return returns


def _commit() -> str | None:
    """The git commit of this checkout, with "+dirty" for uncommitted changes (None outside
    a git checkout)."""
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=here,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return commit + ("+dirty" if dirty else "")


def _episode(
    env, planner, agent, args, total, trace, progress, episode, observe, discount, evaluate=False
) -> dict[str, Any]:
    """One episode: step the task with the service's actions until it ends. Besides the
    return, it keeps the first and the last state and the mean |action| per simulator step
    (in the action's units): where an episode failed, whether the plan sat still or moved;
    and the mean J the replies reported beside the mean cost-to-go the episode realized
    from the same states at J's `discount` (`calibration`). `evaluate`: an episode of
    the frozen agent, after `total` learning steps, neither budgeted, traced nor shown."""
    time_step = env.reset()
    first = flatten(time_step.observation)
    reply = planner.step(agent, first, None, evaluate=evaluate)
    episode_return, steps, action_size = 0.0, 0, 0.0
    values, energies = [reply.value], []
    budget = None if evaluate else args.steps
    while not time_step.last() and (budget is None or total + steps < budget):
        rewards = []
        for _ in range(args.action_repeat):
            time_step = env.step(np.asarray(reply.action))
            rewards.append(float(time_step.reward))
            if time_step.last():
                break
        steps += len(rewards)
        episode_return += sum(rewards)
        action_size += float(np.mean(np.abs(reply.action))) * len(rewards)
        state = flatten(time_step.observation)
        reply = planner.step(
            agent,
            state,
            args.reinforcement(rewards),
            terminal=time_step.last() and time_step.discount == 0,  # the task ended
            truncated=time_step.last() and time_step.discount != 0,  # its time limit
            evaluate=evaluate,
        )
        energies.append(reply.stage_energy)
        values.append(reply.value)
        if evaluate:
            continue
        if observe is not None and reply.action is not None:
            observe(agent, episode, steps, state, reply)
        trace["model_error"].append(reply.model_error if reply.model_error is not None else np.nan)
        trace["plan_ms"].append(reply.solve_ms)
        progress.update(len(rewards))
        if steps % 50 < len(rewards):
            progress.set_postfix(
                episode=episode,
                ret=f"{episode_return:.1f}",
                err=f"{trace['model_error'][-1]:.3f}",
                plan_ms=f"{reply.solve_ms:.2f}",
            )
    terminal = time_step.last() and time_step.discount == 0
    judged = calibration(values, energies, discount, terminal)
    return {
        "episode": episode,
        "return": episode_return,
        "steps": steps,
        "end_step": total + steps,
        "first_state": first,
        "last_state": flatten(time_step.observation),
        "mean_abs_action": action_size / max(steps, 1),
        "value": None if judged is None else judged["value"],
        "realized": None if judged is None else judged["realized"],
    }


def _plot(
    folder: Path,
    episodes: list[dict[str, Any]],
    trace: dict[str, list[float]],
    title: str,
    random_return: float,
) -> None:
    """Return per episode against simulator steps (beside a random policy's), model error
    and plan time per step, and J against the cost-to-go each episode realized, as PNG;
    `title` names the task and the settings."""
    plt = pyplot()
    figure, axes = plt.subplots(1, 4, figsize=(17, 3.8))
    axes[0].plot([e["end_step"] for e in episodes], [e["return"] for e in episodes], "o-")
    axes[0].axhline(random_return, color="grey", linestyle=":", label="random actions")
    axes[0].set(xlabel="simulator steps", ylabel="episode return", title="Learning curve")
    axes[0].set_ylim(bottom=min(0.0, random_return, *(e["return"] for e in episodes)))
    axes[0].legend(loc="best", fontsize="small")
    axes[1].plot(trace["model_error"])
    axes[1].set(xlabel="actions", ylabel="model error", yscale="log", title="World model error")
    axes[2].plot(trace["plan_ms"])
    axes[2].set(xlabel="actions", ylabel="plan time, ms", title="Plan time")
    axes[2].set_ylim(bottom=0)
    judged = [e for e in episodes if e["value"] is not None]
    ends = [e["end_step"] for e in judged]
    axes[3].plot(ends, [e["value"] for e in judged], "o-", ms=3, label="J at its states")
    axes[3].plot(ends, [e["realized"] for e in judged], "s--", ms=3, label="realized")
    axes[3].set(xlabel="simulator steps", ylabel="cost-to-go, mean over an episode")
    axes[3].set(title="J against the realized cost-to-go")
    axes[3].legend(loc="best", fontsize="small")
    figure.suptitle(title, fontsize="medium")
    save_figure(figure, folder / "learning.png")
