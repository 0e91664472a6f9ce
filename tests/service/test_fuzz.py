"""Property-based: arbitrary JSON, finite and non-finite numbers and shapes into every body
and WebSocket message; the answer is a 2xx or a 4xx problem, never a 5xx, and the agent
then still answers a normal step with finite numbers."""

from __future__ import annotations

import json
import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

NUMBERS = st.floats(allow_nan=True, allow_infinity=True) | st.integers(-(10**400), 10**400)
JSON = st.recursive(
    st.none() | st.booleans() | NUMBERS | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=12,
)
VECTORS = st.lists(NUMBERS, min_size=0, max_size=4)
STEP = st.fixed_dictionaries(
    {"state": VECTORS | JSON},
    optional={"reinforcement": NUMBERS | VECTORS | JSON, "terminal": JSON, "truncated": JSON},
)
TRANSITION = st.fixed_dictionaries(
    {"state": VECTORS, "action": VECTORS, "next_state": VECTORS, "reinforcement": NUMBERS}
)
BODIES = {
    "step": STEP | JSON,
    "plan": st.fixed_dictionaries({"state": VECTORS}, optional={"initial_plan": JSON}) | JSON,
    "transitions": st.fixed_dictionaries({"transitions": st.lists(TRANSITION, max_size=3)}) | JSON,
}
FUZZ = settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


def _finite_reply(client, agent: str) -> None:
    reply = client.post(
        f"/v1/agents/{agent}/step", json={"state": [0.1, -0.2], "reinforcement": 0.5}
    )
    assert reply.status_code == 200, reply.text
    body = reply.json()
    numbers = [*sum(body["plan"], []), *sum(body["predicted_reinforcement"], []), *body["energy"]]
    assert all(x is not None and math.isfinite(x) for x in numbers)


@FUZZ
@given(route=st.sampled_from(sorted(BODIES)), data=st.data())
def test_any_body_gets_2xx_or_a_4xx_problem_and_the_agent_stays_finite(
    client, agent_id, route, data
):
    body = data.draw(BODIES[route])
    reply = client.post(
        f"/v1/agents/{agent_id}/{route}",
        content=json.dumps(body, allow_nan=True),
        headers={"content-type": "application/json"},
    )
    assert reply.status_code < 500, reply.text
    if reply.status_code >= 400:
        assert reply.headers["content-type"] == "application/problem+json"
        assert reply.json()["detail"]
    _finite_reply(client, agent_id)


@FUZZ
@given(messages=st.lists(STEP | JSON, min_size=1, max_size=4))
def test_any_websocket_message_gets_an_answer_and_the_stream_stays_open(client, agent_id, messages):
    with client.websocket_connect(f"/v1/agents/{agent_id}/stream") as ws:
        for message in messages:
            ws.send_text(json.dumps(message, allow_nan=True))
            answer = json.loads(ws.receive_text())
            assert "action" in answer or 400 <= answer["status"] < 500, answer
        ws.send_text(json.dumps({"state": [0.0, 0.1], "reinforcement": 0.5}))
        assert json.loads(ws.receive_text())["action"] is not None
    _finite_reply(client, agent_id)
