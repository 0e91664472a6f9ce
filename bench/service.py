"""`worldplan bench service`: HTTP and WebSocket latency of the planning service, on loopback.

Starts `worldplan serve` in a child process, creates the small agent (state 5, action 1,
hidden 32, N = 4, 10 iterations), waits for its compiled kernels, then times /healthz
(async), GET /v1/agents/{id} (a sync route that does no planning: the threadpool's share),
/plan and /step over one keep-alive HTTP connection, and step over one WebSocket, in
interleaved rounds so that drift of the shared machine hits them all alike. In the same
rounds it times the framework's floor (`bench/floor_app.py`, a second child process): step
routes that parse the same body and answer a real step's bytes without doing anything, and
the same agent in two more servers that store it (SQLite, synchronous NORMAL and FULL).
Batched steps of K = 16 environments (`/steps` and over the WebSocket) are timed in the same
rounds, against single stepping, with the ceiling that the in-process work of a step sets.
"""

from __future__ import annotations

import sys
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path

import httpx
import numpy as np
from tqdm import tqdm

from worldplan.bench.report import percentiles, print_table, write_json
from worldplan.client import LocalServer, PlannerClient


class FloorServer(LocalServer):
    """`bench/floor_app.py` under the service's uvicorn settings, in a child process."""

    name = "the framework floor (bench.floor_app)"

    def command(self) -> list[str]:
        return [sys.executable, "-c", _FLOOR, str(self.port)]


_FLOOR = """
import sys, uvicorn
from worldplan.service.serve import uvicorn_options
uvicorn.run("bench.floor_app:app", host="127.0.0.1", port=int(sys.argv[1]),
            log_level="warning", **uvicorn_options())
"""


AGENT = {
    "state_dim": 5,
    "action_dim": 1,
    "seed": 0,
    "model": {"hidden_sizes": [32]},
    "planner": {"horizon": 4, "iterations": 10},
}
ROUNDS, PER_ROUND, WARMUP = 10, 300, 200
K = 16
"""Environments per batched step."""
BATCH_SPEEDUP = 4.0
"""The target: environment steps per second batched at least this times single stepping."""


def _in_process(states: list[list[float]]) -> dict[str, list[float]]:
    """A step's own work, without HTTP: back to back, and after 1 ms idle as a server sees it."""
    from worldplan.models.agent import Agent
    from worldplan.service.schemas import AgentCreate

    agent = Agent("bench", AgentCreate(**AGENT).to_core(jit=True))
    agent.step(states[0], None, False)
    agent.wait_compiled()
    hot, idle, plans = [], [], []
    for k in range(WARMUP + ROUNDS * PER_ROUND):
        start = time.perf_counter()
        agent.step(states[k % 64], [0.5], False)
        if k >= WARMUP:
            hot.append(time.perf_counter() - start)
    for k in range(ROUNDS * PER_ROUND // 3):
        time.sleep(0.001)
        start = time.perf_counter()
        agent.step(states[k % 64], [0.5], False)
        idle.append(time.perf_counter() - start)
    for k in range(ROUNDS * PER_ROUND // 3):
        start = time.perf_counter()
        agent.plan(states[k % 64], None)
        plans.append(time.perf_counter() - start)
    batched = []
    for k in range(ROUNDS * PER_ROUND // K):
        start = time.perf_counter()
        agent.step_batch(states[k % 4 * K : k % 4 * K + K], [[0.5]] * K, [False] * K, [False] * K)
        batched.append((time.perf_counter() - start) / K)
    return {
        f"in-process steps, {K} environments, per environment": batched,
        "in-process step, back to back": hot,
        "in-process step, after 1 ms idle": idle,
        "in-process plan, back to back": plans,
    }


SERVED = {route: f"{route}: the agent's work inside the server" for route in ("/plan", "/step")}
"""The same work as the in-process rows, timed inside the server between requests (its
Server-Timing header): what a cold cache and a shared machine make of it."""


def overhead(rows: list[dict]) -> list[dict]:
    """What the framework and our code add to a route beyond its floor and the agent's work
    as the server timed it: p50 - floor p50 - served work p50."""
    p50 = {row["endpoint"]: row["p50_us"] for row in rows}
    floor = p50["floor: sync step route, no work"]
    return [
        {
            "route": route,
            "p50_us": p50[route],
            "floor_us": floor,
            "served_work_us": p50[served],
            "added_us": p50[route] - floor - p50[served],
        }
        for route, served in SERVED.items()
    ]


LATENCY_RULE = (  # (route, its floor, the in-process work it wraps)
    ("/step", "floor: sync step route, no work", "in-process step, back to back"),
    ("/plan", "floor: sync step route, no work", "in-process plan, back to back"),
    ("ws step", "floor: ws echo, one threadpool hop", "in-process step, back to back"),
)
"""What our code may add: a route's p50 at most its floor's p50 plus 1.2x the p50 of the
work it does in process."""


def latency_rule(rows: list[dict]) -> list[dict]:
    """Each route of LATENCY_RULE against its bound, from the same run's rows."""
    p50 = {row["endpoint"]: row["p50_us"] for row in rows}
    checks = []
    for route, floor, work in LATENCY_RULE:
        bound = p50[floor] + 1.2 * p50[work]
        checks.append(
            {
                "route": route,
                "p50_us": p50[route],
                "floor_us": p50[floor],
                "in_process_us": p50[work],
                "bound_us": bound,
                "met": p50[route] <= bound,
            }
        )
    return checks


def batching(rows: list[dict]) -> list[dict]:
    """Environment steps per second of the batched routes against single stepping, and the
    ceiling: a batch can save the transport per step, not a step's own work (learning on
    each transition and planning for each environment: the in-process batched step per
    environment)."""
    p50 = {row["endpoint"]: row["p50_us"] for row in rows}
    checks = []
    for route, single in (
        (f"/steps, {K} environments", "/step"),
        (f"ws steps, {K} environments", "ws step"),
    ):
        speedup = K * p50[single] / p50[route]
        checks.append(
            {
                "route": route,
                "p50_us": p50[route],
                "per_environment_us": p50[route] / K,
                "single_us": p50[single],
                "speedup": speedup,
                "ceiling": p50[single]
                / p50[f"in-process steps, {K} environments, per environment"],
                "met": speedup >= BATCH_SPEEDUP,
            }
        )
    return checks


DURABLE_RATIO = 1.15
"""A stored agent's /step at most this times the in-memory /step, at p50."""


def durability(rows: list[dict]) -> list[dict]:
    """The stored agents' /step against the in-memory one, from the same run's rows."""
    p50 = {row["endpoint"]: row["p50_us"] for row in rows}
    checks = []
    for mode in ("NORMAL", "FULL"):
        route = f"/step, durable (synchronous={mode})"
        ratio = p50[route] / p50["/step"]
        met = ratio <= DURABLE_RATIO if mode == "NORMAL" else None  # FULL: reported only
        checks.append(
            {
                "route": route,
                "p50_us": p50[route],
                "in_memory_us": p50["/step"],
                "ratio": ratio,
                "met": met,
            }
        )
    return checks


def main(output: Path) -> dict:
    """Run the benchmark, print the table, write JSON to `output`."""
    states = np.random.default_rng(0).normal(size=(64, 5)).tolist()
    with LocalServer() as url, PlannerClient(url) as client, ExitStack() as stack:
        calls, compiled = _calls(client, url, states, stack)
        times = _rounds(calls, client)
    times.update(_in_process(states))
    rows = [{"endpoint": name, **percentiles(values)} for name, values in times.items()]
    health = rows[0]["p50_us"]
    for row in rows:
        row["ratio_to_healthz_p50"] = row["p50_us"] / health
    result = {
        "compiled": compiled,
        "agent": AGENT,
        "latency": rows,
        "latency_rule": latency_rule(rows),
        "overhead": overhead(rows),
        "durability": durability(rows),
        "batching": batching(rows),
    }
    _report(result)
    write_json(output, result)
    print(f"wrote {output}")
    return result


def _calls(client: PlannerClient, url: str, states: list, stack: ExitStack) -> tuple[dict, bool]:
    """Every timed call by name, on agents whose kernels are compiled, and the servers they
    need (entered on `stack`); and whether every agent runs compiled kernels."""
    # One agent per step route and learning order: (HTTP, WebSocket) x (default, after),
    # and two for the batched routes.
    agents = [
        client.create_agent(**AGENT, learn_after_reply=after)["agent_id"]
        for after in (False, True, False, True, False, False)
    ]
    for agent in agents:
        client.step(agent, states[0])
    compiled = all(client.wait_settled(a)["compiled"] for a in agents)
    stream = stack.enter_context(client.stream(agents[2]))
    stream_after = stack.enter_context(client.stream(agents[3]))
    batched, stream_batched = agents[4], stack.enter_context(client.stream(agents[5]))
    batch = [states[k : k + K] for k in range(0, 64, K)]
    agent, after = agents[:2]
    step_reply = httpx.post(  # a real answer's bytes, for the floor to send back
        f"{url}/v1/agents/{agent}/step", json={"state": states[0], "reinforcement": 0.5}
    ).text
    durable = {}  # the same agent in servers that store it, side by side
    for synchronous in ("NORMAL", "FULL"):
        folder = stack.enter_context(tempfile.TemporaryDirectory())
        env = {"WORLDPLAN_DATA": folder, "WORLDPLAN_SYNCHRONOUS": synchronous}
        stored = stack.enter_context(PlannerClient(stack.enter_context(LocalServer(env=env))))
        stored_agent = stored.create_agent(**AGENT)["agent_id"]
        stored.step(stored_agent, states[0])
        stored.wait_settled(stored_agent)
        durable[synchronous] = (stored, stored_agent)
    floor = stack.enter_context(FloorServer(env={"WORLDPLAN_FLOOR_REPLY": step_reply}))
    bare = stack.enter_context(PlannerClient(floor))
    echo = stack.enter_context(bare.stream("echo"))
    calls = {
        "/healthz": lambda k: client.healthz(),
        "GET agent (sync, no planning)": lambda k: client.get_agent(agent),
        "/plan": lambda k: client.plan(agent, states[k % 64]),
        "/step": lambda k: client.step(agent, states[k % 64], 0.5),
        "/step, learn_after_reply": lambda k: client.step(after, states[k % 64], 0.5),
        **{
            f"/step, durable (synchronous={mode})": (
                lambda k, c=c, a=a: c.step(a, states[k % 64], 0.5)
            )
            for mode, (c, a) in durable.items()
        },
        "ws step": lambda k: stream.step(states[k % 64], 0.5),
        "ws step, learn_after_reply": lambda k: stream_after.step(states[k % 64], 0.5),
        f"/steps, {K} environments": lambda k: client.steps(batched, batch[k % 4], [0.5] * K),
        f"ws steps, {K} environments": lambda k: stream_batched.steps(batch[k % 4], [0.5] * K),
        "floor: /healthz": lambda k: bare.healthz(),
        "floor: sync step route, no work": lambda k: bare.step("sync", states[k % 64], 0.5),
        "floor: async step route, no work": lambda k: bare.step("async", states[k % 64], 0.5),
        "floor: ws echo, one threadpool hop": lambda k: echo.step(states[k % 64], 0.5),
    }
    return calls, compiled


def _rounds(calls: dict, client: PlannerClient) -> dict[str, list[float]]:
    """Warm every call up, then time them in interleaved rounds (a batched call K times
    less often); the agent's work on /plan and /step is read from their Server-Timing."""
    count = {name: PER_ROUND // K if "environments" in name else PER_ROUND for name in calls}
    for name, call in calls.items():
        for k in range(WARMUP * count[name] // PER_ROUND):
            call(k)
    times: dict[str, list[float]] = {name: [] for name in calls}
    times.update({served: [] for served in SERVED.values()})
    for _ in tqdm(range(ROUNDS), desc="service rounds", leave=False):
        for name, call in calls.items():
            for k in range(count[name]):
                start = time.perf_counter()
                call(k)
                times[name].append(time.perf_counter() - start)
                if name in SERVED:
                    times[SERVED[name]].append(client.server_timing["work"] * 1e-3)
    return times


def _report(result: dict) -> None:
    print_table(
        "Service latency on loopback (microseconds; one keep-alive client)",
        result["latency"],
        ["endpoint", "p50_us", "p99_us", "ratio_to_healthz_p50", "samples"],
    )
    print_table(
        "What our code adds: p50 at most the floor's p50 + 1.2x the in-process p50",
        result["latency_rule"],
        ["route", "p50_us", "floor_us", "in_process_us", "bound_us", "met"],
    )
    print_table(
        "Beyond the floor and the agent's work as the server timed it (Server-Timing)",
        result["overhead"],
        ["route", "p50_us", "floor_us", "served_work_us", "added_us"],
    )
    print_table(
        "Durability: /step with the agent stored, against in memory (target: at most 1.15x "
        "at p50 with the default NORMAL)",
        result["durability"],
        ["route", "p50_us", "in_memory_us", "ratio", "met"],
    )
    print_table(
        f"Batched steps: environment steps per second against single stepping (target: at "
        f"least {BATCH_SPEEDUP:g}x at K = {K}; ceiling: single step / in-process step)",
        result["batching"],
        ["route", "p50_us", "per_environment_us", "single_us", "speedup", "ceiling", "met"],
    )
