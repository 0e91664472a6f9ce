"""Durable agents through real server processes: SIGKILL at random moments of a dm-control
run, restarts on the same folder, and the agent is bit for bit the one an uninterrupted
server (in memory) has; SIGTERM snapshots and exits 0."""

from __future__ import annotations

import os
import signal
import threading
import time

import httpx
import numpy as np
import pytest

from tests.service.cartpole_runs import Run, body, learned, step
from worldplan.client import LocalServer, PlannerClient, PlannerError
from worldplan.service.store import SqliteStore

STEPS = 2000
KILLS = 5


@pytest.mark.slow
def test_sigkill_at_random_moments_loses_nothing(tmp_path):
    kills = sorted(np.random.default_rng(7).choice(np.arange(100, STEPS), KILLS, replace=False))
    env = {"WORLDPLAN_DATA": str(tmp_path), "WORLDPLAN_SNAPSHOT_EVERY": "300"}
    reference_run, durable_run = Run(), Run()
    with LocalServer() as reference_url, PlannerClient(reference_url) as reference:
        reference_agent = reference.create_agent(**body(reference_run.env))["agent_id"]
        server = LocalServer(env=env)
        durable = PlannerClient(server.start())
        agent = durable.create_agent(**body(durable_run.env))["agent_id"]
        try:
            for t in range(STEPS):
                if t in kills:  # between two acknowledged steps
                    acknowledged = durable.get_agent(agent)["statistics"]["steps"]
                    server.kill()
                    durable.close()
                    server = LocalServer(port=server.port, env=env)
                    durable = PlannerClient(server.start())
                    assert durable.get_agent(agent)["statistics"]["steps"] == acknowledged
                assert step(durable, agent, durable_run) == step(
                    reference, reference_agent, reference_run
                )
            assert learned(durable, agent) == learned(reference, reference_agent)
            for _ in range(100):  # the next 100 actions, learning as they go
                assert step(durable, agent, durable_run) == step(
                    reference, reference_agent, reference_run
                )
        finally:
            durable.close()
            server.stop()


def steps(client: PlannerClient, agent: str, runs: list[Run]) -> list:
    """One batched step of every run (each its own stream of the agent)."""
    states, rewards, lasts = zip(*(run.request() for run in runs), strict=True)
    replies = client.steps(agent, states, rewards, truncated=lasts)
    for run, reply in zip(runs, replies, strict=True):
        run.apply(reply.action)
    return [reply.action for reply in replies]


@pytest.mark.slow
def test_batched_steps_survive_a_kill_with_every_environment_s_stream(tmp_path):
    """Three cartpoles stepped together: streams parked in snapshots and in the log come
    back after SIGKILL, and every environment's actions go on as without the kill."""
    env = {"WORLDPLAN_DATA": str(tmp_path), "WORLDPLAN_SNAPSHOT_EVERY": "40"}
    reference_runs, durable_runs = [Run(k) for k in range(3)], [Run(k) for k in range(3)]
    with LocalServer() as reference_url, PlannerClient(reference_url) as reference:
        reference_agent = reference.create_agent(**body(reference_runs[0].env))["agent_id"]
        server = LocalServer(env=env)
        durable = PlannerClient(server.start())
        agent = durable.create_agent(**body(durable_runs[0].env))["agent_id"]
        try:
            for t in range(150):
                if t in (70, 125):
                    server.kill()
                    durable.close()
                    server = LocalServer(port=server.port, env=env)
                    durable = PlannerClient(server.start())
                assert steps(durable, agent, durable_runs) == steps(
                    reference, reference_agent, reference_runs
                )
            assert learned(durable, agent) == learned(reference, reference_agent)
        finally:
            durable.close()
            server.stop()


def stepping(server: LocalServer, run: Run, steps: int = 60) -> tuple[str, threading.Thread, list]:
    """An agent on `server`, stepped by a thread until a request fails; returns once it has
    `steps` acknowledged steps (the count goes on: `[acknowledged]`)."""
    with PlannerClient(server.url) as client:
        agent = client.create_agent(**body(run.env))["agent_id"]
    acknowledged = [0]

    def loop() -> None:
        with PlannerClient(server.url) as client:
            while True:
                try:
                    step(client, agent, run)
                except (httpx.TransportError, PlannerError):  # the server went, or refused
                    return
                acknowledged[0] += 1

    thread = threading.Thread(target=loop)
    thread.start()
    while acknowledged[0] < steps:
        thread.join(0.01)
    return agent, thread, acknowledged


@pytest.mark.slow
def test_a_kill_during_steps_keeps_every_acknowledged_step(tmp_path):
    env = {"WORLDPLAN_DATA": str(tmp_path)}
    server = LocalServer(env=env)
    server.start()
    agent, thread, acknowledged = stepping(server, Run())
    server.kill()  # in the middle of whatever request is in flight
    thread.join(30)
    with LocalServer(port=server.port, env=env) as url, PlannerClient(url) as client:
        steps = client.get_agent(agent)["statistics"]["steps"]
    assert steps in (acknowledged[0], acknowledged[0] + 1)  # at most the one unanswered


def test_sigterm_during_steps_answers_every_request_it_took(tmp_path):
    server = LocalServer(env={"WORLDPLAN_DATA": str(tmp_path)})
    server.start()
    agent, thread, acknowledged = stepping(server, Run())
    os.kill(server._process.pid, signal.SIGTERM)
    assert server._process.wait(timeout=60) == 0
    thread.join(30)
    stored = SqliteStore(tmp_path).agent(agent)
    assert stored.log == [] and stored.sequence == acknowledged[0]  # none half-applied


def test_sigterm_snapshots_every_agent_and_exits_0(tmp_path):
    server = LocalServer(env={"WORLDPLAN_DATA": str(tmp_path)})
    run = Run()
    with PlannerClient(server.start()) as client:
        agent = client.create_agent(**body(run.env))["agent_id"]
        for _ in range(40):
            step(client, agent, run)
    os.kill(server._process.pid, signal.SIGTERM)
    assert server._process.wait(timeout=60) == 0
    stored = SqliteStore(tmp_path).agent(agent)
    assert stored.log == [] and stored.sequence == 40


@pytest.mark.parametrize("workers", ["2"])
def test_more_than_one_worker_is_refused(tmp_path, workers):
    server = LocalServer(env={"WORLDPLAN_WORKERS": workers, "WORLDPLAN_DATA": str(tmp_path)})
    with pytest.raises(RuntimeError, match="exited with 1"):
        server.start()


def test_a_bad_store_stops_serve_with_one_line(tmp_path):
    import subprocess
    import sys

    (tmp_path / "agents.sqlite3").write_bytes(b"garbage" * 100)
    done = subprocess.run(
        [sys.executable, "-m", "worldplan.cli", "serve", "--data", str(tmp_path), "--port", "0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 1
    assert done.stderr.strip() == (
        f"worldplan serve: store {tmp_path / 'agents.sqlite3'}: file is not a database"
    )


@pytest.mark.slow
def test_a_client_with_retries_steps_through_crashes_mid_request_exactly_once(tmp_path):
    """`PlannerClient(url, retries=...)`: the server is SIGKILLed 0-4 ms into a step and
    started again 0.3 s later; the client's step blocks, is sent again with its request id,
    and every action equals that of a server that never crashed. (A kill that lands
    between the step's commit and its reply, microseconds apart, is what the request id
    is for: tests/service/test_request_ids.py crashes an agent exactly there.)"""
    env = {"WORLDPLAN_DATA": str(tmp_path), "WORLDPLAN_SNAPSHOT_EVERY": "100"}
    reference_run, durable_run = Run(), Run()
    servers = [LocalServer(env=env)]
    port = servers[0].port

    def crash(delay: float) -> None:
        time.sleep(delay)
        servers[-1].kill()
        time.sleep(0.3)
        servers.append(LocalServer(port=port, env=env))
        servers[-1].start()

    with LocalServer() as reference_url, PlannerClient(reference_url) as reference:
        reference_agent = reference.create_agent(**body(reference_run.env))["agent_id"]
        durable = PlannerClient(servers[0].start(), retries=100, retry_seconds=120)
        agent = durable.create_agent(**body(durable_run.env))["agent_id"]
        try:
            rng = np.random.default_rng(3)
            for t in range(400):
                crasher = None
                if t in (90, 170, 250, 330):
                    crasher = threading.Thread(target=crash, args=(rng.uniform(0, 0.004),))
                    crasher.start()
                assert step(durable, agent, durable_run) == step(
                    reference, reference_agent, reference_run
                )
                if crasher is not None:
                    crasher.join()
            assert learned(durable, agent) == learned(reference, reference_agent)
        finally:
            durable.close()
            servers[-1].stop()
