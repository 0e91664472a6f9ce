"""The REST contract as a simulator uses it."""

from __future__ import annotations

import numpy as np
import pytest

from tests.service.conftest import SMALL


def _episode(client, agent_id: str, steps: int, seed: int = 0) -> list[dict]:
    """Drive a damped point mass toward the origin; reinforcement exp(-x^2)."""
    rng = np.random.default_rng(seed)
    state, reinforcement, replies = rng.uniform(-1, 1, 2), None, []
    for _ in range(steps):
        reply = client.post(
            f"/v1/agents/{agent_id}/step",
            json={"state": state.tolist(), "reinforcement": reinforcement},
        )
        assert reply.status_code == 200, reply.text
        replies.append(reply.json())
        action = reply.json()["action"][0]
        state = np.array([state[0] + 0.1 * state[1], 0.9 * state[1] + 0.1 * action])
        reinforcement = float(np.exp(-(state[0] ** 2)))
    return replies


def test_create_answers_201_with_every_default_filled(client):
    response = client.post("/v1/agents", json=SMALL)
    assert response.status_code == 201
    body = response.json()
    assert body["agent_id"]
    config = body["config"]
    assert config["reinforcement_dim"] == 1
    assert config["model"]["kind"] == "mlp" and config["model"]["window"] == 1
    assert config["planner"]["horizon"] == 4 and config["planner"]["gradient"] == "reverse"
    assert config["objective"]["reinforcement_target"] == 1.0
    assert config["experience"]["enabled"] is False
    elman = client.post("/v1/agents", json={**SMALL, "model": {"kind": "elman"}}).json()
    assert elman["config"]["model"]["window"] == 8


def test_step_learns_and_plans(client, agent_id):
    replies = _episode(client, agent_id, 60)
    first, last = replies[0], replies[-1]
    assert first["model_error"] is None  # nothing observed yet
    assert len(last["plan"]) == 4 and len(last["predicted_reinforcement"]) == 4
    assert len(last["energy"]) == 11 and last["iterations"] == 10 and last["horizon"] == 4
    assert -1.0 <= last["action"][0] <= 1.0
    assert last["model_error"] is not None and last["solve_ms"] > 0
    stats = client.get(f"/v1/agents/{agent_id}").json()["statistics"]
    assert stats["steps"] == 60 and stats["transitions"] == 59 and stats["plans"] == 60


def test_experience_start_reaches_the_planner_once_the_experience_network_is_ready(client):
    plans = {}
    for start in (False, True):
        body = {
            **SMALL,
            "planner": {"experience_start": start},
            "experience": {"enabled": True, "min_samples": 8},
        }
        created = client.post("/v1/agents", json=body).json()
        assert created["config"]["planner"]["experience_start"] is start
        plans[start] = [reply["plan"] for reply in _episode(client, created["agent_id"], 30)]
    assert plans[True][:8] == plans[False][:8]  # the same until the network proposes
    assert plans[True] != plans[False]


def test_terminal_step_records_and_ends_the_episode(client, agent_id):
    _episode(client, agent_id, 3)
    reply = client.post(
        f"/v1/agents/{agent_id}/step",
        json={"state": [0.0, 0.0], "reinforcement": 0.0, "terminal": True},
    )
    assert reply.status_code == 200 and reply.json()["action"] is None
    stats = client.get(f"/v1/agents/{agent_id}").json()["statistics"]
    assert stats["episodes"] == 1 and stats["transitions"] == 3


def test_plan_records_and_learns_nothing(client, agent_id):
    _episode(client, agent_id, 5)
    before = client.get(f"/v1/agents/{agent_id}/model").json()
    transitions = client.get(f"/v1/agents/{agent_id}").json()["statistics"]["transitions"]
    reply = client.post(
        f"/v1/agents/{agent_id}/plan", json={"state": [0.5, 0.0], "initial_plan": [[0.1]] * 4}
    )
    assert reply.status_code == 200 and len(reply.json()["plan"]) == 4
    assert client.get(f"/v1/agents/{agent_id}/model").json() == before
    after = client.get(f"/v1/agents/{agent_id}").json()["statistics"]["transitions"]
    assert after == transitions


def test_a_recording_agent_answers_every_iterate_of_the_descent(client, agent_id):
    """Fig. 3b over HTTP: the initial plan first, one plan per energy, the answer the best."""
    plain = client.post(f"/v1/agents/{agent_id}/plan", json={"state": [0.5, 0.0]}).json()
    assert plain["plans"] is None
    recording = client.post(
        "/v1/agents", json={**SMALL, "planner": {"iterations": 6, "record_plans": True}}
    ).json()["agent_id"]
    _episode(client, recording, 5)
    start = [[0.1], [-0.2], [0.3], [0.0]]
    reply = client.post(
        f"/v1/agents/{recording}/plan", json={"state": [0.5, 0.0], "initial_plan": start}
    ).json()
    plans, energy = reply["plans"], reply["energy"]
    assert plans[0] == start and len(plans) == len(energy) == reply["iterations"] + 1
    assert reply["plan"] == plans[int(np.argmin(energy))]
    assert len({str(plan) for plan in plans}) == len(plans)  # each iterate moved the plan


def test_recorded_plans_are_bounded_per_reply(client):
    body = {**SMALL, "planner": {"horizon": 100, "iterations": 1000, "record_plans": True}}
    reply = client.post("/v1/agents", json=body)
    assert reply.status_code == 422 and "planner.record_plans=true" in reply.text
    assert "100100 numbers" in reply.text


def test_transitions_batch_is_learned(client, agent_id):
    rng = np.random.default_rng(0)
    batch = []
    for _ in range(200):
        s, a = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 1)
        s1 = [s[0] + 0.1 * s[1], 0.9 * s[1] + 0.1 * a[0]]
        batch.append(
            {
                "state": s.tolist(),
                "action": a.tolist(),
                "next_state": s1,
                "reinforcement": float(np.exp(-(s1[0] ** 2))),
            }
        )
    first = client.post(f"/v1/agents/{agent_id}/transitions", json={"transitions": batch})
    second = client.post(f"/v1/agents/{agent_id}/transitions", json={"transitions": batch})
    assert first.status_code == 200 and first.json()["accepted"] == 200
    assert second.json()["transitions"] == 400
    assert second.json()["model_error"] < first.json()["model_error"]


@pytest.mark.slow
def test_objective_swap_changes_the_plan_not_the_model(client):
    """The chain's energy alone (without J, which a swap re-fits from the replay and which
    20 transitions fit poorly): the plan heads for the new target at once."""
    created = client.post("/v1/agents", json={**SMALL, "value": {"enabled": False}})
    agent_id = created.json()["agent_id"]
    _episode(client, agent_id, 20)
    weights = client.get(f"/v1/agents/{agent_id}/model").json()
    state = {"state": [0.2, 0.0]}
    before = client.post(f"/v1/agents/{agent_id}/plan", json=state).json()["plan"]
    swapped = client.put(
        f"/v1/agents/{agent_id}/objective",
        json={
            "reinforcement_weight": 0.0,
            "terms": [{"coefficients": [1.0, 0.0], "target": -0.8, "weight": 5.0}],
        },
    )
    assert swapped.status_code == 200
    assert swapped.json()["config"]["objective"]["terms"][0]["target"] == -0.8
    after = client.post(f"/v1/agents/{agent_id}/plan", json=state).json()["plan"]
    assert after[0][0] < before[0][0]  # now heading for x = -0.8
    assert client.get(f"/v1/agents/{agent_id}/model").json() == weights


def test_model_export_import_round_trip(client, agent_id):
    _episode(client, agent_id, 20)
    weights = client.get(f"/v1/agents/{agent_id}/model").json()
    other = client.post("/v1/agents", json=SMALL).json()["agent_id"]
    state = {"state": [0.3, -0.1]}
    assert client.put(f"/v1/agents/{other}/model", json=weights).status_code == 200
    assert client.get(f"/v1/agents/{other}/model").json() == weights
    ours = client.post(f"/v1/agents/{agent_id}/plan", json=state).json()
    theirs = client.post(f"/v1/agents/{other}/plan", json=state).json()
    assert ours["plan"] == theirs["plan"]


def test_list_and_delete(client, agent_id):
    listed = client.get("/v1/agents").json()["agents"]
    assert [a["agent_id"] for a in listed] == [agent_id]
    assert client.delete(f"/v1/agents/{agent_id}").status_code == 204
    assert client.get(f"/v1/agents/{agent_id}").status_code == 404
    assert client.get("/v1/agents").json()["agents"] == []


def test_health_and_metrics(client, agent_id):
    assert client.get("/healthz").json() == {"status": "ok"}
    _episode(client, agent_id, 3)
    text = client.get("/metrics").text
    route = 'route="/v1/agents/{agent_id}/step"'
    assert f'worldplan_requests_total{{method="POST",{route},status="200"}} 3.0' in text
    assert "worldplan_plan_seconds_count 3.0" in text
    assert f'worldplan_model_error{{agent_id="{agent_id}"}}' in text


def test_step_and_plan_say_how_long_the_agent_worked(client, agent_id):
    """Server-Timing: the agent's own time, so that a client can tell it from the transport."""
    from worldplan.client.http import _timings

    for path, body in (("step", {"state": [0.1, 0.2]}), ("plan", {"state": [0.1, 0.2]})):
        response = client.post(f"/v1/agents/{agent_id}/{path}", json=body)
        work = _timings(response.headers["server-timing"])["work"]
        assert 0 < work < 60_000
    batched = client.post(f"/v1/agents/{agent_id}/steps", json={"states": [[0.1, 0.2]] * 2})
    assert _timings(batched.headers["server-timing"])["work"] > 0
