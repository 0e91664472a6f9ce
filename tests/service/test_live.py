"""Against a real uvicorn on loopback, through the typed client: streams and concurrency."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from tests.service.conftest import SMALL
from worldplan.client import PlannerClient, PlannerError
from worldplan.models.agent import Agent
from worldplan.service.schemas import AgentCreate, as_vector


def test_websocket_stream_steps_like_http(planner_client):
    agent = planner_client.create_agent(**SMALL)["agent_id"]
    twin = planner_client.create_agent(**SMALL)["agent_id"]
    states = np.random.default_rng(0).uniform(-1, 1, (6, 2))
    with planner_client.stream(agent) as stream:
        streamed = [stream.step(s, None if k == 0 else 1.0) for k, s in enumerate(states)]
        with pytest.raises(PlannerError, match=r"state.0=nan"):
            stream.step([float("nan"), 0.0], 1.0)
        assert stream.step(states[0], 1.0).action is not None  # the stream stays open
    http = [planner_client.step(twin, s, None if k == 0 else 1.0) for k, s in enumerate(states)]
    assert [r.action for r in streamed] == [r.action for r in http]
    assert planner_client.get_agent(agent)["statistics"]["transitions"] == 6


def test_unknown_agent_stream_is_refused_with_a_problem(planner_client):
    with pytest.raises(PlannerError, match="404: agent 'nope'") as refused:
        planner_client.stream("nope")
    problem = refused.value.problem
    assert problem["status"] == 404 and problem["title"] == "Not found"
    assert problem["instance"] == "/v1/agents/nope/stream"


def test_eight_agents_from_eight_threads(live_url):
    """Requests to one agent are serialised, to different agents run in parallel; every
    answer is the one the same sequence gives when run alone."""

    def drive(seed: int) -> list[list[float]]:
        with PlannerClient(live_url) as http:
            agent = http.create_agent(**{**SMALL, "seed": seed})["agent_id"]
            rng = np.random.default_rng(seed)
            actions, reinforcement = [], None
            for _ in range(25):
                reply = http.step(agent, rng.uniform(-1, 1, 2), reinforcement)
                assert reply.action is not None and len(reply.plan) == 4
                actions.append(reply.action)
                reinforcement = float(rng.uniform())
            stats = http.get_agent(agent)["statistics"]
            assert stats["steps"] == 25 and stats["transitions"] == 24
            return actions

    with ThreadPoolExecutor(8) as pool:
        parallel = list(pool.map(drive, range(8)))
    alone = [drive(seed) for seed in (0, 5)]
    assert parallel[0] == alone[0] and parallel[5] == alone[1]


def test_one_agent_from_many_threads_is_serialised(planner_client, live_url):
    agent = planner_client.create_agent(**SMALL)["agent_id"]

    def hit(k: int) -> int:
        with PlannerClient(live_url) as http:
            for _ in range(10):
                http.step(agent, [0.1 * k, 0.0], 0.5)
        return k

    with ThreadPoolExecutor(4) as pool:
        assert sorted(pool.map(hit, range(4))) == [0, 1, 2, 3]
    stats = planner_client.get_agent(agent)["statistics"]
    assert stats["steps"] == 40


def test_learning_after_the_reply_gives_the_same_run_whatever_the_timing(planner_client):
    """With learn_after_reply the service answers first and trains once the answer is out;
    over HTTP, over the WebSocket and in process (where the next step catches up) the
    actions are the same, and every transition is trained on."""
    body = {**SMALL, "learn_after_reply": True}
    states = np.random.default_rng(2).uniform(-1, 1, (12, 2))
    reinforcements = [None, *np.linspace(0.1, 0.9, 11)]

    local = Agent("local", AgentCreate(**body).to_core(jit=False))
    in_process = []
    for state, reinforcement in zip(states, reinforcements, strict=True):
        before = local.model.theta.copy()
        result = local.step(state.tolist(), as_vector(reinforcement), False)
        in_process.append(result.action.tolist())
        if reinforcement is not None:  # the newest transition is recorded, not yet trained
            assert local.untrained is not None and local.model.transitions == len(in_process) - 1
        if len(in_process) > 3:  # the previous one was trained before this plan
            assert not np.array_equal(local.model.theta, before)
    theta = local.model.theta.copy()
    local.learn()
    assert local.untrained is None and not np.array_equal(local.model.theta, theta)

    agent = planner_client.create_agent(**body)["agent_id"]
    http = [
        planner_client.step(agent, s, r).action for s, r in zip(states, reinforcements, strict=True)
    ]
    streamed = planner_client.create_agent(**body)["agent_id"]
    with planner_client.stream(streamed) as stream:
        ws = [stream.step(s, r).action for s, r in zip(states, reinforcements, strict=True)]
    np.testing.assert_allclose(http, in_process, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ws, in_process, rtol=0, atol=1e-12)
    weights = planner_client.get_model(agent)["theta"]  # exported after the last step's training
    np.testing.assert_allclose(weights, local.model.theta, rtol=0, atol=1e-12)
