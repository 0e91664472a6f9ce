"""/v1/agents/{id}/step, /steps and /plan: the routes a simulator calls every step.

They are matched before every other route (`service/app.py`), and read the host and the
metrics off the app themselves: dependencies would cost each step their resolution.
"""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from starlette.background import BackgroundTask

from worldplan.service import operations
from worldplan.service.operations import Done
from worldplan.service.routes.agents import PROBLEMS
from worldplan.service.schemas import (
    BatchStepRequest,
    BatchStepResponse,
    PlanRequest,
    PlanResponse,
    StepRequest,
)

router = APIRouter(prefix="/v1/agents", tags=["agents"], responses=PROBLEMS)


@router.post("/{agent_id}/step", response_model=PlanResponse)
async def step(agent_id: str, body: StepRequest, request: Request) -> Response:
    """One simulator step: record the transition, learn, plan, answer the next action."""
    host = request.app.state.agents
    return _answer(request, agent_id, await host.call(agent_id, operations.step, body))


@router.post("/{agent_id}/steps", response_model=BatchStepResponse)
async def steps(agent_id: str, body: BatchStepRequest, request: Request) -> Response:
    """One step of K environments (a vectorised simulator): each is the agent's stream k,
    with its own plan and context; all K transitions are learned from, then all K plan.
    A batch whose steps would take over MAX_BATCH_SECONDS is refused (422) with the size
    that fits."""
    host = request.app.state.agents
    return _answer(request, agent_id, await host.call(agent_id, operations.steps, body))


@router.post("/{agent_id}/plan", response_model=PlanResponse)
async def plan(agent_id: str, body: PlanRequest, request: Request) -> Response:
    """Plan from a given state without recording or learning anything."""
    host = request.app.state.agents
    return _answer(request, agent_id, await host.call(agent_id, operations.plan, body))


def _answer(request: Request, agent_id: str, done: Done) -> Response:
    """The reply as sent, with the agent's work in Server-Timing; gradient steps left for
    after it (`learn_after_reply`) run once it is out."""
    state = request.app.state
    state.metrics.record(agent_id, done.notes)
    learn = None
    if done.untrained:
        learn = BackgroundTask(state.agents.call, agent_id, operations.learn)
    return Response(
        done.reply,
        media_type="application/json",
        headers={"server-timing": f"work;dur={done.work * 1e3:.3f}"},  # W3C Server-Timing
        background=learn,
    )
