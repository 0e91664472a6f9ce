"""A batched step carries K environments: each keeps its own previous step, shifted plan and
recurrent context, the replay keeps each one's episodes apart, and the model learns from all."""

from __future__ import annotations

import numpy as np
import pytest

from worldplan.models.agent import MAX_STREAMS, Agent
from worldplan.service.schemas import AgentCreate

from .conftest import SMALL


def _agent(learning: bool = True, **settings) -> Agent:
    body = AgentCreate(
        state_dim=2,
        action_dim=1,
        seed=4,
        learning=learning,
        model={"kind": "elman", "window": 3},
        experience={"enabled": True, "min_samples": 2},
        value={"min_transitions": 4},
        **settings,
    )
    return Agent("a", body.to_core(jit=False))


def _states(rng: np.random.Generator, k: int) -> list[list[float]]:
    return [rng.uniform(-1, 1, 2).tolist() for _ in range(k)]


def test_each_environment_plans_as_an_agent_of_its_own_would():
    """With learning off the model is fixed, so environment k of a batch must get exactly the
    actions that a separate agent stepping only environment k gets: its own warm start and
    its own recurrent context, whatever the other environments did in between."""
    batched = _agent(learning=False)
    alone = [_agent(learning=False) for _ in range(3)]
    rng = np.random.default_rng(0)
    for step in range(6):
        states = _states(rng, 3)
        reinforcements = [None if step == 0 else [0.2 * k] for k in range(3)]
        terminals = [step == 3 and k == 1 for k in range(3)]  # environment 1 ends once
        results = batched.step_batch(states, reinforcements, terminals, [False] * 3)
        for k, agent in enumerate(alone):
            result = agent.step(states[k], reinforcements[k], terminals[k])
            if result is None:
                assert results[k] is None
            else:
                np.testing.assert_array_equal(results[k].actions, result.actions)
    assert batched.stats.steps == 18 and batched.stats.episodes == 1


def test_one_environment_in_a_batch_is_a_plain_step():
    plain, batched = _agent(), _agent()
    rng = np.random.default_rng(1)
    for step in range(8):
        state, reinforcement = rng.uniform(-1, 1, 2).tolist(), None if step == 0 else [0.5]
        expected = plain.step(state, reinforcement, False)
        (result,) = batched.step_batch([state], [reinforcement], [False], [False])
        np.testing.assert_array_equal(result.actions, expected.actions)
    np.testing.assert_array_equal(batched.model.theta, plain.model.theta)
    np.testing.assert_array_equal(batched.value.phi, plain.value.phi)


@pytest.mark.slow
def test_the_replay_keeps_each_environment_s_episode_together():
    """Interleaved transitions: every window and n-step sequence follows one environment."""
    agent = _agent()
    for step in range(10):
        # environment k's states carry k in their first entry and the step in their second
        states = [[float(k), float(step)] for k in range(4)]
        reinforcements = [None if step == 0 else [0.5]] * 4
        terminals = [step == 5 and k == 2 for k in range(4)]
        agent.step_batch(states, reinforcements, terminals, [False] * 4)
    replay = agent.model.replay
    assert len(replay) == 4 * 9 - 1  # environment 2 restarted after its terminal step
    rows, valid = replay.sequences(np.arange(replay.total), 4)
    for s, s1, mask in zip(rows["states"], rows["next_states"], valid, strict=True):
        n = int(mask.sum())
        assert n >= 1 and np.all(mask[:n] == 1)
        assert np.all(s[:n, 0] == s[0, 0])  # one environment
        np.testing.assert_array_equal(s[1:n], s1[: n - 1])  # consecutive in it
    starts = replay.newest_starts(4, 3)
    windows = replay.windows(starts, 3)
    for s, mask in zip(windows.states, windows.mask, strict=True):
        n = int(mask.sum())
        assert n == 3 and np.all(s[:, 0] == s[0, 0])
        assert list(s[:, 1]) == [7.0, 8.0, 9.0] or list(s[:, 1]) == [6.0, 7.0, 8.0]


@pytest.mark.slow
def test_a_restored_agent_continues_every_environment_exactly():
    original = _agent()
    rng = np.random.default_rng(2)
    original.step_batch(_states(rng, 3), [None] * 3, [False] * 3, [False] * 3)
    for _ in range(4):
        original.step_batch(_states(rng, 3), [[0.5]] * 3, [False] * 3, [False] * 3)
    restored = _agent()
    restored.load_state_dict(original.state_dict())
    for _ in range(3):
        states = _states(rng, 3)
        a = original.step_batch(states, [[0.4]] * 3, [False] * 3, [False] * 3)
        b = restored.step_batch(states, [[0.4]] * 3, [False] * 3, [False] * 3)
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x.actions, y.actions)
    np.testing.assert_array_equal(restored.model.theta, original.model.theta)


def test_a_bad_entry_refuses_the_whole_batch_and_changes_nothing():
    agent = _agent()
    agent.step_batch([[0.0, 0.0], [0.1, 0.1]], [None, None], [False] * 2, [False] * 2)
    before = agent.state_dict()
    with pytest.raises(ValueError, match=r"states\.1"):
        agent.step_batch([[0.0, 0.0], [0.1]], [[0.5], [0.5]], [False] * 2, [False] * 2)
    with pytest.raises(ValueError, match="terminals"):
        agent.step_batch([[0.0, 0.0], [0.1, 0.1]], [[0.5], [0.5]], [False], [False] * 2)
    with pytest.raises(ValueError, match="states"):
        agent.step_batch([[0.0, 0.0]] * (MAX_STREAMS + 1), [None] * 65, [False] * 65, [False] * 65)
    after = agent.state_dict()
    assert set(after) == set(before)
    for name, value in before.items():
        np.testing.assert_array_equal(after[name], value, err_msg=name)


def test_batched_steps_over_http(client, agent_id):
    url = f"/v1/agents/{agent_id}/steps"
    first = client.post(url, json={"states": [[0.0, 0.1], [0.2, 0.3], [0.4, 0.5]]})
    assert first.status_code == 200, first.text
    steps = first.json()["steps"]
    assert len(steps) == 3 and all(len(s["action"]) == 1 for s in steps)
    body = {
        "states": [[0.1, 0.1], [0.2, 0.2], [0.3, 0.3]],
        "reinforcements": [0.5, [0.4], 0.3],
        "terminals": [False, True, False],
    }
    second = client.post(url, json=body).json()["steps"]
    assert second[1]["action"] is None and second[1]["status"] == "terminal"
    statistics = client.get(f"/v1/agents/{agent_id}").json()["statistics"]
    assert statistics["steps"] == 6 and statistics["transitions"] == 3
    metrics = client.get("/metrics").text
    assert "worldplan_plan_seconds_count 5.0" in metrics  # one plan per live environment


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"states": []}, "states"),
        ({"states": [[0.0, 0.0]] * (MAX_STREAMS + 1)}, "states"),
        ({"states": [[0.0, 0.0], [0.0]]}, "states.1"),
        ({"states": [[0.0, 0.0]], "reinforcements": [0.5, 0.5]}, "reinforcements"),
        ({"states": [[0.0, 0.0]], "terminals": [True, False]}, "terminals"),
        ({"states": [[0.0, float("1e300")]]}, "states"),
    ],
)
def test_a_bad_batch_is_a_problem_naming_the_field(client, agent_id, body, field):
    response = client.post(f"/v1/agents/{agent_id}/steps", json=body)
    assert response.status_code == 422, response.text
    assert response.headers["content-type"].startswith("application/problem+json")
    assert field in response.json()["detail"]
    assert client.get(f"/v1/agents/{agent_id}").json()["statistics"]["steps"] == 0


def test_batched_steps_over_the_websocket(client, agent_id):
    with client.websocket_connect(f"/v1/agents/{agent_id}/stream") as stream:
        stream.send_json({"states": [[0.0, 0.1], [0.2, 0.3]]})
        assert len(stream.receive_json()["steps"]) == 2
        stream.send_json({"states": [[0.0, 0.1], [0.2]], "reinforcements": [0.5, 0.5]})
        problem = stream.receive_json()
        assert problem["status"] == 422 and "states.1" in problem["detail"]
        stream.send_json({"state": [0.0, 0.1], "reinforcement": 0.5})  # stream 0 goes on
        assert len(stream.receive_json()["action"]) == 1
    assert client.get(f"/v1/agents/{agent_id}").json()["statistics"]["steps"] == 3


def test_a_batch_over_the_work_cap_is_refused_with_the_size_that_fits(client):
    body = {**SMALL, "planner": {"solver": "cem", "samples": 4096, "sampling_iterations": 5}}
    created = client.post("/v1/agents", json=body)
    assert created.status_code == 201, created.text
    agent = created.json()["agent_id"]
    response = client.post(f"/v1/agents/{agent}/steps", json={"states": [[0.0, 0.0]] * MAX_STREAMS})
    assert response.status_code == 422
    assert "send at most" in response.json()["detail"]


def test_a_snapshot_with_a_parked_stream_that_cannot_be_is_refused():
    from worldplan.service.snapshots import load_checked

    original = _agent()
    rng = np.random.default_rng(5)
    for _ in range(3):
        original.step_batch(_states(rng, 2), [[0.5]] * 2, [False] * 2, [False] * 2)
    state = original.state_dict()
    state["streams.1.cursor"] = np.array([7, 10**6], dtype=np.int64)  # past every transition
    with pytest.raises(ValueError, match="cursor"):
        load_checked(_agent(), state)


def test_a_snapshot_of_an_agent_with_experience_samples_and_streams_is_admitted():
    """Its experience network's samples and its parked streams are rows of their own sizes."""
    from worldplan.service.snapshots import load_checked

    original = _agent()
    rng = np.random.default_rng(6)
    for _ in range(4):
        original.step_batch(_states(rng, 3), [[0.5]] * 3, [False] * 3, [False] * 3)
    assert len(original.state_dict()["experience.inputs"]) > 0
    restored = _agent()
    load_checked(restored, original.state_dict())
    states = _states(rng, 3)
    a = original.step_batch(states, [[0.3]] * 3, [False] * 3, [False] * 3)
    b = restored.step_batch(states, [[0.3]] * 3, [False] * 3, [False] * 3)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.actions, y.actions)
