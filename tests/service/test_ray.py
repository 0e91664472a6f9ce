"""`worldplan serve --ray`: every agent in a Ray actor of its own, through real servers on
loopback and a real local Ray instance. The agent steps exactly as in process; an actor
killed by SIGKILL comes back from the store (SQLite and PostgreSQL) with everything
acknowledged; front workers killed mid-request lose nothing; an unreachable head is a
clear error at once."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import httpx
import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed

from tests.service.cartpole_runs import Run, body, learned, step
from worldplan.bench.load import process_tree
from worldplan.client import LocalServer, PlannerClient, PlannerError
from worldplan.client.local_server import free_port

pytest.importorskip("ray")
pytestmark = pytest.mark.xdist_group("ray")  # one worker runs the Ray instances, one at a time


def ray_server(**env: str) -> LocalServer:
    return LocalServer(
        env={"WORLDPLAN_RAY": "local", "WORLDPLAN_INSECURE": "1", **env}, startup_timeout=120
    )


def actor_processes(server: LocalServer) -> list[int]:
    """The PIDs of the agents' actors under `server`'s own Ray instance (Ray titles an
    actor's process with its class: `ray::AgentProcess`); another test's are not counted."""
    return [pid for pid in process_tree(server.pid) if "AgentProcess" in _cmdline(pid)]


def the_actor_process(server: LocalServer, timeout: float = 30.0) -> int:
    """The one agent's actor PID, once exactly one is alive: a killed actor's process can
    linger a moment beside the one Ray started again."""
    deadline = time.monotonic() + timeout
    while len(pids := actor_processes(server)) != 1 and time.monotonic() < deadline:
        time.sleep(0.05)
    (pid,) = pids
    return pid


def stream_step(stream, run: Run) -> list[float]:
    state, reward, last = run.request()
    reply = stream.step(state, reward, truncated=last)
    run.apply(reply.action)
    return reply.action


def step_retrying(client: PlannerClient, agent: str, run: Run, request_id: str):
    """A step as a client of a durable service sends it: with a request id, and on a 503
    (the agent's process died during it) the same step again with the same id, which the
    agent answers as before if it had applied it, and applies if not."""
    state, reward, last = run.request()
    for _ in range(3):
        try:
            reply = client.step(agent, state, reward, truncated=last, request_id=request_id)
            run.apply(reply.action)
            return reply.action
        except PlannerError as exc:
            assert exc.status == 503, exc
    raise AssertionError("the agent did not come back")


@pytest.mark.slow
def test_an_agent_in_an_actor_steps_exactly_as_in_process():
    reference_run, actor_run = Run(), Run()
    with (
        LocalServer() as local,
        PlannerClient(local) as reference,
        ray_server() as remote_url,
        PlannerClient(remote_url) as actors,
    ):
        reference_agent = reference.create_agent(**body(reference_run.env))["agent_id"]
        agent = actors.create_agent(**body(actor_run.env))["agent_id"]
        for _ in range(300):
            assert step(actors, agent, actor_run) == step(reference, reference_agent, reference_run)
        remote, local = actors.stream(agent), reference.stream(reference_agent)  # WebSocket
        for _ in range(50):
            assert stream_step(remote, actor_run) == stream_step(local, reference_run)
        local.close()
        assert learned(actors, agent) == learned(reference, reference_agent)
        traced, expected = actors.trace(agent), reference.trace(reference_agent)  # the live view's
        for column in ("reinforcement", "model_error", "td_error"):
            assert traced["steps"][column] == expected["steps"][column]
        assert traced["returns"] == expected["returns"] and traced["next_step"] == 350
        assert "plots" in httpx.get(f"{remote_url}/ui").text
        assert [a["agent_id"] for a in actors.list_agents()] == [agent]
        with pytest.raises(PlannerError) as bad:  # errors keep their status and message
            actors.step(agent, [1.0, 2.0], 0.5)
        assert bad.value.status == 422
        assert "state=[1.0, 2.0]: must have shape (5,)" in str(bad.value)
        actors.delete_agent(agent)  # through the front the stream is on: it closes at once
        with pytest.raises(ConnectionClosed) as closed:
            stream_step(remote, actor_run)
        assert closed.value.rcvd.code == 4404
        with pytest.raises(PlannerError) as gone:
            actors.get_agent(agent)
        assert gone.value.status == 404


@pytest.mark.parametrize("store", ["sqlite", "postgresql"])
@pytest.mark.slow
def test_sigkill_of_an_agent_s_process_loses_nothing(tmp_path, store, request):
    """The durable-agents test through Ray: the actor's process is killed between two
    acknowledged steps, and 1 ms and 3 ms into a step (in flight, unless it was quicker);
    Ray starts it again, it rebuilds the
    agent from the store, the client sends the step it got no answer to again (same request
    id), and every action goes on exactly as on a server that never saw a kill."""
    where = (
        {"WORLDPLAN_DATA": str(tmp_path)}
        if store == "sqlite"
        else {"WORLDPLAN_DATABASE": request.getfixturevalue("postgres_url")}
    )
    env = {**where, "WORLDPLAN_SNAPSHOT_EVERY": "150"}
    reference_run, actor_run, remote_server = Run(), Run(), ray_server(**env)
    with (
        LocalServer() as local,
        PlannerClient(local) as reference,
        remote_server as remote,
        PlannerClient(remote) as actors,
    ):
        reference_agent = reference.create_agent(**body(reference_run.env))["agent_id"]
        agent = actors.create_agent(**body(actor_run.env))["agent_id"]
        killed = []
        for t in range(500):
            kill = None
            if t in (120, 310, 311, 200, 400):  # 311: again right after its restart
                pid = the_actor_process(remote_server)
                killed.append(pid)
                delay = {200: 0.001, 400: 0.003}.get(t, 0.0)  # 200, 400: mid-request
                kill = threading.Timer(delay, os.kill, (pid, signal.SIGKILL))
                kill.start()
                if not delay:
                    kill.join()
            action = step_retrying(actors, agent, actor_run, request_id=f"step-{t}")
            if kill is not None:
                kill.join()
            assert action == step(reference, reference_agent, reference_run)
        assert learned(actors, agent) == learned(reference, reference_agent)
        assert len(set(killed)) == 5 and actor_processes(remote_server) not in ([], killed)


@pytest.mark.slow
def test_front_workers_killed_mid_request_lose_nothing(tmp_path):
    """Two front workers; both are killed while a slow request waits on the agent's actor.
    uvicorn starts them again; every acknowledged step is there, the request in flight
    was applied whole or not at all, and the agent steps on."""
    env = {"WORLDPLAN_DATA": str(tmp_path), "WORLDPLAN_WORKERS": "2"}
    server, run = ray_server(**env), Run()
    url = server.start()
    try:
        client = PlannerClient(url, timeout=60)
        agent = client.create_agent(**body(run.env))["agent_id"]
        for _ in range(50):
            step(client, agent, run)
        before = client.get_agent(agent)["statistics"]["transitions"]
        rng = np.random.default_rng(0)
        batch = [
            {
                "state": rng.normal(size=5).tolist(),
                "action": [0.1],
                "next_state": rng.normal(size=5).tolist(),
                "reinforcement": [0.5],
            }
            for _ in range(400)
        ]
        tree = process_tree(server.pid)  # the uvicorn workers, not Ray's processes
        worker_pids = [p for p in tree if "multiprocessing.spawn" in _cmdline(p)]
        assert len(worker_pids) == 2
        sender = subprocess.Popen(  # the slow request, from another process
            [sys.executable, "-c", _POST.format(url=url, agent=agent, batch=batch)],
            stdout=subprocess.PIPE,
            text=True,
        )
        assert sender.stdout.readline() == "sending\n"
        time.sleep(0.3)
        for pid in worker_pids:
            os.kill(pid, signal.SIGKILL)
        assert sender.communicate(timeout=60)[0] == "dropped\n"  # killed mid-request
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # uvicorn starts new workers
            try:
                stats = PlannerClient(url).get_agent(agent)["statistics"]
                break
            except Exception:  # noqa: BLE001 - not up yet
                time.sleep(0.2)
        assert stats["steps"] == 50
        assert stats["transitions"] in (before, before + 400)  # the batch: whole or not at all
        client = PlannerClient(url)
        for _ in range(20):
            step(client, agent, run)
        assert client.get_agent(agent)["statistics"]["steps"] == 70
    finally:
        server.stop()


_POST = """
import httpx
print("sending", flush=True)
try:
    httpx.post("{url}/v1/agents/{agent}/transitions", json={{"transitions": {batch}}}, timeout=60)
    print("answered")
except httpx.HTTPError:
    print("dropped")
"""


def _cmdline(pid: int) -> str:
    try:
        line = open(f"/proc/{pid}/cmdline", "rb").read()
    except OSError:
        return ""
    return line.replace(b"\0", b" ").decode("utf-8", "replace")


def test_an_unreachable_ray_head_is_a_clear_error_at_once():
    address = f"127.0.0.1:{free_port()}"
    start = time.monotonic()
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "worldplan.cli.main",
            "serve",
            "--ray",
            address,
            "--insecure",
            "--data",
            ":memory:",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode != 0 and time.monotonic() - start < 30
    assert f"worldplan serve: ray='{address}': no Ray head answers there" in done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.slow
def test_a_server_joins_a_running_cluster_and_a_graceful_stop_snapshots(tmp_path):
    """`--ray HOST:PORT` joins the Ray instance this test starts (as a lab's head would
    be); SIGTERM on a server that started its own instance snapshots every agent first."""
    import ray

    from worldplan.service.store import SqliteStore

    ray.init(include_dashboard=False, log_to_driver=False, num_cpus=2)
    try:
        address = ray.get_runtime_context().gcs_address
        run = Run()
        with ray_server(WORLDPLAN_RAY=address) as url, PlannerClient(url) as client:
            agent = client.create_agent(**body(run.env))["agent_id"]
            step(client, agent, run)
            assert agent in ray.util.list_named_actors(all_namespaces=True)[0].values()
    finally:
        ray.shutdown()
    server, run = ray_server(WORLDPLAN_DATA=str(tmp_path)), Run()
    with PlannerClient(server.start()) as client:
        agent = client.create_agent(**body(run.env))["agent_id"]
        for _ in range(30):
            step(client, agent, run)
    assert server.stop() == 0
    stored = SqliteStore(tmp_path).agent(agent)
    assert stored.log == [] and stored.sequence == 30


@pytest.mark.slow
def test_tenants_own_their_agents_through_a_ray_front(tmp_path):
    tokens = tmp_path / "tokens"
    tokens.write_text("alice alice-token-0123456789abcdef\nbob bob-token-0123456789abcdef\n")
    with (
        ray_server(WORLDPLAN_TOKENS=str(tokens)) as url,
        PlannerClient(url, token="alice-token-0123456789abcdef") as alice,
        PlannerClient(url, token="bob-token-0123456789abcdef") as bob,
    ):
        agent = alice.create_agent(state_dim=2, action_dim=1)["agent_id"]
        assert alice.step(agent, [0.1, 0.2]).action is not None
        assert bob.list_agents() == [] and [a["owner"] for a in alice.list_agents()] == ["alice"]
        with pytest.raises(PlannerError) as hidden:
            bob.step(agent, [0.1, 0.2])
        assert hidden.value.status == 404
        with pytest.raises(PlannerError) as unauthorised:
            PlannerClient(url, token="").list_agents()
        assert unauthorised.value.status == 401
        alice.delete_agent(agent)


@pytest.mark.slow
def test_metrics_count_every_front_worker():
    """Two front workers each answer some of the steps (a new connection each); whichever
    answers /metrics counts them all, and shows the agent's model error."""
    with ray_server(WORLDPLAN_WORKERS="2") as url:
        with PlannerClient(url) as client:
            agent = client.create_agent(state_dim=2, action_dim=1)["agent_id"]
        for k in range(30):
            with PlannerClient(url) as fresh:  # a connection of its own: either worker
                fresh.step(agent, [0.1 * k, 0.2], None if k == 0 else 0.5)
        route = 'route="/v1/agents/{agent_id}/step",status="200"'
        for _ in range(6):  # several scrapes, so both workers answer one
            text = httpx.get(f"{url}/metrics").text
            (count,) = [
                float(line.rsplit(" ", 1)[1])
                for line in text.splitlines()
                if line.startswith("worldplan_requests_total{") and route in line
            ]
            assert count == 30
            assert f'worldplan_model_error{{agent_id="{agent}"}}' in text


@pytest.mark.slow
def test_an_idle_agent_s_process_ends_and_its_agent_steps_on_bit_for_bit(tmp_path):
    """With a store and --idle-seconds 1, an agent's actor snapshots it and ends once idle;
    its next request starts a process that rebuilds it, and it steps on as an agent that
    never left does."""
    reference_run, actor_run = Run(), Run()
    server = ray_server(WORLDPLAN_DATA=str(tmp_path), WORLDPLAN_IDLE_SECONDS="1")
    remote = server.start()
    try:
        with LocalServer() as local, PlannerClient(local) as reference:
            actors = PlannerClient(remote)
            reference_agent = reference.create_agent(**body(reference_run.env))["agent_id"]
            agent = actors.create_agent(**body(actor_run.env))["agent_id"]
            for _ in range(60):
                expected = step(reference, reference_agent, reference_run)
                assert step(actors, agent, actor_run) == expected
            deadline = time.monotonic() + 30
            while actor_processes(server) and time.monotonic() < deadline:
                time.sleep(0.2)
            assert actor_processes(server) == []  # idle: its process is gone
            assert [a["loaded"] for a in actors.list_agents()] == [False]
            for _ in range(60):
                expected = step(reference, reference_agent, reference_run)
                assert step(actors, agent, actor_run) == expected
            assert learned(actors, agent) == learned(reference, reference_agent)
    finally:
        server.stop()
