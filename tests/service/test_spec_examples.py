"""The request examples in the contract are valid requests: the server accepts each of them,
in order, on an agent made from the spec's own creation example."""

from __future__ import annotations

import json
from pathlib import Path

import httpx
import pytest

SPEC = json.loads((Path(__file__).parents[2] / "openapi" / "openapi.json").read_text())
SCHEMAS = SPEC["components"]["schemas"]


def examples(name: str) -> list[dict]:
    return SCHEMAS[name]["examples"]


@pytest.mark.parametrize(
    "name", ["AgentCreate", "StepRequest", "PlanRequest", "TransitionBatch", "ObjectiveSchema"]
)
def test_every_request_body_has_examples(name):
    assert examples(name)


def test_the_examples_are_accepted_as_written(live_url):
    with httpx.Client(base_url=live_url, timeout=60) as http:
        for create in examples("AgentCreate"):
            created = http.post("/v1/agents", json=create)
            assert created.status_code == 201, created.text
            agent = f"/v1/agents/{created.json()['agent_id']}"
            for step in examples("StepRequest"):
                assert http.post(f"{agent}/step", json=step).status_code == 200
            for plan in examples("PlanRequest"):
                assert len(http.post(f"{agent}/plan", json=plan).json()["action"]) == 1
            for batch in examples("TransitionBatch"):
                reply = http.post(f"{agent}/transitions", json=batch)
                assert reply.json()["accepted"] == len(batch["transitions"]), reply.text
            for objective in examples("ObjectiveSchema"):
                assert http.put(f"{agent}/objective", json=objective).status_code == 200
            assert http.delete(agent).status_code == 204
