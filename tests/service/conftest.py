"""Fixtures: an in-process TestClient, and a real uvicorn server on loopback."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.settings import Settings
from sims.client import PlannerClient
from sims.server import LocalServer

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
def live_url() -> Iterator[str]:
    with LocalServer(env={"WORLDPLAN_JIT": "0"}) as url:
        yield url


@pytest.fixture
def planner_client(live_url: str) -> Iterator[PlannerClient]:
    with PlannerClient(live_url) as http:
        yield http
