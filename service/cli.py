"""The `worldplan` command line: serve the planner, run simulators, write the contract, bench."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="worldplan", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)

    serve = commands.add_parser("serve", help="run the planning service (uvicorn)")
    serve.add_argument("--host", default=None, help="default 127.0.0.1 or $WORLDPLAN_HOST")
    serve.add_argument("--port", type=int, default=None, help="default 8000 or $WORLDPLAN_PORT")
    serve.add_argument("--workers", type=int, default=None, help="uvicorn worker processes")
    serve.add_argument("--log-level", default=None, help="uvicorn log level")

    spec = commands.add_parser("openapi", help="write the OpenAPI contract generated from the app")
    spec.add_argument("--output", type=Path, default=Path("openapi/openapi.json"))

    run = commands.add_parser("run", help="run a dm-control suite task through the service")
    run.add_argument("domain", help="suite domain, e.g. cartpole")
    run.add_argument("task", help="task of the domain, e.g. balance")
    run.add_argument("--episodes", type=int, default=3)
    run.add_argument("--steps", type=int, default=None, help="stop after this many steps")
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("--url", default=None, help="a running service; default: start one")
    run.add_argument("--name", default=None, help="run folder under runs/")
    run.add_argument(
        "--agent",
        type=json.loads,
        default={},
        help='extra agent fields as JSON, e.g. \'{"planner": {"horizon": 8}}\'',
    )

    experiment = commands.add_parser("experiment", help="reproduce an experiment of the paper")
    experiment.add_argument("name", choices=["pole-balancing", "arm-ball", "cartpole"])
    experiment.add_argument("--seed", type=int, default=0)
    experiment.add_argument("--max-failures", type=int, default=50, help="pole-balancing")
    experiment.add_argument("--episodes", type=int, default=60, help="arm-ball: to learn")
    experiment.add_argument("--url", default=None, help="a running service; default: start one")

    bench = commands.add_parser("bench", help="run a benchmark, print a table, write JSON")
    bench.add_argument("target", choices=["engine", "service"], help="what to measure")
    bench.add_argument("--output", type=Path, default=None, help="JSON file to write")
    return parser


def serve(args: argparse.Namespace) -> None:
    """Start uvicorn on `create_app(settings)`, settings from flags over WORLDPLAN_*."""
    import uvicorn

    from service.settings import Settings

    overrides = {
        k: v
        for k, v in {
            "host": args.host,
            "port": args.port,
            "workers": args.workers,
            "log_level": args.log_level,
        }.items()
        if v is not None
    }
    settings = Settings(**overrides)
    for key, value in overrides.items():  # the app, maybe in worker processes, reads these
        os.environ[f"WORLDPLAN_{key.upper()}"] = str(value)
    uvicorn.run(
        "service.main:app",
        host=settings.host,
        port=settings.port,
        workers=settings.workers,
        log_level=settings.log_level,
        loop="uvloop",
        http="httptools",
        access_log=False,
        env_file=None,
    )


def experiment(args: argparse.Namespace) -> None:
    """Run `worldplan experiment NAME` on the service and print its summary."""
    from contextlib import nullcontext

    from sims.server import LocalServer

    with LocalServer() if args.url is None else nullcontext(args.url) as url:
        if args.name == "pole-balancing":
            from sims import pole_balancing

            results = pole_balancing.run(
                pole_balancing.Args(seed=args.seed, max_failures=args.max_failures), url
            )
        elif args.name == "arm-ball":
            from sims import arm_ball_experiment

            results = arm_ball_experiment.run(
                arm_ball_experiment.Args(seed=args.seed, learn_episodes=args.episodes), url
            )
        else:
            from sims import cartpole_curves

            results = cartpole_curves.run(cartpole_curves.Args(seed=args.seed), url)
    if args.name == "cartpole":
        for row in results["runs"]:
            print(
                f"cartpole {row['task']}, {row['label']}: best return {row['best_return']:.0f} "
                f"in {row['steps']:,} steps (target {row['target']:.0f} by "
                f"{row['target_by_steps']:,}: {'met' if row['target_met'] else 'not met'})"
            )
        print("results in runs/cartpole/results.json, plot in runs/cartpole/curves.png")
    elif args.name == "pole-balancing":
        print(
            f"failures to learn: {results['failures_to_learn']} "
            f"({results['learn_steps']} steps); evaluation: {results['eval_balanced']} of "
            f"{len(results['eval_steps'])} runs balanced, steps {results['eval_steps']}; "
            f"random baseline: {results['random_baseline_mean_steps']:.1f} steps on average; "
            "results in runs/pole-balancing/results.json, plot in runs/pole-balancing/trials.png"
        )
    else:
        print(
            f"steps to reach the ball: greedy {results['greedy_mean_steps']:.1f}, planning "
            f"{results['planning_mean_steps']:.1f} on average (ratio "
            f"{results['planning_to_greedy']:.2f}; planning faster in "
            f"{results['planning_faster_fraction']:.0%} of the episodes); hand above the ball "
            f"before contact: {results['from_above_fraction']:.0%} from above, "
            f"{results['default_above_fraction']:.0%} with the default objective; "
            "results and figures in runs/arm-ball/"
        )


def write_openapi(output: Path) -> None:
    """Write the app's OpenAPI document, formatted stably."""
    from service.app import create_app

    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_text(json.dumps(create_app().openapi(), indent=2, sort_keys=True) + "\n")
    print(f"wrote {output}")


def main(argv: list[str] | None = None) -> None:
    """Entry point of the `worldplan` console script."""
    args = _parser().parse_args(argv)
    if args.command == "serve":
        serve(args)
    elif args.command == "run":
        from sims.runner import Args, run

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
            )
        )
        returns = [round(e["return"], 1) for e in results["episodes"]]
        print(f"returns per episode: {returns}; results and plots in {results['folder']}")
    elif args.command == "experiment":
        experiment(args)
    elif args.command == "openapi":
        write_openapi(args.output)
    elif args.command == "bench":
        if args.target == "engine":
            from bench import engine as bench_module
        else:
            from bench import service as bench_module
        bench_module.main(args.output or Path(f"bench/results/{args.target}.json"))


if __name__ == "__main__":
    main()
