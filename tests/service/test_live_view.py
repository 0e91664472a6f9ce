"""GET /ui, the live view, in a real headless Chromium driven over the DevTools protocol:
the page lists the agents, its plots grow as a client steps one over HTTP, and a deleted
agent disappears. And GET .../trace, which the page reads, notes what the steps brought."""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress

import httpx
import pytest
from websockets.sync.client import connect

from tests.browser import CHROMIUM, MISSING
from worldplan.client import LocalServer, PlannerClient
from worldplan.client.local_server import free_port


def test_the_trace_notes_each_step_and_each_episode_return(planner_client):
    agent = planner_client.create_agent(state_dim=2, action_dim=1)["agent_id"]
    planner_client.step(agent, [0.5, 0.0])
    for r in (0.2, 0.4):
        planner_client.step(agent, [0.4, 0.1], r)
    planner_client.step(agent, [0.3, 0.1], 0.6, terminal=True)
    planner_client.plan(agent, [0.3, 0.1])  # a plan learns nothing and is not noted
    trace = planner_client.trace(agent)
    assert trace["next_step"] == 4 and trace["next_episode"] == 1
    assert trace["steps"]["reinforcement"] == [None, 0.2, 0.4, 0.6]
    assert trace["steps"]["plan_ms"][-1] is None and all(trace["steps"]["plan_ms"][:3])
    assert trace["returns"] == {
        "episode": [0],
        "stream": [0],
        "return": [0.2 + 0.4 + 0.6],
        "steps": [3],
    }
    newer = planner_client.trace(agent, step=3, episode=1)
    assert newer["steps"]["step"] == [3] and newer["returns"]["episode"] == []
    refused = httpx.get(f"{planner_client.base_url}/v1/agents/{agent}/trace?step=-1")
    assert refused.status_code == 422 and "step" in refused.json()["detail"]
    planner_client.delete_agent(agent)


class Page:
    """One browser tab, driven by Runtime.evaluate over the DevTools WebSocket."""

    def __init__(self, url: str) -> None:
        self._socket = connect(url, max_size=2**24)
        self._ids = itertools.count(1)

    def evaluate(self, expression: str):
        call = next(self._ids)
        self._socket.send(
            json.dumps(
                {
                    "id": call,
                    "method": "Runtime.evaluate",
                    "params": {"expression": expression, "returnByValue": True},
                }
            )
        )
        while True:
            message = json.loads(self._socket.recv(timeout=30))
            if message.get("id") == call:
                return message["result"]["result"].get("value")

    def wait_for(self, expression: str, seconds: float = 20.0):
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            value = self.evaluate(expression)
            if value:
                return value
            time.sleep(0.2)
        raise AssertionError(f"never true in {seconds} s: {expression}")


@contextmanager
def browser(url: str) -> Iterator[Page]:
    port = free_port()
    # Chromium's helpers (renderer, crash handler) may still write into the profile for a
    # moment after they are signalled: its removal must not fail the test.
    with tempfile.TemporaryDirectory(ignore_cleanup_errors=True) as profile:
        process = subprocess.Popen(
            [
                CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
                "--disable-dev-shm-usage", f"--user-data-dir={profile}",
                "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
                f"--remote-debugging-port={port}", url,
            ],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
        )  # fmt: skip
        try:
            deadline = time.monotonic() + 30
            while True:
                try:
                    tabs = httpx.get(f"http://127.0.0.1:{port}/json/list").json()
                    page = next(t for t in tabs if t["type"] == "page" and "/ui" in t["url"])
                    break
                except (httpx.TransportError, StopIteration):
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.2)
            yield Page(page["webSocketDebuggerUrl"])
        finally:  # the browser and every helper it started: they share its session
            with suppress(ProcessLookupError):  # nothing of it left to signal
                os.killpg(process.pid, signal.SIGTERM)
            process.wait(timeout=30)


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason=MISSING)
def test_the_live_view_plots_an_agent_as_it_steps_and_drops_it_when_deleted(live_url):
    with PlannerClient(live_url) as planner:
        agent = planner.create_agent(state_dim=2, action_dim=1)["agent_id"]
        other = planner.create_agent(state_dim=3, action_dim=1)["agent_id"]
        with browser(f"{live_url}/ui#{agent}") as page:
            shown = "!!document.querySelector('[data-agent=\"{}\"]')"  # the server's others too
            page.wait_for(f"{shown.format(agent)} && {shown.format(other)}")
            points = "document.querySelector('canvas[data-series=\"{}\"]').dataset.points"
            assert page.wait_for(f"{points.format('step_ms')} === '0'")
            planner.step(agent, [0.5, 0.0])
            for k in range(12):
                planner.step(agent, [0.5 - 0.01 * k, 0.1], 0.5, terminal=k == 11)
            page.wait_for(f"{points.format('step_ms')} === '13'")
            assert page.evaluate(points.format("reinforcement")) == "12"
            assert page.evaluate(points.format("return")) == "1"
            assert page.evaluate(points.format("model_error")) == "12"
            assert (
                page.evaluate(points.format("plan_ms")) == "12"
            )  # the terminal step plans nothing
            assert page.evaluate("document.getElementById('title').textContent") == f"Agent {agent}"
            planner.step(agent, [0.1, 0.1])  # and more come as they are sent
            page.wait_for(f"{points.format('step_ms')} === '14'")
            planner.delete_agent(agent)
            page.wait_for(f"!{shown.format(agent)}")
            assert page.evaluate("document.getElementById('plots').hidden") is True
            assert page.evaluate(shown.format(other)) is True
        planner.delete_agent(other)


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason=MISSING)
def test_the_live_view_asks_a_guarded_server_for_a_token_and_shows_only_its_tenant(tmp_path):
    tokens = tmp_path / "tokens"
    tokens.write_text("alice alice-token-0123456789abcdef\nbob bob-token-0123456789abcdef\n")
    env = {"WORLDPLAN_TOKENS": str(tokens), "WORLDPLAN_JIT": "0"}
    with (
        LocalServer(env=env) as url,
        PlannerClient(url, token="alice-token-0123456789abcdef") as alice,
        PlannerClient(url, token="bob-token-0123456789abcdef") as bob,
    ):
        mine = alice.create_agent(state_dim=2, action_dim=1)["agent_id"]
        bob.create_agent(state_dim=2, action_dim=1)
        with browser(f"{url}/ui") as page:
            page.wait_for("!document.getElementById('login').hidden")
            assert page.evaluate("document.querySelectorAll('#agents li').length") == 0
            page.evaluate(
                "document.getElementById('token').value = 'alice-token-0123456789abcdef';"
                "document.getElementById('login').requestSubmit()"
            )
            page.wait_for("document.querySelectorAll('#agents li').length === 1")
            assert page.evaluate("document.querySelector('#agents li').dataset.agent") == mine
            assert page.evaluate("document.getElementById('login').hidden") is True
