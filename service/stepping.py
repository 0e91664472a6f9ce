"""One simulator step, or one of K environments, as both transports take it: HTTP `/step`
and `/steps`, and the WebSocket stream."""

from __future__ import annotations

import time

from models.errors import InvalidArgument
from service.agent import Agent
from service.costs import MAX_BATCH_SECONDS
from service.metrics import Metrics
from service.schemas import (
    AgentCreate,
    BatchStepRequest,
    BatchStepResponse,
    PlanResponse,
    StepRequest,
    as_vector,
)


def server_timing(seconds: float) -> dict[str, str]:
    """The W3C Server-Timing header for the agent's own work on a request (`work`, ms)."""
    return {"server-timing": f"work;dur={seconds * 1e3:.3f}"}


def take_step(agent: Agent, body: StepRequest, metrics: Metrics) -> tuple[str, bool, float]:
    """Step `agent` under its lock and note it in `metrics`: the reply as JSON (serialised
    once, here, off the event loop), whether gradient steps were left for after it
    (`learn_after_reply`: the caller runs `agent.learn` once the reply is out), and the
    seconds the agent worked on it."""
    with agent.lock:
        start = time.perf_counter()
        result = agent.step(
            body.state, as_vector(body.reinforcement), body.terminal, body.truncated
        )
        work = time.perf_counter() - start
        error = agent.model.error
        untrained = agent.untrained is not None
        metrics.record_step(agent.id, result, error, agent.value)
    return PlanResponse.from_result(result, error).model_dump_json(), untrained, work


def take_steps(agent: Agent, body: BatchStepRequest, metrics: Metrics) -> tuple[str, bool, float]:
    """`take_step` for K environments at once (`Agent.step_batch`); a batch whose steps
    would take over MAX_BATCH_SECONDS is refused with the size that fits."""
    check_cost(agent, "states", len(body.states), "step", lambda cost: cost.total)
    with agent.lock:
        start = time.perf_counter()
        results = agent.step_batch(**body.columns())
        work = time.perf_counter() - start
        error = agent.model.error
        untrained = agent.untrained is not None
        for result in results:
            metrics.record_step(agent.id, result, error, agent.value)
    steps = [PlanResponse.from_result(result, error) for result in results]
    return BatchStepResponse(steps=steps).model_dump_json(), untrained, work


def check_cost(agent: Agent, field: str, size: int, verb: str, part) -> None:
    """Refuse a batch whose `part` of the step cost, `size` times, passes MAX_BATCH_SECONDS."""
    if agent.step_cost is None:  # the cost model of its settings, computed once
        request = AgentCreate.model_validate(agent.request)
        core = request.to_core(jit=False)
        agent.step_cost = request.step_cost(core.model.architecture, core.planner)
    each = part(agent.step_cost)
    if size * each > MAX_BATCH_SECONDS:
        fits = max(int(MAX_BATCH_SECONDS / each), 1)
        raise InvalidArgument(
            field,
            f"{size} {field}",
            f"would take about {size * each:.2g} s to {verb} ({each:.2g} s each on the "
            f"slowest path), over the {MAX_BATCH_SECONDS:g} s cap: send at most {fits} per "
            "request",
        )
