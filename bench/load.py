"""`worldplan bench load --agents K --seconds S [--ray]`: K simulated clients, each stepping
its own agent on a real dm-control task through the service over loopback HTTP, for S
seconds; with `--ray` the same load in the same run against a server whose agents are Ray
actors, in alternating rounds, so that drift of the shared machine hits both alike.

Each agent has the service's defaults for cartpole balance (`sims.runner.agent_body`); its
kernels are compiled and it has taken WARMUP steps before the clock starts. The clients run
as threads in CLIENT_PROCESSES processes of their own (one Python process could not drive
K servers' worth of steps), each keeping one keep-alive connection. Reported per server:
environment steps per second in all, p50 / p99 / max step latency, errors, the server's
memory (the resident set of its process tree: with Ray, the head and every actor too)
with its agents idle at the start and at the end, the server's CPU time per step and the
cores it kept busy, and whether every agent's step count equals what its client sent.
"""

from __future__ import annotations

import glob
import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import httpx
import numpy as np

from worldplan.bench.report import print_table, write_json
from worldplan.client import LocalServer, PlannerClient, PlannerError

TASK = ("cartpole", "balance")
CLIENT_PROCESSES = 2
WARMUP = 20
"""Steps of every agent before the clock starts (its plan and replay warm)."""
ROUNDS = 2
"""Rounds per server; the servers alternate."""
SPEEDUP = 1.7
"""The target: environment steps per second with Ray at least this times in process."""
TAIL = 3.0
"""The target: p99 step latency at most this times p50."""
MAX_AGENTS, MAX_SECONDS = 64, 600.0
"""Bounds of a run: agents, and seconds per round."""
HERTZ = 100.0
"""The control rate of the capacity estimate."""


def _env(seed: int):
    from worldplan.sims.runner import load

    return load(*TASK, seed)


def _client_steps(
    url: str, agents: list[tuple[str, int]], start: float, end: float, warmup: int
) -> list[dict]:
    """Step each (agent, seed) in a thread of its own from wall-clock `start` to `end` (the
    thread finishes the step in flight); what each client saw."""
    from worldplan.sims.runner import flatten

    results: list[dict] = [{} for _ in agents]

    def drive(k: int, agent: str, seed: int) -> None:
        env = _env(seed)
        latencies, errors, sent = [], 0, 0
        with PlannerClient(url, timeout=60) as client:
            before = client.get_agent(agent)["statistics"]["steps"]
            time_step, reward = env.reset(), None
            for t in range(warmup + 1_000_000):
                now = time.time()
                if t >= warmup and now >= end:
                    break
                if t == warmup:
                    time.sleep(max(start - time.time(), 0.0))
                state, last = flatten(time_step.observation), time_step.last()
                began = time.perf_counter()
                try:
                    reply = client.step(agent, state, reward, truncated=last)
                    sent += 1
                except (PlannerError, httpx.HTTPError):
                    errors += 1
                    continue
                if t >= warmup:
                    latencies.append(time.perf_counter() - began)
                if last:
                    time_step, reward = env.reset(), None
                else:
                    time_step = env.step(np.asarray(reply.action))
                    reward = float(time_step.reward)
            steps = client.get_agent(agent)["statistics"]["steps"] - before
        results[k] = {"latencies": latencies, "errors": errors, "sent": sent, "steps": steps}

    threads = [
        threading.Thread(target=drive, args=(k, agent, seed))
        for k, (agent, seed) in enumerate(agents)
    ]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    return results


def process_tree(pid: int) -> list[int]:
    """`pid` and every process below it."""
    parents: dict[int, list[int]] = {}
    for path in glob.glob("/proc/[0-9]*/stat"):
        try:
            fields = open(path).read().rsplit(")", 1)[1].split()
            parents.setdefault(int(fields[1]), []).append(int(path.split("/")[2]))
        except (OSError, IndexError, ValueError):
            continue
    found, todo = [], [pid]
    while todo:
        found.append(todo.pop())
        todo.extend(parents.get(found[-1], []))
    return found


def _rss_mb(pid: int) -> float:
    """The resident memory of the process tree under `pid`, in MiB."""
    total = 0
    for member in process_tree(pid):
        try:
            for line in open(f"/proc/{member}/status"):
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1])
        except OSError:
            continue
    return total / 1024


def _cpu_seconds(pid: int) -> float:
    """User and system CPU time of the process tree under `pid` (live processes)."""
    ticks = 0
    for member in process_tree(pid):
        try:
            fields = open(f"/proc/{member}/stat").read().rsplit(")", 1)[1].split()
            ticks += int(fields[11]) + int(fields[12])
        except (OSError, IndexError, ValueError):
            continue
    return ticks / os.sysconf("SC_CLK_TCK")


def _round(
    server: LocalServer, agents: list[tuple[str, int]], seconds: float, pool, lead: float
) -> dict:
    """One timed round of every client against `server`, `lead` seconds from now (past
    every client's warm-up steps)."""
    pid = server.pid
    share = [agents[i::CLIENT_PROCESSES] for i in range(CLIENT_PROCESSES)]
    start = time.time() + lead
    cpu = {}
    futures = [
        pool.submit(_client_steps, server.url, part, start, start + seconds, WARMUP)
        for part in share
        if part
    ]
    time.sleep(max(start - time.time(), 0.0))
    cpu["start"] = _cpu_seconds(pid)
    time.sleep(seconds)
    cpu["end"] = _cpu_seconds(pid)
    clients = [client for future in futures for client in future.result()]
    latencies = [s for client in clients for s in client["latencies"]]
    steps = len(latencies)
    return {
        "steps": steps,
        "steps_per_second": steps / seconds,
        "latencies": latencies,
        "errors": sum(client["errors"] for client in clients),
        "counts_match": all(client["steps"] == client["sent"] for client in clients),
        "server_cpu_seconds": cpu["end"] - cpu["start"],
    }


def _server(ray: bool) -> LocalServer:
    env = {"WORLDPLAN_RAY": "local", "WORLDPLAN_INSECURE": "1"} if ray else {}  # loopback only
    return LocalServer(env={**env, "WORLDPLAN_MAX_AGENTS": str(MAX_AGENTS)}, startup_timeout=120)


def _agents(url: str, k: int) -> list[tuple[str, int]]:
    """K agents with the defaults for the task, their kernels compiled."""
    from worldplan.sims.runner import agent_body

    made = []
    with PlannerClient(url, timeout=120) as client:
        for seed in range(k):
            agent = client.create_agent(**agent_body(_env(seed), seed, {}))["agent_id"]
            made.append((agent, seed))
        for agent, _ in made:
            client.wait_settled(agent)
    return made


def measure(k: int, seconds: float, ray: bool, lead: float = 15.0) -> dict:
    """Every server's rounds, alternating; the summary of each."""
    if not 1 <= k <= MAX_AGENTS:
        raise ValueError(f"agents={k}: must be within 1..{MAX_AGENTS}")
    if not 1 <= seconds <= MAX_SECONDS:
        raise ValueError(f"seconds={seconds}: must be within 1..{MAX_SECONDS}")
    names = ["in process", "ray"] if ray else ["in process"]
    servers = {name: _server(name == "ray") for name in names}
    rounds: dict[str, list[dict]] = {name: [] for name in names}
    memory: dict[str, dict] = {}
    agents = {}
    context = get_context("spawn")
    with ProcessPoolExecutor(CLIENT_PROCESSES, mp_context=context) as pool:
        try:
            for name, server in servers.items():
                server.start()
                agents[name] = _agents(server.url, k)
                memory[name] = {"start_mb": _rss_mb(server.pid)}
            for _ in range(ROUNDS):
                for name, server in servers.items():
                    rounds[name].append(_round(server, agents[name], seconds, pool, lead))
            for name, server in servers.items():
                memory[name]["end_mb"] = _rss_mb(server.pid)
        finally:
            for server in servers.values():
                server.stop()
    return {name: _summary(rounds[name], memory[name], seconds) for name in names}


def _summary(rounds: list[dict], memory: dict, seconds: float) -> dict:
    latencies = np.array([s for r in rounds for s in r["latencies"]]) * 1e3
    steps = sum(r["steps"] for r in rounds)
    cpu = sum(r["server_cpu_seconds"] for r in rounds)
    return {
        "steps_per_second": float(np.median([r["steps_per_second"] for r in rounds])),
        "steps_per_second_rounds": [r["steps_per_second"] for r in rounds],
        "p50_ms": float(np.percentile(latencies, 50)),
        "p99_ms": float(np.percentile(latencies, 99)),
        "max_ms": float(latencies.max()),
        "errors": sum(r["errors"] for r in rounds),
        "counts_match": all(r["counts_match"] for r in rounds),
        "memory_start_mb": memory["start_mb"],
        "memory_end_mb": memory["end_mb"],
        "server_cpu_ms_per_step": 1e3 * cpu / max(steps, 1),
        "server_cores_busy": cpu / (seconds * len(rounds)),
    }


def main(output: Path, k: int = 16, seconds: float = 20.0, ray: bool = False) -> dict:
    """Measure, print the tables and the verdicts, write `output`."""
    try:
        results = measure(k, seconds, ray)
    except ValueError as exc:
        raise SystemExit(f"worldplan bench load: {exc}") from None
    rows = [{"server": name, **summary} for name, summary in results.items()]
    print_table(
        f"{k} clients, each stepping its own agent on {'-'.join(TASK)} over HTTP, "
        f"{ROUNDS} rounds of {seconds:g} s per server, alternating",
        rows,
        [
            "server",
            "steps_per_second",
            "p50_ms",
            "p99_ms",
            "max_ms",
            "errors",
            "counts_match",
            "memory_start_mb",
            "memory_end_mb",
            "server_cpu_ms_per_step",
            "server_cores_busy",
        ],
    )
    verdicts = {}
    for name, summary in results.items():
        tail = summary["p99_ms"] / summary["p50_ms"]
        verdicts[f"{name}: p99 / p50"] = tail
        print(f"{name}: p99 / p50 = {tail:.2f} (target <= {TAIL:g}, no errors): ", end="")
        ok = tail <= TAIL and summary["errors"] == 0 and summary["counts_match"]
        print("met" if ok else "not met")
    if ray:
        ratio = results["ray"]["steps_per_second"] / results["in process"]["steps_per_second"]
        verdicts["ray / in process"] = ratio
        print(
            f"steps per second, Ray / in process = {ratio:.2f} (target >= {SPEEDUP:g}): "
            + ("met" if ratio >= SPEEDUP else "not met")
        )
    result = {
        "agents": k,
        "seconds": seconds,
        "rounds": ROUNDS,
        "task": "-".join(TASK),
        "client_processes": CLIENT_PROCESSES,
        "cpus": os.cpu_count(),
        "servers": results,
        "verdicts": verdicts,
    }
    write_json(output, result)
    return result
