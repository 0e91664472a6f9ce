"""Fixtures: an in-process TestClient, and a real uvicorn server on loopback."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient

from worldplan.service.app import create_app
from worldplan.service.settings import Settings

SMALL = {"state_dim": 2, "action_dim": 1, "action_low": -1.0, "action_high": 1.0, "seed": 3}


@pytest.fixture
def client() -> Iterator[TestClient]:
    with TestClient(create_app(Settings(jit=False, max_body_bytes=64 * 1024))) as test_client:
        yield test_client


@pytest.fixture
def agent_id(client: TestClient) -> str:
    response = client.post("/v1/agents", json=SMALL)
    assert response.status_code == 201, response.text
    return response.json()["agent_id"]


@pytest.fixture(scope="session")
def postgres_server() -> Iterator:
    """A PostgreSQL server on loopback for the whole run."""
    from tests.service.postgres import INSTALL, PostgresServer, binaries

    folder = binaries()
    if folder is None:
        pytest.skip(f"PostgreSQL's initdb and pg_ctl are not installed: {INSTALL}")
    server = PostgresServer(folder)
    server.start()
    try:
        yield server
    finally:
        server.remove()


@pytest.fixture
def postgres_url(postgres_server) -> str:
    """An empty database of its own on that server."""
    return postgres_server.new_database()


@pytest.fixture(params=["sqlite", "postgresql"])
def where(request, tmp_path):
    """A store's place: an SQLite folder, or a PostgreSQL database's URL."""
    return tmp_path if request.param == "sqlite" else request.getfixturevalue("postgres_url")
