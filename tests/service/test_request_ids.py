"""Steps with a client's `request_id`: the same step sent again gets the same answer and is
not applied twice, over HTTP, the batched route and the WebSocket, and after a crash (from
the log and from a snapshot); only the agent's last step can be sent again, and only with
its own body."""

from __future__ import annotations

import numpy as np
import pytest

from tests.service.conftest import SMALL
from worldplan.service.registry import DurableRegistry
from worldplan.service.schemas import AgentCreate
from worldplan.service.store import SqliteStore


def steps_of(client, agent_id: str) -> int:
    return client.get(f"/v1/agents/{agent_id}").json()["statistics"]["steps"]


def test_a_step_sent_again_is_answered_as_before_and_not_applied(client, agent_id):
    url = f"/v1/agents/{agent_id}/step"
    client.post(url, json={"state": [0.1, 0.2], "request_id": "s-1"})
    body = {"state": [0.3, -0.1], "reinforcement": 0.4, "request_id": "s-2"}
    first = client.post(url, json=body)
    again = client.post(url, json=body)
    assert first.status_code == again.status_code == 200
    assert again.json() == first.json() and steps_of(client, agent_id) == 2
    other = client.post(url, json={**body, "request_id": "s-3"})  # a new id: a new step
    assert other.status_code == 200 and steps_of(client, agent_id) == 3
    old = client.post(url, json={**body, "request_id": "s-2"})  # not the last one: applied
    assert old.status_code == 200 and steps_of(client, agent_id) == 4
    client.post(url, json={"state": [0.0, 0.0], "reinforcement": 0.1})  # no id: forgets
    assert client.post(url, json={**body, "request_id": "s-2"}).status_code == 200
    assert steps_of(client, agent_id) == 6


def test_a_batched_step_sent_again_is_answered_as_before(client, agent_id):
    url = f"/v1/agents/{agent_id}/steps"
    client.post(url, json={"states": [[0.1, 0.2], [0.0, 0.3]], "request_id": "b-1"})
    body = {"states": [[0.2, 0.1], [0.1, 0.2]], "reinforcements": [0.5, 0.6], "request_id": "b-2"}
    first, again = client.post(url, json=body), client.post(url, json=body)
    assert again.json() == first.json() and steps_of(client, agent_id) == 4


def test_over_the_websocket_too(client, agent_id):
    with client.websocket_connect(f"/v1/agents/{agent_id}/stream") as stream:
        stream.send_json({"state": [0.1, 0.2], "request_id": "w-1"})
        first = stream.receive_json()
        stream.send_json({"state": [0.1, 0.2], "request_id": "w-1"})
        assert stream.receive_json() == first
    assert steps_of(client, agent_id) == 1


def test_the_last_id_with_another_body_is_a_422_and_changes_nothing(client, agent_id):
    url = f"/v1/agents/{agent_id}/step"
    body = {"state": [0.3, -0.1], "reinforcement": 0.4, "request_id": "c-1"}
    first = client.post(url, json=body).json()
    changed = client.post(url, json={**body, "state": [0.3, 0.1]})
    assert changed.status_code == 422
    assert changed.json()["detail"].startswith("request_id='c-1': ")
    assert steps_of(client, agent_id) == 1
    assert client.post(url, json={**body, "state": [0.3, -0.1]}).json() == first  # the same
    batch = f"/v1/agents/{agent_id}/steps"
    client.post(batch, json={"states": [[0.1, 0.2]], "request_id": "c-2"})
    again = {"states": [[0.1, 0.2]], "terminals": [True], "request_id": "c-2"}
    refused = client.post(batch, json=again)
    assert refused.status_code == 422 and "request_id" in refused.json()["detail"]
    with client.websocket_connect(f"/v1/agents/{agent_id}/stream") as stream:
        stream.send_json({"state": [0.1, 0.2], "request_id": "c-3"})
        stream.receive_json()
        stream.send_json({"state": [0.2, 0.2], "request_id": "c-3"})
        problem = stream.receive_json()
        assert problem["status"] == 422 and "request_id" in problem["detail"]
        stream.send_json({"state": [0.2, 0.2], "request_id": "c-4"})  # the stream goes on
        assert "action" in stream.receive_json()
    assert steps_of(client, agent_id) == 4


@pytest.mark.parametrize("bad", ["", "x" * 65, "with space", "ü", 7])
def test_a_bad_request_id_is_a_422_naming_it(client, agent_id, bad):
    reply = client.post(f"/v1/agents/{agent_id}/step", json={"state": [0.1], "request_id": bad})
    assert reply.status_code == 422 and "request_id" in reply.json()["detail"]
    assert steps_of(client, agent_id) == 0


def build(request: dict):
    return AgentCreate.model_validate(request).to_core(jit=False)


@pytest.mark.parametrize("every", [1000, 1])  # the log after the snapshot; a snapshot last
def test_after_a_crash_the_last_step_is_still_answered_and_not_applied_again(tmp_path, every):
    request = AgentCreate.model_validate(SMALL).model_dump()

    def opened() -> DurableRegistry:
        registry = DurableRegistry(4, lambda: SqliteStore(tmp_path), build, snapshot_every=every)
        registry.open()
        return registry

    agent = opened().create(build(request), request)
    rng = np.random.default_rng(0)
    for t in range(30):
        state = rng.normal(size=2).tolist()
        with agent.lock:
            result = agent.step(state, [0.5], False, request_id=f"r{t}")
    agent.journal = None  # the process dies before the reply of r29 reached the client
    again = opened().get(agent.id)
    with again.lock:
        with pytest.raises(ValueError, match="request_id='r29'"):  # the id with another step
            again.step([9.0, 9.0], [0.1], False, request_id="r29")
        retried = again.step(state, [0.5], False, request_id="r29")  # the client's retry
    assert again.stats.steps == 30 and retried.actions.tolist() == result.actions.tolist()
    assert retried.energies == result.energies and retried.status == result.status
    assert again.repeated("r29").model_error == agent.repeated("r29").model_error
