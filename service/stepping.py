"""One simulator step as both transports take it: HTTP `/step` and the WebSocket stream."""

from __future__ import annotations

from service.agent import Agent
from service.metrics import Metrics
from service.schemas import PlanResponse, StepRequest, as_vector


def take_step(agent: Agent, body: StepRequest, metrics: Metrics) -> tuple[str, bool]:
    """Step `agent` under its lock and note it in `metrics`: the reply as JSON (serialised
    once, here, off the event loop), and whether gradient steps were left for after it
    (`learn_after_reply`: the caller runs `agent.learn` once the reply is out)."""
    with agent.lock:
        result = agent.step(
            body.state, as_vector(body.reinforcement), body.terminal, body.truncated
        )
        error = agent.model.error
        untrained = agent.untrained is not None
        metrics.record_step(agent.id, result, error, agent.value)
    return PlanResponse.from_result(result, error).model_dump_json(), untrained
