"""The `worldplan` command line: serve the planner, run simulators, write the contract, bench."""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
from pathlib import Path

from worldplan.client import version
from worldplan.experiments import EXPERIMENTS


def _json_object(text: str) -> dict:
    """An --agent value: a JSON object."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(f"not JSON ({exc}): {text!r}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object of agent settings: {text!r}")
    return value


class _Help(argparse.ArgumentDefaultsHelpFormatter):
    """--help shows each option's default, where it has one its help does not name."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        quiet = action.default is None or action.default is False
        if quiet or action.default is argparse.SUPPRESS or "default" in text:
            return text
        return super()._get_help_string(action) or ""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="worldplan",
        description=__doc__,
        formatter_class=_Help,
    )
    parser.add_argument("--version", action="version", version=f"worldplan {version()}")
    commands = parser.add_subparsers(dest="command", required=True)
    _serve_command(commands)
    _openapi_command(commands)
    _run_command(commands)
    _agent_command(commands)
    _experiment_command(commands)
    _bench_command(commands)
    return parser


def _serve_command(commands) -> None:
    """`worldplan serve`: its flags, each over a WORLDPLAN_* variable."""
    serve = commands.add_parser(
        "serve", help="run the planning service (uvicorn)", formatter_class=_Help
    )
    serve.add_argument("--host", default=None, help="default 127.0.0.1 or $WORLDPLAN_HOST")
    serve.add_argument("--port", type=int, default=None, help="default 8000 or $WORLDPLAN_PORT")
    serve.add_argument(
        "--workers",
        type=int,
        default=None,
        help="uvicorn worker processes: 1, as agents live in one process, unless --ray",
    )
    serve.add_argument("--log-level", default=None, help="uvicorn log level")
    _store_flags(serve)
    _security_flags(serve)


def _store_flags(serve) -> None:
    """Where `worldplan serve` keeps its agents, and how."""
    serve.add_argument(
        "--data",
        default=None,
        help="folder of the agents' SQLite store, or :memory: (default "
        "$WORLDPLAN_DATA, else ~/.local/share/worldplan)",
    )
    serve.add_argument(
        "--database",
        default=None,
        help="store the agents in this PostgreSQL database (postgresql://user@host:port/name) "
        "instead of the SQLite file in --data: one that every node of a cluster reaches",
    )
    serve.add_argument(
        "--ray",
        nargs="?",
        const="local",
        default=None,
        metavar="ADDRESS",
        help="run each agent in a Ray actor of its own (a process with its own GIL, placed by "
        "Ray); alone, start a Ray instance here; with HOST:PORT of a head (or auto), join that "
        "cluster",
    )
    serve.add_argument(
        "--synchronous",
        choices=["NORMAL", "FULL"],
        default=None,
        help="SQLite synchronous: NORMAL survives a killed process, FULL a power loss too "
        "(default NORMAL)",
    )


def _security_flags(serve) -> None:
    """Who may reach `worldplan serve`, what each tenant may ask of it, how long an idle
    agent stays in memory."""
    serve.add_argument(
        "--tokens",
        default=None,
        metavar="FILE",
        help="bearer tokens, one `TENANT TOKEN` per line (tenant admin sees every agent); "
        "each tenant sees only its own agents. Without tokens the server binds loopback only",
    )
    serve.add_argument(
        "--insecure",
        action="store_true",
        default=None,
        help="serve without tokens on a non-loopback --host or with --ray (anyone who reaches "
        "the port may do anything)",
    )
    serve.add_argument(
        "--idle-seconds",
        type=float,
        default=None,
        help="a stored agent unused this long is snapshotted and leaves memory, to come back "
        "at its next request (default 600)",
    )
    serve.add_argument(
        "--tenant-max-agents", type=int, default=None, help="agents one tenant may have at once"
    )
    serve.add_argument(
        "--tenant-creations-per-minute",
        type=int,
        default=None,
        help="agents one tenant may create a minute (past it: 429 with Retry-After)",
    )
    serve.add_argument("--ssl-certfile", default=None, help="TLS: the certificate (PEM)")
    serve.add_argument("--ssl-keyfile", default=None, help="TLS: its private key (PEM)")


def _openapi_command(commands) -> None:
    """`worldplan openapi`."""
    spec = commands.add_parser(
        "openapi", help="write the OpenAPI contract generated from the app", formatter_class=_Help
    )
    spec.add_argument("--output", type=Path, default=Path("openapi/openapi.json"))


def _run_command(commands) -> None:
    """`worldplan run DOMAIN TASK` and `worldplan run gym:ENV_ID`."""
    run = commands.add_parser(
        "run",
        help="run a dm-control suite task or a Gymnasium environment through the service",
        formatter_class=_Help,
    )
    run.add_argument(
        "domain", help="suite domain, e.g. cartpole; arm_ball or pole (the paper's); or gym:ENV_ID"
    )
    run.add_argument("task", nargs="?", default=None, help="task of the domain, e.g. balance")
    run.add_argument("--episodes", type=int, default=3, help="episodes to run")
    run.add_argument(
        "--steps",
        type=int,
        default=None,
        help="stop after this many simulator steps in all (default: the episodes' length)",
    )
    run.add_argument("--seed", type=int, default=0, help="seeds the task and the agent")
    run.add_argument("--url", default=None, help="a running service; default: start one")
    run.add_argument("--name", default=None, help="run folder under runs/")
    run.add_argument(
        "--action-repeat",
        type=int,
        default=1,
        help="simulator steps per action (default 1: dm-control's own step)",
    )
    run.add_argument(
        "--eval-episodes",
        type=int,
        default=0,
        help="episodes of the frozen agent after learning (no noise, nothing learned)",
    )
    run.add_argument(
        "--reward-range",
        type=_reward_range,
        default=(0.0, 1.0),
        help="LOW,HIGH: the reward per step, scaled from this into the service's [0, 1] "
        "(Gymnasium does not declare it; e.g. --reward-range=-16.3,0 for gym:Pendulum-v1)",
    )
    run.add_argument(
        "--agent",
        type=_json_object,
        default={},
        help='extra agent fields as JSON, e.g. \'{"planner": {"horizon": 8}}\'',
    )


def _agent_command(commands) -> None:
    """`worldplan agent export|import`."""
    agent = commands.add_parser(
        "agent", help="export an agent to a snapshot file, or import one", formatter_class=_Help
    )
    agent.add_argument("action", choices=["export", "import"])
    agent.add_argument("target", help="export: the agent id; import: the snapshot file")
    agent.add_argument("--url", default="http://127.0.0.1:8000", help="the service")
    agent.add_argument(
        "--output", type=Path, default=None, help="export: the file (default agent-ID.npz)"
    )


def _experiment_command(commands) -> None:
    """`worldplan experiment NAME`."""
    experiment = commands.add_parser(
        "experiment", help="reproduce an experiment of the paper", formatter_class=_Help
    )
    experiment.add_argument("name", choices=list(EXPERIMENTS))
    experiment.add_argument("--seed", type=int, default=0, help="seeds the task and the agent")
    experiment.add_argument(
        "--seeds",
        type=_seeds,
        default=None,
        help="suite: seeds, e.g. 0-2 or 0,3 (default 0-2); arm-ball: run these seeds for "
        "each row of settings and write one table",
    )
    experiment.add_argument(
        "--tasks",
        type=_names,
        default=None,
        help="suite: DOMAIN-TASK,... (default: all eight); probes: one task (default "
        "pendulum-swingup)",
    )
    experiment.add_argument(
        "--steps", type=int, default=100_000, help="suite: simulator steps per task and seed"
    )
    experiment.add_argument(
        "--action-repeat", type=int, default=1, help="suite: simulator steps per action (1)"
    )
    experiment.add_argument(
        "--eval-episodes",
        type=int,
        default=10,
        help="suite: episodes of the frozen agent after learning, per seed (10)",
    )
    experiment.add_argument("--max-failures", type=int, default=50, help="pole-balancing")
    experiment.add_argument(
        "--episodes", type=int, default=None, help="arm-ball: to learn (60); probes: to run (20)"
    )
    _arm_ball_flags(experiment)
    experiment.add_argument(
        "--agent",
        type=_json_object,
        default={},
        help="pole-balancing, arm-ball, suite, probes: agent settings laid over the "
        "experiment's, "
        'section by section, e.g. \'{"planner": {"horizon": 100}}\'',
    )
    experiment.add_argument("--url", default=None, help="a running service; default: start one")
    experiment.add_argument(
        "--runs-dir", type=Path, default=Path("runs"), help="where results go (default runs/)"
    )


def _arm_ball_flags(experiment: argparse.ArgumentParser) -> None:
    """The flags only `worldplan experiment arm-ball` reads."""
    experiment.add_argument(
        "--rows",
        type=_names,
        default=None,
        help="arm-ball --seeds: these rows of settings, ROW,... (default: the paper's and the "
        "setting's best)",
    )
    experiment.add_argument(
        "--video", action="store_true", help="arm-ball: render approaches.gif (EGL, headless)"
    )
    experiment.add_argument(
        "--setting",
        choices=["table", "bowl"],  # sims.arm_ball.SETTINGS, without importing dm-control
        default="table",
        help="arm-ball: the ball rolls to rest on the table (the paper's), or circles in a bowl "
        "faster than the hand (where planning has a short cut to find)",
    )


def _bench_command(commands) -> None:
    """`worldplan bench TARGET`."""
    bench = commands.add_parser(
        "bench", help="run a benchmark, print a table, write JSON", formatter_class=_Help
    )
    bench.add_argument(
        "target",
        choices=["engine", "service", "plans", "step-time", "store", "load"],
        help="what to measure",
    )
    bench.add_argument(
        "--output", type=Path, default=None, help="JSON file (default runs/bench/NAME.json)"
    )
    bench.add_argument("--agents", type=int, default=16, help="load: clients, one agent each")
    bench.add_argument("--seconds", type=float, default=20.0, help="load: seconds per round")
    bench.add_argument(
        "--ray", action="store_true", help="load: also a server with --ray, side by side"
    )


def serve(args: argparse.Namespace) -> None:
    """`worldplan serve`: the service's own start-up, settings from flags over WORLDPLAN_*."""
    from worldplan.service.serve import serve as start

    names = (
        "host", "port", "workers", "log_level", "data", "database", "ray", "synchronous",
        "tokens", "insecure", "ssl_certfile", "ssl_keyfile", "idle_seconds",
        "tenant_max_agents", "tenant_creations_per_minute",
    )  # fmt: skip
    start({name: getattr(args, name) for name in names}, version())


def transfer(args: argparse.Namespace) -> None:
    """`worldplan agent export ID` writes the agent's snapshot file; `worldplan agent import
    FILE` makes the agent it holds on the service and prints its new id."""
    from worldplan.client import PlannerClient

    with PlannerClient(args.url) as client:
        if args.action == "export":
            output = args.output or Path(f"agent-{args.target}.npz")
            data = client.export_agent(args.target)
            output.write_bytes(data)
            print(f"wrote {output} ({len(data)} bytes)")
        else:
            try:
                data = Path(args.target).read_bytes()
            except OSError as exc:
                raise SystemExit(f"worldplan agent import: {exc}") from None
            created = client.import_agent(data)
            print(f"imported as agent {created['agent_id']} on {args.url}")


def _names(text: str) -> tuple[str, ...]:
    """'a,b' -> ('a', 'b'): the tasks or rows a flag lists."""
    return tuple(text.split(","))


def _seeds(text: str) -> tuple[int, ...]:
    """'0-2' -> (0, 1, 2); '0,3' -> (0, 3)."""
    try:
        if "-" in text:
            first, last = (int(part) for part in text.split("-", 1))
            seeds = tuple(range(first, last + 1))
        else:
            seeds = tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seeds={text!r}: give e.g. 0-2 or 0,3") from None
    if not seeds or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"--seeds={text!r}: needs seeds >= 0")
    return seeds


def experiment(args: argparse.Namespace) -> None:
    """Run `worldplan experiment NAME` on the service and print its summary."""
    from contextlib import nullcontext

    if args.video:  # MuJoCo reads this when dm_control is first imported
        os.environ.setdefault("MUJOCO_GL", "egl")
    from worldplan import experiments
    from worldplan.client import LocalServer
    from worldplan.experiments import arm_ball_seeds

    if args.rows is not None and (args.name != "arm-ball" or args.seeds is None):
        raise SystemExit("--rows: only for arm-ball with --seeds")
    module = experiments.load(args.name)
    settings = module.args_from(args)
    if args.name == "arm-ball" and args.seeds is not None:  # its workers start their servers
        rows = arm_ball_seeds.ROWS
        chosen = arm_ball_seeds.DEFAULT_ROWS[args.setting] if args.rows is None else args.rows
        unknown = [name for name in chosen if name not in rows]
        if unknown:
            raise SystemExit(f"--rows: unknown {unknown}; the rows are {list(rows)}")
        rows = {name: rows[name] for name in chosen}
        table = arm_ball_seeds.run_seeds(settings, args.seeds, args.url, args.agent, rows)
        print(arm_ball_seeds.summary(table))
        return
    with LocalServer() if args.url is None else nullcontext(args.url) as url:
        print(module.summary(module.run(settings, url)))


def write_openapi(output: Path) -> None:
    """Write the app's OpenAPI document, formatted stably."""
    from worldplan.service.app import create_app

    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_text(json.dumps(create_app().openapi(), indent=2, sort_keys=True) + "\n")
    print(f"wrote {output}")


def main(argv: list[str] | None = None) -> None:
    """Entry point of the `worldplan` console script."""
    parser = _parser()
    args = parser.parse_args(argv)
    import httpx

    from worldplan.client import PlannerError

    if args.command == "run":
        _check_task(parser, args)
    try:
        _run(args)
    except ValueError as exc:  # a setting the runner, an experiment or the environment refused
        what = f"{args.command} {args.name}" if args.command == "experiment" else args.command
        parser.exit(2, f"worldplan {what}: {exc}\n")
    except PlannerError as exc:  # the service refused a request: say what, not where
        parser.exit(2, f"worldplan {args.command}: the service answered {exc}\n")
    except httpx.TransportError as exc:  # --url names nothing that answers
        where = getattr(args, "url", None) or "the local service"
        parser.exit(2, f"worldplan {args.command}: cannot reach {where}: {exc}\n")


def _check_task(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """A one-line error for a task that does not exist, before anything starts."""
    from worldplan.sims.gym_env import PREFIX

    if args.domain.startswith(PREFIX):
        if importlib.util.find_spec("gymnasium") is None:
            parser.error(f"run: {args.domain} needs Gymnasium: pip install 'worldplan[gym]'")
        if args.task is not None:
            parser.error(f"run: {args.domain} takes no task (got {args.task!r})")
        return
    from dm_control import suite

    from worldplan.sims.tasks import TASKS

    if (args.domain, args.task) not in (*suite.ALL_TASKS, *TASKS):
        examples = ", ".join(f"{d} {t}" for d, t in (*suite.ALL_TASKS[:3], *TASKS))
        parser.error(
            f"run: no task {args.domain} {args.task or ''} (e.g. {examples}, or gym:ENV_ID)"
        )


def _reward_range(text: str) -> tuple[float, float]:
    try:
        low, high = (float(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not LOW,HIGH (e.g. -16.3,0)") from None
    return low, high


def _run(args: argparse.Namespace) -> None:
    commands = {
        "serve": serve,
        "run": run_simulation,
        "agent": transfer,
        "experiment": experiment,
        "openapi": lambda args: write_openapi(args.output),
        "bench": bench,
    }
    commands[args.command](args)


def run_simulation(args: argparse.Namespace) -> None:
    """`worldplan run`: one task through the service; prints the returns and where they are."""
    from worldplan.sims.runner import Args, run

    results = run(
        Args(
            domain=args.domain,
            task=args.task,
            episodes=args.episodes,
            steps=args.steps,
            seed=args.seed,
            url=args.url,
            name=args.name,
            agent=args.agent,
            action_repeat=args.action_repeat,
            eval_episodes=args.eval_episodes,
            reward_range=args.reward_range,
        )
    )
    returns = [round(e["return"], 1) for e in results["episodes"]]
    print(f"returns per episode: {returns}; results and plots in {results['folder']}")
    last = [e["return"] for e in results["episodes"]][-3:]
    print(
        f"best {max(returns):.1f}, last three {sum(last) / len(last):.1f}; random actions "
        f"{results['random_return']:.1f} on average"
    )
    if results["evaluation"]:
        frozen = [round(e["return"], 1) for e in results["evaluation"]]
        print(f"frozen agent: {frozen}, mean {sum(frozen) / len(frozen):.1f}")


def bench(args: argparse.Namespace) -> None:
    """`worldplan bench TARGET`: the benchmark's table, its JSON in runs/bench/ by default."""
    name = args.target.replace("-", "_")  # step-time: bench/step_time.py
    module = importlib.import_module(f"worldplan.bench.{name}")
    output = args.output or Path(f"runs/bench/{name}.json")
    if args.target == "load":
        module.main(output, args.agents, args.seconds, args.ray)
    else:
        module.main(output)
    from worldplan.bench.report import write_tables

    write_tables(output.with_suffix(".md"), f"worldplan bench {args.target}")


if __name__ == "__main__":
    main()
