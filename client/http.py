"""A small typed client of the worldplan service (httpx keep-alive, or one WebSocket).

The only way simulators reach the planner. It imports nothing of the service or the core:
what a user's simulator would write, written once.
"""

from __future__ import annotations

import json
import os
import ssl
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import httpx
from websockets.exceptions import InvalidStatus
from websockets.sync.client import ClientConnection, connect

SNAPSHOT_TYPE = "application/vnd.worldplan.snapshot"
"""The media type of a whole-agent snapshot file."""

Vector = Sequence[float]


class PlannerError(RuntimeError):
    """The service answered with a problem: `status` and the problem body."""

    def __init__(self, status: int, problem: dict[str, Any]) -> None:
        self.status, self.problem = status, problem
        super().__init__(f"{status}: {problem.get('detail', problem)}")


@dataclass(frozen=True, slots=True)
class StepReply:
    """The service's answer to a step or plan request."""

    action: list[float] | None
    plan: list[list[float]]
    predicted_states: list[list[float]]
    predicted_reinforcement: list[list[float]]
    energy: list[float | None]
    iterations: int
    horizon: int
    status: str
    model_error: float | None
    solve_ms: float
    value_in_energy: bool
    plans: list[list[list[float]]] | None = None
    """With the agent's `planner.record_plans`: the descent's iterates, the initial plan first."""
    value: float | None = None
    """J at the state sent, in energy units (None without J in the energy)."""
    stage_energy: float | None = None
    """The energy of the stage the step received: the realized cost `value` predicts the
    discounted sum of (None without a reinforcement)."""

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> StepReply:
        """Build from a decoded response body."""
        return cls(**{name: data[name] for name in cls.__slots__ if name in data})


@dataclass(frozen=True, slots=True)
class Transition:
    """One recorded transition, as `POST .../transitions` takes it."""

    state: Vector
    action: Vector
    next_state: Vector
    reinforcement: float | Vector
    terminal: bool = False
    truncated: bool = False
    """The episode ended here by a time limit (not an absorbing state)."""

    def to_json(self) -> dict[str, Any]:
        """The request's JSON object."""
        return {
            "state": list(map(float, self.state)),
            "action": list(map(float, self.action)),
            "next_state": list(map(float, self.next_state)),
            "reinforcement": _floats(self.reinforcement),
            "terminal": bool(self.terminal),
            "truncated": bool(self.truncated),
        }


class PlannerClient:
    """Talks to one worldplan service over a keep-alive HTTP connection."""

    def __init__(
        self,
        base_url: str,
        timeout: float = 30.0,
        retries: int = 0,
        retry_seconds: float = 60.0,
        token: str | None = None,
        ca_bundle: str | None = None,
    ) -> None:
        """`token`: the bearer token of a server that checks them (default: the environment's
        `WORLDPLAN_TOKEN`); `ca_bundle`: a PEM file of the certificate authorities to trust
        for an https:// server (default: the system's)."""
        self.base_url = base_url.rstrip("/")
        token = token if token is not None else os.environ.get("WORLDPLAN_TOKEN")
        self._headers = {"authorization": f"Bearer {token}"} if token else {}
        self._ssl = ssl.create_default_context(cafile=ca_bundle) if ca_bundle else None
        self._http = httpx.Client(
            base_url=self.base_url,
            timeout=timeout,
            headers=self._headers,
            verify=self._ssl if self._ssl is not None else True,
        )
        self.retries, self.retry_seconds = retries, retry_seconds
        """Steps (`step`, `steps`) that fail in transport (the server restarting, say) or
        with 503 are sent again, with the same request id (a new UUID if none was given),
        up to `retries` times within `retry_seconds`: each is applied exactly once."""
        self.server_timing: dict[str, float] = {}
        """The last reply's Server-Timing, ms by name: `work` is the agent's own time on a
        step or plan, so the rest of the round trip is transport and framework."""

    def close(self) -> None:
        """Close the connection pool."""
        self._http.close()

    def __enter__(self) -> PlannerClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _call(self, method: str, path: str, body: Any = None, params: dict | None = None) -> Any:
        response = _checked(self._http.request(method, path, json=body, params=params))
        self.server_timing = _timings(response.headers.get("server-timing", ""))
        if response.status_code == 204:
            return None
        if response.headers.get("content-type", "").startswith("text/plain"):
            return response.text
        return response.json()

    def _id(self, request_id: str | None) -> str | None:
        return uuid.uuid4().hex if request_id is None and self.retries > 0 else request_id

    def _retrying(self, path: str, body: dict[str, Any]) -> Any:
        """POST `body`; sent again (same body, same request id) after a transport error or
        a 503, with a doubling pause from 50 ms to 2 s, while `retries` and `retry_seconds`
        last."""
        deadline, attempt = time.monotonic() + self.retry_seconds, 0
        while True:
            try:
                return self._call("POST", path, body)
            except (httpx.TransportError, PlannerError) as exc:
                again = isinstance(exc, httpx.TransportError) or exc.status == 503
                pause = min(0.05 * 2**attempt, 2.0)
                if not again or attempt >= self.retries or time.monotonic() + pause > deadline:
                    raise
            time.sleep(pause)
            attempt += 1

    def healthz(self) -> dict[str, str]:
        """GET /healthz."""
        return self._call("GET", "/healthz")

    def metrics(self) -> str:
        """GET /metrics (Prometheus text)."""
        return self._call("GET", "/metrics")

    def create_agent(self, **body: Any) -> dict[str, Any]:
        """POST /v1/agents; returns the agent with its full configuration."""
        return self._call("POST", "/v1/agents", body)

    def list_agents(self) -> list[dict[str, Any]]:
        """GET /v1/agents."""
        return self._call("GET", "/v1/agents")["agents"]

    def get_agent(self, agent_id: str) -> dict[str, Any]:
        """GET /v1/agents/{agent_id}."""
        return self._call("GET", f"/v1/agents/{agent_id}")

    def trace(self, agent_id: str, step: int = 0, episode: int = 0) -> dict[str, Any]:
        """GET /v1/agents/{agent_id}/trace: the recent steps and episode returns noted from
        step number `step` and episode number `episode` on (pass the reply's `next_step` and
        `next_episode` to get only what is new)."""
        return self._call(
            "GET", f"/v1/agents/{agent_id}/trace", params={"step": step, "episode": episode}
        )

    def wait_settled(self, agent_id: str, timeout: float = 900.0) -> dict[str, Any]:
        """Wait until the agent's kernels have finished compiling; returns its statistics.

        The numbers never depend on it (compiled and interpreted kernels agree bit for bit);
        the speed does: plan and step times are those of the compiled code from here on.
        """
        deadline = time.monotonic() + timeout
        while True:
            statistics = self.get_agent(agent_id)["statistics"]
            if not statistics["jit_pending"] or time.monotonic() > deadline:
                return statistics
            time.sleep(0.25)

    def delete_agent(self, agent_id: str) -> None:
        """DELETE /v1/agents/{agent_id}."""
        self._call("DELETE", f"/v1/agents/{agent_id}")

    def step(
        self,
        agent_id: str,
        state: Vector,
        reinforcement: float | Vector | None = None,
        terminal: bool = False,
        truncated: bool = False,
        request_id: str | None = None,
        evaluate: bool = False,
    ) -> StepReply:
        """POST /v1/agents/{agent_id}/step: learn from the transition, plan the next action;
        `truncated`: the episode ended by a time limit (not an absorbing state). With a
        `request_id`, sending the same step again (after a timeout, say) gets the same
        reply and is not applied twice. With `evaluate`, act as the frozen agent: the
        receding horizon kept, no exploration noise, nothing recorded or learned."""
        body = _step(state, reinforcement, terminal, truncated, self._id(request_id), evaluate)
        return StepReply.from_json(self._retrying(f"/v1/agents/{agent_id}/step", body))

    def steps(
        self,
        agent_id: str,
        states: Sequence[Vector],
        reinforcements: Sequence[float | Vector | None] | None = None,
        terminals: Sequence[bool] | None = None,
        truncated: Sequence[bool] | None = None,
        request_id: str | None = None,
    ) -> list[StepReply]:
        """POST /v1/agents/{agent_id}/steps: one step of K environments (a vectorised
        simulator), environment k on the agent's stream k; one reply per environment;
        `request_id` as in `step`."""
        body = _batch(states, reinforcements, terminals, truncated, self._id(request_id))
        data = self._retrying(f"/v1/agents/{agent_id}/steps", body)
        return [StepReply.from_json(step) for step in data["steps"]]

    def plan(
        self, agent_id: str, state: Vector, initial_plan: Sequence[Vector] | None = None
    ) -> StepReply:
        """POST /v1/agents/{agent_id}/plan: plan without recording anything."""
        body: dict[str, Any] = {"state": list(map(float, state))}
        if initial_plan is not None:
            body["initial_plan"] = [list(map(float, row)) for row in initial_plan]
        return StepReply.from_json(self._call("POST", f"/v1/agents/{agent_id}/plan", body))

    def add_transitions(
        self, agent_id: str, transitions: Sequence[Transition | dict[str, Any]]
    ) -> dict[str, Any]:
        """POST /v1/agents/{agent_id}/transitions: learn from recorded transitions."""
        rows = [t.to_json() if isinstance(t, Transition) else t for t in transitions]
        return self._call("POST", f"/v1/agents/{agent_id}/transitions", {"transitions": rows})

    def set_objective(self, agent_id: str, **objective: Any) -> dict[str, Any]:
        """PUT /v1/agents/{agent_id}/objective."""
        return self._call("PUT", f"/v1/agents/{agent_id}/objective", objective)

    def get_model(self, agent_id: str) -> dict[str, Any]:
        """GET /v1/agents/{agent_id}/model."""
        return self._call("GET", f"/v1/agents/{agent_id}/model")

    def put_model(self, agent_id: str, weights: dict[str, Any]) -> dict[str, Any]:
        """PUT /v1/agents/{agent_id}/model."""
        return self._call("PUT", f"/v1/agents/{agent_id}/model", weights)

    def export_agent(self, agent_id: str) -> bytes:
        """GET /v1/agents/{agent_id}/snapshot: the whole agent as a portable file."""
        return _checked(self._http.get(f"/v1/agents/{agent_id}/snapshot")).content

    def import_agent(self, snapshot: bytes) -> dict[str, Any]:
        """POST /v1/agents with a snapshot file: the agent it holds, under a new id."""
        headers = {"content-type": SNAPSHOT_TYPE}
        return _checked(self._http.post("/v1/agents", content=snapshot, headers=headers)).json()

    def stream(self, agent_id: str) -> StepStream:
        """Open the agent's WebSocket step stream."""
        url = "ws" + self.base_url[len("http") :] + f"/v1/agents/{agent_id}/stream"
        return StepStream(url, self._headers, self._ssl)


class StepStream:
    """Step messages over one WebSocket: the fast path for simulators that run fast."""

    def __init__(
        self, url: str, headers: dict | None = None, context: ssl.SSLContext | None = None
    ) -> None:
        options = {"ssl": context} if context is not None and url.startswith("wss") else {}
        try:
            self._opened = connect(
                url,
                max_size=2**22,
                compression=None,
                proxy=None,
                additional_headers=headers or None,
                **options,
            )
        except InvalidStatus as exc:  # refused with a problem (404: no such agent)
            raise _refusal(exc.response.status_code, exc.response.body or b"") from None
        self._connection: ClientConnection = self._opened.__enter__()

    def step(
        self,
        state: Vector,
        reinforcement: float | Vector | None = None,
        terminal: bool = False,
        truncated: bool = False,
        request_id: str | None = None,
        evaluate: bool = False,
    ) -> StepReply:
        """Send one step, wait for its answer (`request_id` and `evaluate` as in
        `PlannerClient.step`)."""
        body = _step(state, reinforcement, terminal, truncated, request_id, evaluate)
        return StepReply.from_json(self._exchange(body))

    def steps(
        self,
        states: Sequence[Vector],
        reinforcements: Sequence[float | Vector | None] | None = None,
        terminals: Sequence[bool] | None = None,
        truncated: Sequence[bool] | None = None,
        request_id: str | None = None,
    ) -> list[StepReply]:
        """Send one step of K environments, wait for the K answers."""
        data = self._exchange(_batch(states, reinforcements, terminals, truncated, request_id))
        return [StepReply.from_json(step) for step in data["steps"]]

    def _exchange(self, body: dict[str, Any]) -> dict[str, Any]:
        self._connection.send(json.dumps(body))
        data = json.loads(self._connection.recv())
        if "detail" in data and "status" in data and isinstance(data["status"], int):
            raise PlannerError(data["status"], data)
        return data

    def close(self) -> None:
        """Close the connection."""
        self._opened.__exit__(None, None, None)

    def __enter__(self) -> StepStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _checked(response: httpx.Response) -> httpx.Response:
    """The response, or PlannerError with its problem body (or its text, if not JSON)."""
    if response.status_code >= 400:
        raise _refusal(response.status_code, response.content)
    return response


def _refusal(status: int, body: bytes) -> PlannerError:
    """The error of a refusal: its problem body, or its text if that is not JSON."""
    try:
        problem = json.loads(body)
    except ValueError:
        problem = {"detail": body.decode(errors="replace")}
    return PlannerError(status, problem)


def _timings(header: str) -> dict[str, float]:
    """`work;dur=1.234, db;dur=0.5` as {"work": 1.234, "db": 0.5}."""
    timings = {}
    for metric in filter(None, (part.strip() for part in header.split(","))):
        name, *params = (p.strip() for p in metric.split(";"))
        for param in params:
            key, _, value = param.partition("=")
            if key == "dur":
                try:
                    timings[name] = float(value)
                except ValueError:
                    pass
    return timings


def _floats(value: float | Vector | None) -> float | list[float] | None:
    if value is None or isinstance(value, int | float):
        return None if value is None else float(value)
    return [float(v) for v in value]


def _step(state, reinforcement, terminal, truncated, request_id, evaluate) -> dict[str, Any]:
    body: dict[str, Any] = {
        "state": list(map(float, state)),
        "reinforcement": _floats(reinforcement),
        "terminal": terminal,
        "truncated": truncated,
    }
    if request_id is not None:
        body["request_id"] = request_id
    if evaluate:
        body["evaluate"] = True
    return body


def _batch(states, reinforcements, terminals, truncated, request_id) -> dict[str, Any]:
    body: dict[str, Any] = {"states": [list(map(float, state)) for state in states]}
    if request_id is not None:
        body["request_id"] = request_id
    if reinforcements is not None:
        body["reinforcements"] = [_floats(r) for r in reinforcements]
    if terminals is not None:
        body["terminals"] = [bool(t) for t in terminals]
    if truncated is not None:
        body["truncated"] = [bool(t) for t in truncated]
    return body
