"""Work a request can ask for is bounded: a compilation over its memory limit leaves the
agent on the interpreted graph with a warning, and the agent keeps answering."""

from __future__ import annotations

import shutil

import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.settings import Settings
from tests.service.conftest import SMALL


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_a_failed_compilation_is_a_warning_and_the_agent_steps_on(monkeypatch, tmp_path):
    monkeypatch.setenv("WORLDPLAN_JIT", "1")
    monkeypatch.setenv("WORLDPLAN_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("WORLDPLAN_JIT_MEMORY_MB", "16")
    with TestClient(create_app(Settings(jit=True))) as client:
        body = {**SMALL, "planner": {"horizon": 3}}  # shapes no other test compiles
        agent = client.post("/v1/agents", json=body).json()["agent_id"]
        for k in range(200):
            reply = client.post(f"/v1/agents/{agent}/step", json={"state": [0.1 * k, 0.0]})
            assert reply.status_code == 200
            statistics = client.get(f"/v1/agents/{agent}").json()["statistics"]
            if not statistics["jit_pending"]:
                break
        assert not statistics["jit_pending"] and not statistics["compiled"]
        assert statistics["warnings"] and all(
            "failed" in warning and "interpreted" in warning for warning in statistics["warnings"]
        )
        assert (
            client.post(f"/v1/agents/{agent}/step", json={"state": [0.0, 0.0]}).status_code == 200
        )
