"""The WebSocket against a real uvicorn on loopback: every bad message gets a problem
message or a documented close code, never a dropped connection; a deleted agent's streams
close; WebSocket steps count in /metrics like HTTP's; the agent cap holds under races."""

from __future__ import annotations

import json
import threading

import httpx
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from tests.service.conftest import SMALL
from worldplan.client import LocalServer
from worldplan.models.errors import NotFound
from worldplan.service.registry import MemoryRegistry, RegistryFull
from worldplan.service.routes.stream import GONE
from worldplan.service.schemas import AgentCreate

CAP = 1 << 20  # the service's default body cap


def _ws(url: str, agent: str):
    return connect(
        url.replace("http", "ws") + f"/v1/agents/{agent}/stream",
        max_size=None,
        compression=None,
        proxy=None,
    )


def _agent(url: str) -> str:
    return httpx.post(url + "/v1/agents", json=SMALL).json()["agent_id"]


@pytest.mark.parametrize(
    ("message", "status", "match"),
    [
        (b"\x00\x01binary", 422, "binary frames"),
        ("not json at all", 422, "malformed JSON"),
        ('"a bare string"', 422, "body"),
        ("[1, 2]", 422, "body"),
        ('{"state": [0, 0], "reinforcement": 1e308}', 422, "reinforcement"),
        (json.dumps({"state": [0.0] * (CAP // 4)}), 413, f"exceeds {CAP} bytes"),
    ],
    ids=["binary", "not-json", "bare-string", "array", "huge-number", "over-cap"],
)
def test_a_bad_message_gets_a_problem_and_the_stream_stays_open(live_url, message, status, match):
    agent = _agent(live_url)
    with _ws(live_url, agent) as ws:
        ws.send(json.dumps({"state": [0.1, 0.2]}))
        assert json.loads(ws.recv())["action"] is not None
        ws.send(message)
        problem = json.loads(ws.recv())
        assert problem["status"] == status and match in problem["detail"], problem
        ws.send(json.dumps({"state": [0.2, 0.1], "reinforcement": 1.0}))
        assert json.loads(ws.recv())["action"] is not None  # still open, still stepping
    stats = httpx.get(f"{live_url}/v1/agents/{agent}").json()["statistics"]
    assert stats["steps"] == 2 and stats["transitions"] == 1  # the bad message changed nothing


def test_a_frame_far_over_the_cap_closes_with_1009_and_the_server_carries_on():
    # A small cap, so that the frame fits the socket buffers and the close frame is read
    # rather than a reset of the connection while the client is still writing.
    with LocalServer(env={"WORLDPLAN_JIT": "0", "WORLDPLAN_MAX_BODY_BYTES": "4096"}) as url:
        agent = _agent(url)
        with _ws(url, agent) as ws:
            ws.send("x" * 3 * 4096)
            with pytest.raises(ConnectionClosed) as closed:
                ws.recv()
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 1009
        with _ws(url, agent) as again:
            again.send(json.dumps({"state": [0.1, 0.2]}))
            assert json.loads(again.recv())["action"] is not None


@pytest.mark.parametrize("idle", [False, True], ids=["stepping", "idle"])
def test_deleting_an_agent_closes_its_open_streams(live_url, idle):
    """Closed with GONE at once: an idle stream by the server itself, a stepping one before
    its next step is taken."""
    agent = _agent(live_url)
    with _ws(live_url, agent) as ws:
        ws.send(json.dumps({"state": [0.1, 0.2]}))
        ws.recv()
        assert httpx.delete(f"{live_url}/v1/agents/{agent}").status_code == 204
        with pytest.raises(ConnectionClosed) as closed:
            if not idle:
                ws.send(json.dumps({"state": [0.2, 0.1], "reinforcement": 1.0}))
            ws.recv(timeout=5)
    assert closed.value.rcvd.code == GONE and agent in closed.value.rcvd.reason
    stats = httpx.get(f"{live_url}/v1/agents").json()["agents"]
    assert agent not in [a["agent_id"] for a in stats]


def test_websocket_steps_are_counted_and_a_deleted_agents_series_go(live_url):
    def plans() -> float:
        text = httpx.get(live_url + "/metrics").text
        return float(text.split("worldplan_plan_seconds_count ")[1].split()[0])

    agent = _agent(live_url)
    before = plans()
    for k in range(2):
        httpx.post(f"{live_url}/v1/agents/{agent}/step", json={"state": [0.1 * k, 0.0]})
    with _ws(live_url, agent) as ws:
        for k in range(5):
            ws.send(json.dumps({"state": [0.0, 0.1 * k], "reinforcement": 0.5}))
            ws.recv()
    assert plans() - before == 7
    assert f'agent_id="{agent}"' in httpx.get(live_url + "/metrics").text
    httpx.delete(f"{live_url}/v1/agents/{agent}")
    assert f'agent_id="{agent}"' not in httpx.get(live_url + "/metrics").text


def test_concurrent_creates_never_pass_the_cap():
    registry = MemoryRegistry(max_agents=4)
    config = AgentCreate(**SMALL).to_core(jit=False)
    outcomes: list[str] = []
    start = threading.Barrier(8)

    def create() -> None:
        start.wait()
        try:
            registry.create(config, {})
            outcomes.append("created")
        except RegistryFull:
            outcomes.append("full")

    threads = [threading.Thread(target=create) for _ in range(8)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(60)
    assert sorted(outcomes) == ["created"] * 4 + ["full"] * 4
    assert len(registry.all()) == 4


def test_a_deleted_agent_refuses_the_step_its_caller_already_held():
    registry = MemoryRegistry(max_agents=2)
    agent = registry.create(AgentCreate(**SMALL).to_core(jit=False), {})
    registry.delete(agent.id)
    with pytest.raises(NotFound, match=agent.id):
        agent.step([0.0, 0.0], None, False)
