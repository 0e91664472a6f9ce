"""`worldplan experiment probes`: where an episode fails, is the plan a poor optimum of its
own energy, or is the energy flat?

A task is run through the service as `worldplan run` runs it (the learner, with the
service's defaults and a named override). Every `every` steps, from episode `start` on and
once the cost-to-go is in the energy, the learner's weights (world model and J) are copied
over HTTP (`GET`/`PUT .../model`) into three twins on the same server that do not learn:
CEM (500 x 5, from the resting plan: a global search), IPOPT (100 iterations from the
learner's plan: is it a local optimum?) and a scorer with 0 iterations, which returns the
energy of the plan it is given. The scorer prices six plans from the same state: the
learner's, CEM's, IPOPT's, the resting plan and the two plans saturated at the action
bounds.

Per probe: the gap, the learner's energy minus the lower of CEM's and IPOPT's (above 0: a
solver found a better plan of the same energy), and the spread, the highest of the six
energies minus the lowest (near 0: every plan costs the same; nothing in the energy says
where to go), and whether a solver beat the learner by more than `BEATEN` of the spread.
The table splits the probes by whether their episode failed (return under `failed_below`).
A seed whose probes.json holds the same settings (the service's effective configuration,
the twins, the schedule) is read back, not run again.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from dm_control import suite

from worldplan.client import PlannerClient, StepReply
from worldplan.sims import runner

TWINS: dict[str, dict[str, Any]] = {
    "cem": {"solver": "cem"},
    "ipopt": {"solver": "ipopt", "iterations": 100},
    "score": {"iterations": 0},
}
"""Planner settings laid over the learner's for its three twins."""
PLANS = ("learner", "cem", "ipopt", "resting", "low", "high")


@dataclass
class Args:
    """Which task and seeds, how long, and how often to probe."""

    task: str = "pendulum-swingup"
    seeds: tuple[int, ...] = (0, 1, 2)
    episodes: int = 20
    steps: int | None = None
    """Stop each seed after this many simulator steps in all (None: whole episodes)."""
    start: int = 0
    """First episode probed."""
    every: int = 100
    """Steps between probes within an episode (the first at every // 2)."""
    failed_below: float = 50.0
    """An episode whose return is below this failed."""
    agent: dict[str, Any] = field(default_factory=dict)
    """A named override laid over the service's defaults (empty: the defaults)."""
    runs_dir: Path = Path("runs")

    def __post_init__(self) -> None:
        if tuple(self.task.split("-", 1)) not in suite.ALL_TASKS:
            raise ValueError(
                f"task={self.task!r}: not a dm-control task; give DOMAIN-TASK, e.g. "
                "pendulum-swingup"
            )
        for name in ("episodes", "every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)!r}: must be at least 1")
        if not 0 <= self.start < self.episodes:
            raise ValueError(f"start={self.start!r}: must be in 0..{self.episodes - 1}")


class Probe:
    """The twins of one learner, and the probes taken so far."""

    def __init__(self, client: PlannerClient, body: dict[str, Any], args: Args) -> None:
        self.client, self.args = client, args
        self.low = np.asarray(body["action_low"], dtype=float)
        self.high = np.asarray(body["action_high"], dtype=float)
        self.twins: dict[str, str] = {}
        try:
            for name, planner in TWINS.items():
                twin = runner.merged(body, {"learning": False, "planner": planner})
                self.twins[name] = client.create_agent(**twin)["agent_id"]
                client.wait_settled(self.twins[name])
        except BaseException:
            self.close()  # none is left on a shared server
            raise
        self.probes: list[dict[str, Any]] = []

    def __call__(
        self, agent: str, episode: int, steps: int, state: list[float], reply: StepReply
    ) -> None:
        args = self.args
        if (
            episode < args.start
            or steps % args.every != args.every // 2
            or not reply.value_in_energy
        ):
            return
        client, twins = self.client, self.twins
        weights = client.get_model(agent)
        for twin in twins.values():
            client.put_model(twin, weights)
        horizon = len(reply.plan)
        resting = np.tile(np.clip(0.0, self.low, self.high), (horizon, 1))
        plans = {
            "learner": reply.plan,
            "cem": client.plan(twins["cem"], state, resting).plan,
            "ipopt": client.plan(twins["ipopt"], state, reply.plan).plan,
            "resting": resting,
            "low": np.tile(self.low, (horizon, 1)),
            "high": np.tile(self.high, (horizon, 1)),
        }
        energies = {
            name: client.plan(twins["score"], state, plan).energy[0] for name, plan in plans.items()
        }
        # the energy the learner chose its plan by (its first action carries the exploration
        # noise, if any: then the scorer's energy of it differs)
        reported = min(e for e in reply.energy if e is not None)
        self.probes.append(
            {
                "episode": episode,
                "step": steps,
                "state": state,
                "energies": energies,
                "reported": reported,
            }
        )

    def close(self) -> None:
        for twin in self.twins.values():
            self.client.delete_agent(twin)


def args_from(flags: Any) -> Args:
    """The settings from `worldplan experiment probes`' flags."""
    if flags.tasks is not None and len(flags.tasks) != 1:
        raise ValueError(f"--tasks: probes runs one task, not {list(flags.tasks)}")
    defaults = Args()
    return Args(
        task=flags.tasks[0] if flags.tasks else defaults.task,
        seeds=flags.seeds or defaults.seeds,
        episodes=defaults.episodes if flags.episodes is None else flags.episodes,
        agent=flags.agent,
        runs_dir=flags.runs_dir,
    )


def run_one(args: Args, seed: int, url: str) -> dict[str, Any]:
    """One seed: the run's episode returns and its probes (probes.json in its folder), read
    back instead of run again when a run with the same settings left them."""
    domain, name = args.task.split("-", 1)
    folder = Path("probes") / args.task / f"seed{seed}"
    saved = args.runs_dir / folder / "probes.json"
    env = runner.load(domain, name, seed)
    body = runner.agent_body(env, seed, args.agent)
    env.close()
    settings = {
        "config": runner.effective_config(url, body),
        "twins": TWINS,
        "every": args.every,
        "start": args.start,
        "episodes": args.episodes,
        "steps": args.steps,
    }
    if saved.exists() and (out := json.loads(saved.read_text()))["settings"] == settings:
        return out
    with PlannerClient(url) as client:
        probe = Probe(client, body, args)
        try:
            result = runner.run(
                runner.Args(
                    domain=domain,
                    task=name,
                    episodes=args.episodes,
                    steps=args.steps,
                    seed=seed,
                    url=url,
                    name=str(folder),
                    runs_dir=args.runs_dir,
                    agent=args.agent,
                ),
                observe=probe,
            )
        finally:
            probe.close()
    out = {
        "settings": settings,
        "returns": [float(e["return"]) for e in result["episodes"]],
        "probes": probe.probes,
    }
    saved.write_text(json.dumps(out, indent=2) + "\n")
    return out


BEATEN = 0.1
"""A solver beat the learner when its plan's energy is lower by more than this fraction of
the spread."""


def measures(probe: dict[str, Any]) -> tuple[float, float]:
    """(gap, spread) of one probe: the learner's energy minus the better solver's, and the
    highest of its plans' energies minus the lowest."""
    e = probe["energies"]
    values = [e[name] for name in PLANS]
    return e["learner"] - min(e["cem"], e["ipopt"]), max(values) - min(values)


def run(args: Args, url: str) -> dict[str, Any]:
    """Every seed; the table's rows, written to probes/TASK/summary.json."""
    rows = []
    for seed in args.seeds:
        out = run_one(args, seed, url)
        returns = out["returns"]
        for failed in (True, False):
            chosen = [
                p for p in out["probes"] if (returns[p["episode"]] < args.failed_below) == failed
            ]
            if not chosen:
                continue
            gap, spread = np.array([measures(p) for p in chosen]).T
            learner = np.array([p["energies"]["learner"] for p in chosen])
            rows.append(
                {
                    "seed": seed,
                    "episodes": "failed" if failed else "the others",
                    "count": len({p["episode"] for p in chosen}),
                    "probes": len(chosen),
                    "energy": float(np.median(learner)),
                    "gap": float(np.median(gap)),
                    "gap_max": float(np.max(gap)),
                    "spread": float(np.median(spread)),
                    "beaten": float(np.mean(gap > BEATEN * spread)),
                }
            )
    table = {"task": args.task, "failed_below": args.failed_below, "rows": rows}
    folder = args.runs_dir / "probes" / args.task
    (folder / "summary.json").write_text(json.dumps(table, indent=2) + "\n")
    return table


def summary(table: dict[str, Any]) -> str:
    """The markdown table: per seed, failed episodes against the others."""
    lines = [
        f"{table['task']}: probes of the learner's energy (episodes failed: return under "
        f"{table['failed_below']:g})",
        "| seed | episodes | count | probes | median energy | median gap | largest gap | "
        f"median spread | beaten by over {BEATEN:g} of the spread |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in table["rows"]:
        lines.append(
            f"| {r['seed']} | {r['episodes']} | {r['count']} | {r['probes']} | "
            f"{r['energy']:.2f} | {r['gap']:.3g} | {r['gap_max']:.3g} | {r['spread']:.3g} | "
            f"{r['beaten']:.0%} |"
        )
    return "\n".join(lines)
