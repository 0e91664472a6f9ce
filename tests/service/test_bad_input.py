"""Bad input gets a 4xx problem+json naming the field and the value; nothing is lost."""

from __future__ import annotations

import json
import re

import pytest

from tests.service.conftest import SMALL

STEP = "/v1/agents/{id}/step"
BAD_REQUESTS = [
    ("POST", STEP, '{"state": [NaN, 0.0]}', 422, r"state.0=nan: Input should be a finite"),
    ("POST", STEP, '{"state": [Infinity, 0.0]}', 422, r"state.0=inf"),
    ("POST", STEP, '{"state": [0.0, 0.0], "reinforcement": -Infinity}', 422, r"reinforcement"),
    ("POST", STEP, '{"state": [0.0, 0.0, 1.0]}', 422, r"state=\[0.0, 0.0, 1.0\]: must have shape"),
    (
        "POST",
        STEP,
        '{"state": [0.0, 0.0], "reinforcement": [1, 2]}',
        422,
        r"reinforcement=\[1.0, 2.0\]: must have shape \(1,\)",
    ),
    ("POST", STEP, '{"state": [0.0, ', 422, r"malformed JSON"),
    ("POST", STEP, '{"stat": [0.0, 0.0]}', 422, r"state=.*Field required"),
    ("POST", STEP, '{"state": "up"}', 422, r"state='up'"),
    ("POST", "/v1/agents/nope/step", '{"state": [0.0, 0.0]}', 404, r"agent 'nope' not found"),
    (
        "POST",
        "/v1/agents/{id}/plan",
        '{"state": [0.0, 0.0], "initial_plan": [[0.0]]}',
        422,
        r"initial_plan=\[\[0.0\]\]: must have shape \(4, 1\)",
    ),
    (
        "POST",
        "/v1/agents",
        json.dumps({**SMALL, "action_low": 1.0, "action_high": -1.0}),
        422,
        r"action_low=1.0: must not exceed action_high=-1.0",
    ),
    (
        "POST",
        "/v1/agents",
        json.dumps({**SMALL, "planner": {"horizon": 100000}}),
        422,
        r"planner.horizon=100000: Input should be less than or equal to 128",
    ),
    (
        "POST",
        "/v1/agents",
        json.dumps({**SMALL, "planner": {"iterations": 10**6}}),
        422,
        r"planner.iterations=1000000: Input should be less than or equal to 1000",
    ),
    (
        "POST",
        "/v1/agents",
        json.dumps({**SMALL, "model": {"hidden_sizes": [100000]}}),
        422,
        r"model.hidden_sizes.0=100000: Input should be less than or equal to 256",
    ),
    (
        "POST",
        "/v1/agents",
        json.dumps({**SMALL, "model": {"kind": "lstm"}}),
        422,
        r"model.kind='lstm'",
    ),
    ("POST", "/v1/agents", json.dumps({**SMALL, "state_dim": 0}), 422, r"state_dim=0"),
    (
        "POST",
        "/v1/agents",
        json.dumps(
            {
                **SMALL,
                "model": {"hidden_sizes": [256] * 4},
                "planner": {"horizon": 128, "iterations": 1000},
            }
        ),
        422,
        r"a step would take about .* s on the slowest path \(plan .* s, .*over the 1 s cap",
    ),
    (
        "POST",
        "/v1/agents",
        json.dumps(
            {
                **SMALL,
                "state_dim": 64,
                "model": {"kind": "elman", "hidden_sizes": [64], "replay_capacity": 200000},
            }
        ),
        422,
        r"model.replay_capacity=200000 needs \d+ bytes",
    ),
    (
        "POST",
        "/v1/agents/{id}/transitions",
        json.dumps(
            {
                "transitions": [
                    {"state": [0, 0], "action": [0], "next_state": [0, 0], "reinforcement": 0}
                ]
                * 5001
            }
        ),
        413,
        r"request body exceeds",
    ),
    (
        "POST",
        "/v1/agents/{id}/transitions",
        json.dumps(
            {
                "transitions": [
                    {"state": [0, 0], "action": [0, 1], "next_state": [0, 0], "reinforcement": 0}
                ]
            }
        ),
        422,
        r"transitions.0.action=\[0.0, 1.0\]: must have shape \(1,\)",
    ),
    (
        "PUT",
        "/v1/agents/{id}/objective",
        json.dumps({"terms": [{"coefficients": [1.0]}]}),
        422,
        r"coefficients=\(1.0,\): needs 2 entries",
    ),
    (
        "PUT",
        "/v1/agents/{id}/objective",
        json.dumps({"reinforcement_loss": "cubic"}),
        422,
        r"reinforcement_loss='cubic'",
    ),
    (
        "PUT",
        "/v1/agents/{id}/objective",
        json.dumps({"reinforcement_loss": "pseudo_huber", "reinforcement_delta": -1}),
        422,
        r"reinforcement_delta=-1",
    ),
    (
        "PUT",
        "/v1/agents/{id}/model",
        json.dumps({"theta": [0.0], "normalizers": {}}),
        422,
        r"theta=\[0.0\]: must have shape",
    ),
    ("GET", "/v1/agents/{id}/nothing", None, 404, r"Not Found"),
    (
        "POST",
        "/v1/agents",
        json.dumps({**SMALL, "planner": {"step_rule": "newton"}}),
        422,
        r"planner.step_rule='newton'",
    ),
    (
        "POST",
        "/v1/agents",
        json.dumps({**SMALL, "planner": {"solver": "cem", "samples": 10, "elites": 11}}),
        422,
        r"elites=11: must not exceed samples=10",
    ),
    (
        "POST",
        "/v1/agents",
        json.dumps({**SMALL, "planner": {"samples": 10**5}}),
        422,
        r"planner.samples=100000: Input should be less than or equal to 4096",
    ),
    (
        "POST",
        "/v1/agents",
        json.dumps(
            {
                **SMALL,
                "model": {"hidden_sizes": [256] * 4},
                "planner": {"solver": "mppi", "horizon": 128, "samples": 4096},
            }
        ),
        422,
        r"a step would take about .* s .*\(plan .* s.*over the 1 s cap: plan fewer .* samples",
    ),
    (
        "POST",
        "/v1/agents",
        json.dumps({**SMALL, "planner": {"horizon": 128, "iterations": 1000}}),
        422,
        r"a step would take about .* s on the slowest path \(plan .* s.*over the 1 s cap",
    ),
    (
        "POST",
        "/v1/agents",
        json.dumps(
            {
                **SMALL,
                "model": {
                    "kind": "elman",
                    "hidden_sizes": [256, 256],
                    "window": 32,
                    "batch_size": 512,
                    "updates_per_transition": 20,
                },
            }
        ),
        422,
        r"a step would take about .* s .*model training .* s.*over the 1 s cap",
    ),
    (
        "POST",
        "/v1/agents",
        json.dumps({**SMALL, "planner": {"momentum": 1.0}}),
        422,
        r"planner.momentum=1.0: Input should be less than 1",
    ),
]
IDS = [
    "nan",
    "infinity",
    "neg-infinity-reinforcement",
    "long-state",
    "long-reinforcement",
    "malformed",
    "missing-field",
    "string-state",
    "unknown-agent",
    "short-initial-plan",
    "low-above-high",
    "horizon-cap",
    "iterations-cap",
    "hidden-cap",
    "unknown-kind",
    "zero-dim",
    "plan-work-cap",
    "replay-memory-cap",
    "body-cap",
    "wrong-action-length",
    "term-length",
    "unknown-loss",
    "negative-delta",
    "weights-length",
    "unknown-route",
    "step-rule",
    "elites-above-samples",
    "samples-cap",
    "sampling-work-cap",
    "long-plan-cheap-network",
    "training-heavy-elman",
    "momentum-1",
]


@pytest.mark.parametrize(("method", "path", "body", "status", "match"), BAD_REQUESTS, ids=IDS)
def test_bad_request_gets_a_problem_and_loses_nothing(
    client, agent_id, method, path, body, status, match
):
    client.post(f"/v1/agents/{agent_id}/step", json={"state": [0.1, 0.2]})
    client.post(f"/v1/agents/{agent_id}/step", json={"state": [0.2, 0.1], "reinforcement": 1.0})
    before = client.get(f"/v1/agents/{agent_id}/model").json()
    stats = client.get(f"/v1/agents/{agent_id}").json()["statistics"]

    response = client.request(
        method, path.format(id=agent_id), content=body, headers={"content-type": "application/json"}
    )
    assert response.status_code == status, response.text
    assert response.headers["content-type"] == "application/problem+json"
    problem = response.json()
    assert problem["status"] == status and problem["title"]
    assert re.search(match, problem["detail"]), problem["detail"]

    assert client.get(f"/v1/agents/{agent_id}/model").json() == before
    assert (
        client.get(f"/v1/agents/{agent_id}").json()["statistics"]["transitions"]
        == stats["transitions"]
    )
    ok = client.post(
        f"/v1/agents/{agent_id}/step", json={"state": [0.2, 0.1], "reinforcement": 1.0}
    )
    assert ok.status_code == 200  # and the agent keeps working


def test_an_oscillating_descent_answers_200_with_a_bounded_plan(client):
    body = {**SMALL, "planner": {"step_size": 1e3, "iterations": 30}}
    agent = client.post("/v1/agents", json=body).json()["agent_id"]
    reply = client.post(f"/v1/agents/{agent}/plan", json={"state": [0.5, 0.5]})
    assert reply.status_code == 200
    assert all(-1.0 <= a[0] <= 1.0 for a in reply.json()["plan"])
    assert len(reply.json()["energy"]) == 31


def test_an_ipopt_failure_status_is_reported_with_its_best_plan(client):
    body = {**SMALL, "planner": {"solver": "ipopt", "iterations": 1}}
    agent = client.post("/v1/agents", json=body).json()["agent_id"]
    reply = client.post(f"/v1/agents/{agent}/plan", json={"state": [0.5, 0.5]})
    assert reply.status_code == 200
    assert reply.json()["status"] == "Maximum_Iterations_Exceeded"
    assert len(reply.json()["plan"]) == 4


def test_the_step_time_counts_the_weights_the_core_builds():
    """The cap multiplies the weights of the graph the agent would get (head, context and
    observed change included), not an estimate of its own."""
    from pydantic import ValidationError

    from worldplan.models.model_graph import ModelGraph
    from worldplan.service.schemas import AgentCreate
    from worldplan.service.step_time import MAX_STEP_SECONDS, PLAN_SECONDS

    model = {"kind": "elman", "hidden_sizes": [64, 64], "observe_change": True}
    model["updates_per_transition"] = 1
    model["reinforcement_from_state"] = True
    body = {"state_dim": 6, "action_dim": 4, "model": model, "value": {"enabled": False}}
    weights = ModelGraph(AgentCreate(**body).to_core(jit=False).model.architecture).n_weights
    per_iteration = PLAN_SECONDS * 100 * weights  # the plan's cost of one more iteration
    iterations = int(MAX_STEP_SECONDS / per_iteration)  # just over the cap at horizon 100
    with pytest.raises(ValidationError, match=r"plan 1 s, model training"):
        AgentCreate(**body, planner={"horizon": 100, "iterations": iterations})
    fits = AgentCreate(**body, planner={"horizon": 100, "iterations": iterations - 3})
    core = fits.to_core(jit=False)
    assert fits.step_time(core.model.architecture, core.planner).total <= MAX_STEP_SECONDS
