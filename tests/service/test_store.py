"""The durable registry over a real SQLite file and a real PostgreSQL server: an agent rebuilt
from the store is the agent that would have existed without the crash, bit for bit; bad
stores are refused by name."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest

from tests.service.stores import REQUEST, build, drive, kept_ids, opened, registry, same
from worldplan.models import Objective, StateTerm
from worldplan.service.store import FILE_NAME, PostgresStore, SqliteStore, StoreError, encode_state


@pytest.mark.parametrize("every", [1000, 37])  # the log alone; snapshots between
@pytest.mark.slow
def test_an_agent_rebuilt_from_the_store_is_the_same_agent(where, every):
    first = registry(where, every)
    agent = first.create(build(REQUEST), REQUEST)
    drive(agent, 150)
    with agent.lock:
        agent.plan([0.3, -0.2], None)  # counted, and logged
        agent.set_objective(Objective(terms=(StateTerm((0.0, 1.0), 0.0, 0.1),)))
    assert agent.wait_refit(60)
    drive(agent, 30, start=1)
    # no close(): the process "dies" here (and its agent stops writing); a second registry
    # opens the same file
    agent.journal = None
    again = registry(where, every).get(agent.id)
    same(agent, again)
    assert again.request == agent.request
    assert again.stats.steps == agent.stats.steps == 180
    assert again.stats.plans == agent.stats.plans and again.stats.episodes == agent.stats.episodes
    assert drive(again, 100, start=2) == drive(agent, 100, start=2)  # the next 100 actions


def test_a_reference_agent_never_stored_matches(where):
    """Storing changes nothing: the stored agent steps as one kept in memory only."""
    from worldplan.models.agent import Agent

    stored = registry(where).create(build(REQUEST), REQUEST)
    memory = Agent("reference", build(REQUEST))
    assert drive(stored, 120) == drive(memory, 120)
    same(stored, memory)


def test_delete_removes_the_agent_from_the_store(where):
    first = registry(where)
    kept, gone = (first.create(build(REQUEST), REQUEST) for _ in range(2))
    first.delete(gone.id)
    assert kept_ids(registry(where)) == [kept.id]


def test_close_snapshots_and_empties_the_log(where):
    first = registry(where)
    agent = first.create(build(REQUEST), REQUEST)
    drive(agent, 50)
    first.close()
    stored = opened(where).agent(agent.id)
    assert stored.log == [] and stored.sequence == 50


def test_a_full_store_answers_507_and_keeps_what_was_acknowledged(tmp_path):
    first = registry(tmp_path)
    agent = first.create(build(REQUEST), REQUEST)
    drive(agent, 20)
    database = first.store._db
    pages = database.execute("PRAGMA page_count").fetchone()[0]
    database.execute(f"PRAGMA max_page_count={pages}")  # no room for one more page
    with pytest.raises(StoreError) as full:
        drive(first.get(agent.id), 400, start=5)
    assert full.value.status == 507 and str(tmp_path / FILE_NAME) in str(full.value)
    reloaded = first.get(agent.id)  # replaced by what the store holds
    assert reloaded is not agent and agent.deleted
    assert registry(tmp_path).get(agent.id).stats.steps == reloaded.stats.steps


def test_a_file_that_is_not_a_database_is_refused_by_name(tmp_path):
    (tmp_path / FILE_NAME).write_bytes(b"not a database" * 100)
    with pytest.raises(StoreError, match=f"store {tmp_path / FILE_NAME}: file is not a database"):
        SqliteStore(tmp_path)


def test_a_store_of_another_schema_version_is_refused(tmp_path):
    SqliteStore(tmp_path).close()
    with sqlite3.connect(tmp_path / FILE_NAME) as db:
        db.execute("PRAGMA user_version=99")
    with pytest.raises(StoreError, match="schema version 99, this worldplan reads version 2"):
        SqliteStore(tmp_path)


def test_a_store_of_version_1_gains_the_owner_column_and_keeps_its_agents(tmp_path):
    store = SqliteStore(tmp_path)
    store.add_agent("a1", {"state_dim": 2}, encode_state({"x": np.arange(3.0)}), "alice")
    store.close()
    with sqlite3.connect(tmp_path / FILE_NAME) as db:  # the agents table as version 1 had it
        db.executescript(
            "PRAGMA foreign_keys=OFF; CREATE TABLE old (id TEXT PRIMARY KEY, created REAL NOT "
            "NULL, request TEXT NOT NULL); INSERT INTO old SELECT id, created, request FROM "
            "agents; DROP TABLE agents; ALTER TABLE old RENAME TO agents; PRAGMA user_version=1;"
        )
    store = SqliteStore(tmp_path)
    stored = store.agent("a1")
    assert (stored.id, stored.owner, stored.request) == ("a1", "", {"state_dim": 2})
    store.close()
    with sqlite3.connect(tmp_path / FILE_NAME) as db:
        assert db.execute("PRAGMA user_version").fetchone() == (2,)


def test_a_folder_that_cannot_be_made_is_refused_by_name(tmp_path):
    blocked = tmp_path / "file"
    blocked.write_text("")
    with pytest.raises(StoreError, match=f"store {blocked / FILE_NAME}"):
        SqliteStore(blocked)


def test_a_truncated_file_is_refused_by_name(tmp_path):
    first = registry(tmp_path)
    drive(first.create(build(REQUEST), REQUEST), 200)
    first.close()
    path = tmp_path / FILE_NAME
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(StoreError, match=f"store {path}: "):
        registry(tmp_path)


def test_an_imported_model_is_snapshotted_at_once(where):
    from worldplan.service.schemas import ModelWeights
    from worldplan.service.weights import export_weights, import_weights

    first = registry(where)
    agent = first.create(build(REQUEST), REQUEST)
    drive(agent, 30)
    with agent.lock:
        weights = export_weights(agent).model_dump()
        weights["theta"] = [0.5 * w for w in weights["theta"]]
        import_weights(agent, ModelWeights(**weights))
        agent.saved()
    stored = first.store.agent(agent.id)
    assert stored.log == [] and stored.sequence == 30
    agent.journal = None  # the process "dies"; what it imported was not logged, but stored
    assert registry(where).get(agent.id).model.theta.tolist() == agent.model.theta.tolist()


def snapshot_mid_refit(where):
    """An agent snapshotted (as a shutdown does) while its cost-to-go re-fits."""
    first = registry(where)
    agent = first.create(build(REQUEST), REQUEST)
    drive(agent, 60)
    with agent.lock:
        agent.set_objective(Objective(reinforcement_target=0.9))
        assert agent.value.refitting
        agent.journal.snapshot()
    return first, agent


@pytest.mark.slow
def test_a_snapshot_taken_during_a_refit_fits_again_when_loaded(where):
    _, agent = snapshot_mid_refit(where)
    agent.journal = None  # the process "dies" before its re-fit lands
    again = registry(where).get(agent.id)
    assert again.value.refitting and again.wait_refit(120)
    assert not again.value.refitting and again.request["objective"] == agent.request["objective"]


@pytest.mark.slow
def test_a_refit_logged_after_a_snapshot_taken_during_it_is_installed(where):
    first, agent = snapshot_mid_refit(where)
    assert agent.wait_refit(120)  # the original installs its fit and logs it
    assert [kind for _, kind, _ in first.store.agent(agent.id).log] == ["refit"]
    agent.journal = None
    again = registry(where).get(agent.id)
    assert not again.value.refitting


def test_stored_settings_this_version_refuses_are_named(where):
    first = registry(where)
    agent = first.create(build(REQUEST), REQUEST)
    first.store._write(
        [("UPDATE snapshots SET request = ? WHERE agent_id = ?", ('{"state_dim": 0}', agent.id))]
    )
    again = registry(where)  # opens whatever it holds: the agent fails at its first request
    with pytest.raises(StoreError, match=f"agent {agent.id} cannot be rebuilt"):
        again.get(agent.id)


def test_a_stream_of_a_reloaded_agent_closes_with_1012(tmp_path):
    from fastapi.testclient import TestClient
    from starlette.websockets import WebSocketDisconnect

    from worldplan.service.app import create_app
    from worldplan.service.settings import Settings

    app = create_app(Settings(jit=False, data=str(tmp_path)))
    with TestClient(app) as client:
        agent_id = client.post("/v1/agents", json=REQUEST).json()["agent_id"]
        with client.websocket_connect(f"/v1/agents/{agent_id}/stream") as stream:
            stream.send_json({"state": [0.1, 0.2], "reinforcement": None})
            assert stream.receive_json()["action"] is not None
            registry = app.state.agents.registry
            agent = registry.get(agent_id)
            with agent.lock:
                registry.reload(agent)  # as after a failed write
            with pytest.raises(WebSocketDisconnect) as closed:
                stream.receive_json()
        assert closed.value.code == 1012 and "reloaded from the store" in closed.value.reason
        assert client.get(f"/v1/agents/{agent_id}").json()["statistics"]["steps"] == 1


def test_postgres_refuses_a_store_of_another_schema_version(postgres_url):
    import psycopg

    opened(postgres_url).close()
    with psycopg.connect(postgres_url, autocommit=True) as db:
        db.execute("UPDATE worldplan_schema SET version = 99")
    with pytest.raises(StoreError, match="schema version 99, this worldplan reads version 2"):
        opened(postgres_url)


def test_postgres_unreachable_is_one_line_naming_the_url_but_not_the_password():
    from worldplan.client.local_server import free_port

    url = f"postgresql://worldplan:secret@127.0.0.1:{free_port()}/agents"
    with pytest.raises(StoreError) as refused:
        PostgresStore(url)
    message = str(refused.value)
    assert message.startswith(f"store postgresql://worldplan@127.0.0.1:{url.split(':')[3]}")
    assert "secret" not in message and "\n" not in message and refused.value.status == 503


def test_processes_starting_at_once_make_the_tables_once(postgres_url):
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(4) as pool:
        stores = list(pool.map(lambda _: opened(postgres_url), range(4)))
    stores[0].add_agent("a", {}, b"")
    assert [[row[0] for row in store.summaries()] for store in stores] == [["a"]] * 4


@pytest.mark.slow
def test_a_database_server_restart_loses_nothing_acknowledged(postgres_server, postgres_url):
    """The server stops under a stepping agent: the step in flight is a 503 and not applied
    (the agent is unloaded, not left ahead of the store); once the server is back, the
    agent is rebuilt from the store and steps on exactly as one that never saw the outage."""
    first = registry(postgres_url)
    agent = first.create(build(REQUEST), REQUEST)
    reference = registry(postgres_url).get(agent.id)  # a twin, its journal detached
    reference.journal = None
    assert drive(agent, 40) == drive(reference, 40)
    postgres_server.stop()
    try:
        with pytest.raises(StoreError) as down:
            drive(agent, 1, start=1)
        assert down.value.status == 503 and agent.deleted
        with pytest.raises(StoreError):
            first.get(agent.id)  # still down: answered, not served stale
    finally:
        postgres_server.start()
    back = first.get(agent.id)
    assert back.stats.steps == 40
    assert drive(back, 30, start=2) == drive(reference, 30, start=2)
    same(registry(postgres_url).get(back.id), back)
    postgres_server.stop()  # and once more: an unloaded agent can still be deleted after
    try:
        with pytest.raises(StoreError):
            drive(back, 1, start=3)
    finally:
        postgres_server.start()
    first.delete(back.id)
    assert kept_ids(registry(postgres_url)) == []
