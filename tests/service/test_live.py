"""Against a real uvicorn on loopback, through the typed client: streams and concurrency."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from sims.client import PlannerClient, PlannerError
from tests.service.conftest import SMALL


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


def test_unknown_agent_stream_is_refused(planner_client):
    with pytest.raises(Exception), planner_client.stream("nope") as stream:  # noqa: B017
        stream.step([0.0, 0.0])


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
