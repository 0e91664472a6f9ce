"""HTTP edges against a real uvicorn on loopback: a chunked body over the cap gets 413, no
redirect goes to a client-supplied Host, and SIGTERM stops the server cleanly."""

from __future__ import annotations

import json
import time

import httpx
import pytest

from tests.service.conftest import SMALL
from worldplan.client import LocalServer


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
    from worldplan.service.limits import MAX_HEADER_BYTES

    big = {f"x-filler-{k}": "y" * 1000 for k in range(MAX_HEADER_BYTES // 1000 + 1)}
    reply = httpx.get(live_url + "/healthz", headers=big)
    assert reply.status_code == 431
    assert reply.headers["content-type"] == "application/problem+json"
    assert httpx.get(live_url + "/healthz").status_code == 200


@pytest.mark.slow
def test_a_client_that_gives_up_on_a_creation_leaves_no_agent(live_url):
    slow = {  # about two seconds to build
        "state_dim": 8,
        "action_dim": 2,
        "model": {"hidden_sizes": [256, 256], "updates_per_transition": 1},
        "planner": {"horizon": 12},
    }
    before = len(httpx.get(live_url + "/v1/agents").json()["agents"])
    try:
        httpx.post(live_url + "/v1/agents", json=slow, timeout=0.2)
    except httpx.TimeoutException:
        pass
    else:
        raise AssertionError("the creation answered within 0.2 s: nothing to give up on")
    counts = []
    for _ in range(30):  # the build finishes in the background (under a second, unloaded)
        time.sleep(0.2)  # and is dropped as soon as it is built: it is never kept
        counts.append(len(httpx.get(live_url + "/v1/agents").json()["agents"]))
    assert counts[-10:] == [before] * 10, counts


def _raw(url: str, data: bytes, wait: float = 5.0) -> bytes:
    """Send raw bytes to the server and read until it closes (or `wait` passes)."""
    import socket

    host, port = url.removeprefix("http://").split(":")
    with socket.create_connection((host, int(port)), timeout=wait) as sock:
        sock.sendall(data)
        received = b""
        try:
            while chunk := sock.recv(65536):
                received += chunk
        except TimeoutError:
            return received + b"<still open>"
    return received


def test_unreadable_http_gets_a_problem_json_400(live_url):
    answer = _raw(live_url, b"NOT HTTP AT ALL\r\n\r\n")
    head, _, body = answer.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 400") and b"application/problem+json" in head
    assert json.loads(body)["status"] == 400


def test_headers_that_never_end_are_cut_off_at_the_cap(live_url):
    """Without the cap the server would read all of them and wait for their end (recv
    would time out); with it, it answers 431 or closes long before."""
    import socket

    host, port = live_url.removeprefix("http://").split(":")
    answer = b""
    with socket.create_connection((host, int(port)), timeout=5) as sock:
        try:
            sock.sendall(b"GET /healthz HTTP/1.1\r\nhost: x\r\n")
            for k in range(1000):  # 1 MB of headers that never end
                sock.sendall(b"x-filler-%d: %s\r\n" % (k, b"y" * 1000))
            answer = sock.recv(65536)  # TimeoutError here: still waiting for more headers
        except (BrokenPipeError, ConnectionResetError):
            pass
    assert answer == b"" or answer.startswith(b"HTTP/1.1 431")


def test_a_client_that_sends_its_headers_too_slowly_is_closed():
    env = {"WORLDPLAN_JIT": "0", "WORLDPLAN_HEADER_SECONDS": "1"}
    with LocalServer(env=env) as url:
        started = time.monotonic()
        answer = _raw(url, b"GET /healthz HTTP/1.1\r\nhost: x\r\n", wait=8.0)
        assert answer == b"" and time.monotonic() - started < 8.0  # closed, not timed out
        assert httpx.get(url + "/healthz").status_code == 200
