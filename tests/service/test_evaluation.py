"""The frozen agent's step (`evaluate`): the receding horizon kept on a stream of its own,
no exploration noise, nothing recorded or learned, so that a learning run with evaluation
episodes between its own is, bit for bit, the run without them; journaled like any step,
and the same over HTTP and the WebSocket."""

from __future__ import annotations

import numpy as np
import pytest

from tests.service.stores import build, drive, registry, same
from worldplan.models.agent import EVALUATION, Agent
from worldplan.service.schemas import AgentCreate

REQUEST = AgentCreate.model_validate(
    {
        "state_dim": 2,
        "action_dim": 1,
        "seed": 5,
        "model": {"kind": "elman", "window": 2},
        "planner": {"exploration_noise": 0.3},
        "experience": {"enabled": True, "min_samples": 4},
        "value": {"min_transitions": 8},
    }
).model_dump()


def _agent() -> Agent:
    return Agent("a", build(REQUEST))


def _episode(agent: Agent, seed: int, steps: int, evaluate: bool = False) -> list[list[float]]:
    """One episode of the damped point mass, ended by its time limit; the actions answered."""
    return drive(agent, steps, seed, episode=steps, evaluate=evaluate)


def test_evaluation_episodes_between_learning_ones_change_nothing_it_learns():
    plain, evaluated = _agent(), _agent()
    for episode in range(3):
        expected = _episode(plain, episode, 25)
        assert _episode(evaluated, episode, 25) == expected
        _episode(evaluated, 100 + episode, 15, evaluate=True)
        if episode == 1:  # an evaluation episode cut short, then the next learning one
            _episode(evaluated, 200, 5, evaluate=True)
    state, other = plain.state_dict(), evaluated.state_dict()
    frozen = {name for name in other if name.startswith(f"streams.{EVALUATION}.")}
    assert frozen and set(other) - frozen == set(state)
    for name in state:
        if name != "stats":
            assert np.array_equal(state[name], other[name]), name
    assert evaluated.stats.steps == plain.stats.steps == 75
    assert evaluated.stats.transitions == plain.stats.transitions
    assert evaluated.stats.episodes == plain.stats.episodes == 3
    assert evaluated.stats.evaluation_steps == 50 and plain.stats.evaluation_steps == 0


def test_an_evaluation_step_keeps_the_shifted_plan_and_adds_no_noise():
    agent = _agent()
    _episode(agent, 0, 30)
    rng = np.random.default_rng(9)
    first, second = rng.normal(size=(2, 2)).tolist()
    replay, theta = len(agent.model.replay), agent.model.theta.copy()
    one = agent.step(first, None, False, evaluate=True)
    assert agent.controller.next_plan is None  # the learning stream's episode had ended
    context = agent.stream(EVALUATION).context  # as `first` left it: the next step advances it
    planned = agent.controller.shifted(one)
    two = agent.step(second, [0.5], False, evaluate=True)
    agent.model.context = context.copy()
    agent.model.advance_context(first, one.action)
    expected = agent.planner.plan(second, agent.model.context, planned)
    agent.model.reset_context()
    np.testing.assert_array_equal(two.actions, expected.actions)  # no noise on the first
    assert len(agent.model.replay) == replay
    np.testing.assert_array_equal(agent.model.theta, theta)


def test_the_frozen_stream_survives_a_snapshot():
    agent = _agent()
    _episode(agent, 0, 20)
    _episode(agent, 1, 6, evaluate=True)
    agent.step([0.1, 0.2], None, False, evaluate=True)  # an evaluation episode open
    loaded = _agent()
    loaded.load_state_dict(agent.state_dict())
    same(agent, loaded)
    step = ([0.3, -0.1], [0.4], False, False, None, True)
    np.testing.assert_array_equal(agent.step(*step).actions, loaded.step(*step).actions)


@pytest.mark.slow
def test_evaluation_steps_are_journaled_and_replayed(tmp_path):
    first = registry(tmp_path)
    agent = first.create(build(REQUEST), REQUEST)
    _episode(agent, 0, 20)
    _episode(agent, 1, 8, evaluate=True)
    with agent.lock:
        agent.step([0.1, 0.2], None, False, evaluate=True)
    agent.journal = None  # the process "dies"; a second registry opens the same file
    again = registry(tmp_path).get(agent.id)
    same(agent, again)
    assert again.stats.evaluation_steps == agent.stats.evaluation_steps == 9


def test_the_frozen_step_over_http_records_nothing(client, agent_id):
    url = f"/v1/agents/{agent_id}"
    client.post(f"{url}/step", json={"state": [0.0, 0.1]})
    client.post(f"{url}/step", json={"state": [0.1, 0.0], "reinforcement": 0.5})
    for body in ({"state": [0.2, 0.1]}, {"state": [0.1, 0.1], "reinforcement": 0.2}):
        reply = client.post(f"{url}/step", json={**body, "evaluate": True})
        assert reply.status_code == 200, reply.text
        assert len(reply.json()["action"]) == 1
    ended = client.post(
        f"{url}/step",
        json={"state": [0.0, 0.0], "reinforcement": 0.1, "terminal": True, "evaluate": True},
    )
    assert ended.status_code == 200 and ended.json()["action"] is None
    stats = client.get(url).json()["statistics"]
    assert (stats["steps"], stats["transitions"], stats["evaluation_steps"]) == (2, 1, 3)
    bad = client.post(f"{url}/step", json={"state": [0.1, 0.1], "evaluate": "maybe"})
    assert bad.status_code == 422 and "evaluate" in bad.text


def test_the_frozen_step_over_the_websocket(client, agent_id):
    with client.websocket_connect(f"/v1/agents/{agent_id}/stream") as socket:
        socket.send_json({"state": [0.0, 0.1], "evaluate": True})
        assert len(socket.receive_json()["action"]) == 1
    stats = client.get(f"/v1/agents/{agent_id}").json()["statistics"]
    assert (stats["steps"], stats["evaluation_steps"]) == (0, 1)
