"""HTTP edges against a real uvicorn on loopback: a chunked body over the cap gets 413, no
redirect goes to a client-supplied Host, and SIGTERM stops the server cleanly."""

from __future__ import annotations

import time

import httpx

from sims.server import LocalServer
from tests.service.conftest import SMALL


def test_a_chunked_body_over_the_cap_gets_413_and_the_agent_carries_on(live_url):
    agent = httpx.post(live_url + "/v1/agents", json=SMALL).json()["agent_id"]

    def chunks():  # no Content-Length: the body streams in, 2 MB in all
        yield b'{"state": ['
        for _ in range(40_000):
            yield b"0.0, " * 10
        yield b"0.0]}"

    reply = httpx.post(
        f"{live_url}/v1/agents/{agent}/step",
        content=chunks(),
        headers={"content-type": "application/json"},
    )
    assert reply.status_code == 413, reply.text
    assert reply.headers["content-type"] == "application/problem+json"
    assert "exceeds 1048576 bytes" in reply.json()["detail"]
    ok = httpx.post(f"{live_url}/v1/agents/{agent}/step", json={"state": [0.0, 0.1]})
    assert ok.status_code == 200


def test_a_trailing_slash_is_not_redirected_to_the_host_the_client_names(live_url):
    reply = httpx.get(live_url + "/v1/agents/", headers={"Host": "evil.example"})
    assert reply.status_code == 404 and "location" not in reply.headers
    assert reply.headers["content-type"] == "application/problem+json"


def test_sigterm_shuts_the_server_down_with_status_0():
    server = LocalServer(env={"WORLDPLAN_JIT": "0"})
    url = server.start()
    assert httpx.post(url + "/v1/agents", json=SMALL).status_code == 201
    assert server.stop() == 0  # stop() sends SIGTERM


def test_headers_over_the_cap_get_431_and_the_server_carries_on(live_url):
    from service.limits import MAX_HEADER_BYTES

    big = {f"x-filler-{k}": "y" * 1000 for k in range(MAX_HEADER_BYTES // 1000 + 1)}
    reply = httpx.get(live_url + "/healthz", headers=big)
    assert reply.status_code == 431
    assert reply.headers["content-type"] == "application/problem+json"
    assert httpx.get(live_url + "/healthz").status_code == 200


def test_a_client_that_gives_up_on_a_creation_leaves_no_agent(live_url):
    slow = {  # about two seconds to build
        "state_dim": 8,
        "action_dim": 2,
        "model": {"hidden_sizes": [256, 256]},
        "planner": {"horizon": 12},
    }
    before = len(httpx.get(live_url + "/v1/agents").json()["agents"])
    try:
        httpx.post(live_url + "/v1/agents", json=slow, timeout=0.2)
    except httpx.TimeoutException:
        pass
    else:
        raise AssertionError("the creation answered within 0.2 s: nothing to give up on")
    for _ in range(30):  # the build finishes in the background; a kept agent would show
        time.sleep(0.2)
        assert len(httpx.get(live_url + "/v1/agents").json()["agents"]) == before
