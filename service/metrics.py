"""Prometheus metrics: request counts and latencies, plan latency, and per agent the model
error, the cost-to-go's TD error and state, and the novelty drive's mean error.

A server of several worker processes (`--workers N`, with `--ray`) counts them all: each
worker writes its samples to PROMETHEUS_MULTIPROC_DIR (`service/serve.py` makes one for the
server), and whichever worker answers /metrics sums the counters and histograms of every
worker and shows each agent's most recent values. There a deleted agent's series read NaN,
since the shared files keep every series until the server restarts."""

from __future__ import annotations

import math
import os
import time
from typing import get_args

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.multiprocess import MultiProcessCollector
from starlette.types import ASGIApp, Receive, Scope, Send

from worldplan.service.schemas import ValueState

STATES = get_args(ValueState)
LATENCY_BUCKETS = (1e-4, 2.5e-4, 5e-4, 1e-3, 2.5e-3, 5e-3, 1e-2, 2.5e-2, 0.1, 0.5, 2.0)


class Metrics:
    """The service's collectors, in a registry of their own (one per app)."""

    def __init__(self) -> None:
        self.shared = os.environ.get("PROMETHEUS_MULTIPROC_DIR")
        """The folder every worker's samples go to, or None for one process."""
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "worldplan_requests",
            "HTTP requests",
            ["method", "route", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "worldplan_request_seconds",
            "HTTP request latency",
            ["route"],
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        self.plan = Histogram(
            "worldplan_plan_seconds",
            "Plan optimisation time",
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        self._per_agent: list[Gauge] = []  # the series `forget` drops
        self._children: dict[str, list] = {}  # each agent's labelled series, by agent
        self._requests: dict[tuple[str, str, int], Counter] = {}
        self._latencies: dict[str, Histogram] = {}
        self.model_error = self._agent_series(
            "worldplan_model_error", "Current model error per agent"
        )
        self.value_td_error = self._agent_series(
            "worldplan_value_td_error",
            "Recent RMS TD error of the learned cost-to-go per agent",
        )
        self.value_state = Gauge(  # an enum as gauges (1 for the state it is in), which
            # several processes can share
            "worldplan_value_state",
            "State of the learned cost-to-go per agent at its last step or objective swap "
            "(off: no value term): 1 for its state, 0 for the others",
            ["agent_id", "worldplan_value_state"],
            registry=self.registry,
            multiprocess_mode="mostrecent",
        )
        self.novelty_error = self._agent_series(
            "worldplan_novelty_mean_error",
            "The novelty drive's running mean prediction error e_bar per agent",
        )

    def _agent_series(self, name: str, documentation: str) -> Gauge:
        """A gauge labelled by agent_id, registered, and listed for `forget`."""
        series = Gauge(
            name,
            documentation,
            ["agent_id"],
            registry=self.registry,
            multiprocess_mode="mostrecent",
        )
        self._per_agent.append(series)
        return series

    def record(self, agent_id: str, notes) -> None:
        """Note steps or a plan (`operations.Note`s), over HTTP or the WebSocket: each one's
        plan time (if it planned), and the agent's model error, TD error, cost-to-go state
        and the drive's e_bar."""
        children = self._children.get(agent_id)
        if children is None:  # looked up once per agent, not per step
            children = [series.labels(agent_id) for series in self._per_agent]
            children.append({s: self.value_state.labels(agent_id, s) for s in STATES})
            self._children[agent_id] = children
        model_error, td_error, novelty_error, value_state = children
        for note in notes:
            if note.solve_time is not None:
                self.plan.observe(note.solve_time)
            if note.model_error is not None:
                model_error.set(note.model_error)
            if note.td_error is not None:
                td_error.set(note.td_error)
            if note.value_state is not None:
                for state, child in value_state.items():
                    child.set(1.0 if state == note.value_state else 0.0)
            if note.novelty_error is not None:
                novelty_error.set(note.novelty_error)

    def request(self, method: str, route: str, status: int, seconds: float) -> None:
        """Count and time one HTTP request by its route template."""
        key = (method, route, status)
        counter = self._requests.get(key)
        if counter is None:
            counter = self._requests[key] = self.requests.labels(method, route, str(status))
        counter.inc()
        histogram = self._latencies.get(route)
        if histogram is None:
            histogram = self._latencies[route] = self.latency.labels(route)
        histogram.observe(seconds)

    def forget(self, agent_id: str) -> None:
        """Drop a deleted agent's series (shared by several workers: NaN, as they cannot
        be dropped)."""
        children = self._children.pop(agent_id, None)
        if self.shared is not None and children is not None:
            for child in children[:-1]:
                child.set(math.nan)
            for child in children[-1].values():
                child.set(math.nan)
        for series in self._per_agent:
            try:
                series.remove(agent_id)
            except KeyError:
                pass
        for state in STATES:
            try:
                self.value_state.remove(agent_id, state)
            except KeyError:
                pass

    def render(self) -> bytes:
        """The Prometheus text exposition: this process's, or every worker's."""
        if self.shared is None:
            return generate_latest(self.registry)
        registry = CollectorRegistry()
        MultiProcessCollector(registry, path=self.shared)
        return generate_latest(registry)


class MetricsMiddleware:
    """Counts and times every HTTP request by its route template."""

    def __init__(self, app: ASGIApp, metrics: Metrics) -> None:
        self.app, self.metrics = app, metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start, status = time.perf_counter(), [500]

        async def send_and_note(message) -> None:
            if message["type"] == "http.response.start":
                status[0] = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_and_note)
        finally:
            route = getattr(scope.get("route"), "path", "unmatched")
            self.metrics.request(scope["method"], route, status[0], time.perf_counter() - start)
