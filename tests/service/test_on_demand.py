"""Agents on demand and quotas: a durable registry loads an agent at its first request and
unloads it when idle, and the agent steps on bit for bit as if it had never left; the store
counts agents exactly against the service's and each tenant's limits, however many
registries share it; a tenant's creations a minute are capped with a 429."""

from __future__ import annotations

import threading
import time

import httpx
import numpy as np
import pytest

from tests.service.stores import REQUEST, build, drive, opened, same
from worldplan.client import LocalServer, PlannerClient, PlannerError
from worldplan.service.registry import DurableRegistry
from worldplan.service.store import RegistryFull


def durable(where, idle: float | None = None, limit: int = 8, owned: int | None = None):
    registry = DurableRegistry(
        limit, lambda: opened(where), build, max_owned=owned, idle_seconds=idle
    )
    registry.open()
    return registry


def test_an_idle_agent_leaves_memory_and_steps_on_bit_for_bit(where):
    reference, idling = durable(where), durable(where, idle=3600.0)
    kept = reference.create(build(REQUEST), REQUEST)
    agent = idling.create(build(REQUEST), REQUEST)
    drive(kept, 40)
    drive(agent, 40)
    agent.last_used -= 3600.0  # an hour without a request
    assert idling.unload_if_idle(agent)
    assert idling.all() == [] and agent.id in [row[0] for row in idling.unloaded()]
    back = idling.get(agent.id)  # its next request rebuilds it from its snapshot
    assert back is not agent and agent.deleted
    same(back, kept)
    drive(kept, 40, start=40)
    drive(back, 40, start=40)
    same(back, kept)


def test_an_agent_in_use_or_streaming_is_not_unloaded(where):
    registry = durable(where, idle=3600.0)
    agent = registry.create(build(REQUEST), REQUEST)
    assert not registry.unload_if_idle(agent)  # used a moment ago
    agent.last_used -= 3600.0
    agent.on_delete.append(lambda: None)  # an open stream
    assert not registry.unload_if_idle(agent)
    agent.on_delete.clear()
    with agent.lock:  # serving a request
        assert not registry.unload_if_idle(agent)
    assert registry.unload_if_idle(agent)


def test_a_registry_opens_without_loading_and_deletes_an_unloaded_agent(where):
    first = durable(where)
    ids = [first.create(build(REQUEST), REQUEST, owner="alice").id for _ in range(3)]
    first.close()
    again = durable(where)
    assert again.all() == [] and [row[:2] for row in again.unloaded()] == [
        (agent_id, "alice") for agent_id in ids
    ]
    assert again.owner(ids[0]) == "alice"  # known without loading it
    again.delete(ids[1])
    assert [row[0] for row in again.unloaded()] == [ids[0], ids[2]]
    assert again.get(ids[2]).id == ids[2] and [a.id for a in again.all()] == [ids[2]]


def test_the_store_counts_agents_exactly_across_registries(where):
    """Two registries on one store (two fronts, or two agents' processes under Ray) creating
    at once: exactly the limit is created, and a tenant's own limit holds beside it."""
    registries = [durable(where, limit=5, owned=3), durable(where, limit=5, owned=3)]
    made, refused = [], []

    def create(registry, owner):
        try:
            made.append((owner, registry.create(build(REQUEST), REQUEST, owner=owner).id))
        except RegistryFull as exc:
            refused.append(str(exc))

    threads = [
        threading.Thread(target=create, args=(registries[k % 2], owner))
        for k, owner in enumerate(["alice"] * 5 + ["bob"] * 3)
    ]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    owners = [owner for owner, _ in made]
    assert len(made) == 5 and len(refused) == 3
    assert owners.count("alice") <= 3 and owners.count("bob") <= 3
    assert len(opened(where).summaries()) == 5


@pytest.mark.slow
def test_a_server_with_many_stored_agents_answers_at_once_and_lists_them(tmp_path):
    env = {"WORLDPLAN_DATA": str(tmp_path), "WORLDPLAN_JIT": "0", "WORLDPLAN_IDLE_SECONDS": "1"}
    with LocalServer(env=env) as url, PlannerClient(url) as client:
        ids = [client.create_agent(state_dim=2, action_dim=1)["agent_id"] for _ in range(5)]
        client.step(ids[0], [0.1, 0.2])
    with LocalServer(env=env) as url, PlannerClient(url) as client:
        listed = client.list_agents()
        assert [a["agent_id"] for a in listed] == ids
        assert not any(a["loaded"] for a in listed) and listed[0]["statistics"] is None
        assert client.get_agent(ids[0])["statistics"]["steps"] == 1  # loaded at its request
        assert client.step(ids[0], [0.2, 0.1], 0.5).action is not None
        deadline = time.monotonic() + 20  # idle for a second: it leaves memory again
        while time.monotonic() < deadline and client.list_agents()[0]["loaded"]:
            time.sleep(0.2)
        assert not client.list_agents()[0]["loaded"]
        assert client.get_agent(ids[0])["statistics"]["steps"] == 2


@pytest.mark.slow
def test_quotas_per_tenant_over_http(tmp_path):
    tokens = tmp_path / "tokens"
    tokens.write_text("alice alice-token-0123456789abcdef\nbob bob-token-0123456789abcdef\n")
    env = {
        "WORLDPLAN_TOKENS": str(tokens),
        "WORLDPLAN_JIT": "0",
        "WORLDPLAN_TENANT_MAX_AGENTS": "2",
        "WORLDPLAN_TENANT_CREATIONS_PER_MINUTE": "3",
    }
    with (
        LocalServer(env=env) as url,
        PlannerClient(url, token="alice-token-0123456789abcdef") as alice,
        PlannerClient(url, token="bob-token-0123456789abcdef") as bob,
    ):
        first, _ = (alice.create_agent(state_dim=2, action_dim=1) for _ in range(2))
        with pytest.raises(PlannerError) as full:
            alice.create_agent(state_dim=2, action_dim=1)
        assert full.value.status == 409 and "per tenant" in str(full.value)
        assert bob.create_agent(state_dim=2, action_dim=1)["owner"] == "bob"
        alice.delete_agent(first["agent_id"])
        fast = httpx.post(  # the fourth creation this minute
            f"{url}/v1/agents",
            json={"state_dim": 2, "action_dim": 1},
            headers={"authorization": "Bearer alice-token-0123456789abcdef"},
        )
        assert fast.status_code == 429 and "3 agents a minute" in fast.json()["detail"]
        assert 1 <= int(fast.headers["retry-after"]) <= 60
        assert np.isfinite(bob.step(bob.list_agents()[0]["agent_id"], [0.1, 0.2]).action).all()
