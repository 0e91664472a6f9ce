"""/v1/agents: create, inspect, step, plan, learn from batches, swap objectives, weights."""

from __future__ import annotations

import time

from fastapi import APIRouter, BackgroundTasks, Request, Response, status
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool

from models import validation as check
from service.agent import Agent
from service.deps import AgentDep, MetricsDep, RegistryDep, SettingsDep
from service.schemas import (
    AgentCreate,
    AgentInfo,
    AgentList,
    AgentStatistics,
    BatchStepRequest,
    BatchStepResponse,
    ModelWeights,
    ObjectiveSchema,
    PlanRequest,
    PlanResponse,
    StepRequest,
    TransitionBatch,
    TransitionsAccepted,
)
from service.snapshots import MEDIA_TYPE, export_snapshot, read_snapshot
from service.stepping import check_cost, server_timing, take_step, take_steps
from service.weights import export_weights, import_weights

PROBLEMS = {
    400: {"description": "Unreadable body (application/problem+json)"},
    404: {"description": "Unknown agent (application/problem+json)"},
    409: {"description": "No room for another agent (application/problem+json)"},
    413: {"description": "Body over the size cap (application/problem+json)"},
    422: {"description": "Invalid request (application/problem+json)"},
    503: {"description": "The agents' store cannot be written (application/problem+json)"},
    507: {"description": "The agents' store is full (application/problem+json)"},
}
router = APIRouter(prefix="/v1/agents", tags=["agents"], responses=PROBLEMS)


def info(agent: Agent) -> AgentInfo:
    """An agent as the API shows it."""
    stats = agent.stats
    return AgentInfo(
        agent_id=agent.id,
        config=AgentCreate.model_validate(agent.request),
        statistics=AgentStatistics(
            steps=stats.steps,
            episodes=stats.episodes,
            transitions=stats.transitions,
            plans=stats.plans,
            model_error=agent.model.error,
            last_plan_ms=stats.last_plan_ms,
            compiled=agent.planner.compiled,
            jit_pending=agent.jit_pending,
            cost_to_go="off" if agent.value is None else agent.value.status,
            value_td_error=None if agent.value is None else agent.value.td_error,
            warnings=agent.warnings,
        ),
    )


CREATE_BODY = {
    "required": True,
    "content": {
        "application/json": {"schema": {"$ref": "#/components/schemas/AgentCreate"}},
        MEDIA_TYPE: {
            "schema": {"type": "string", "format": "binary"},
            "description": "A snapshot file from GET .../snapshot: the agent as it was",
        },
    },
}


@router.post("", status_code=status.HTTP_201_CREATED, openapi_extra={"requestBody": CREATE_BODY})
async def create_agent(
    request: Request, registry: RegistryDep, settings: SettingsDep, metrics: MetricsDep
) -> AgentInfo:
    """Create an agent: a world model, an experience network and a planner (a JSON body), or
    the agent a snapshot file holds (its media type). Built off the event loop; a client
    that hangs up before it is built leaves no agent behind."""
    raw = await request.body()
    snapshot = request.headers.get("content-type", "").startswith(MEDIA_TYPE)
    state = None
    if snapshot:
        settings_json, state = await run_in_threadpool(read_snapshot, raw)
        body = _validated(lambda: AgentCreate.model_validate(settings_json), ("snapshot",))
    else:
        body = _validated(lambda: AgentCreate.model_validate_json(raw), ())
    config = body.to_core(jit=settings.jit)
    agent = await run_in_threadpool(registry.create, config, body.model_dump(), state)
    if await request.is_disconnected():
        registry.delete(agent.id)
        metrics.forget(agent.id)
    return info(agent)


def _validated(parse, where: tuple[str, ...]) -> AgentCreate:
    """Parse as FastAPI would, and answer the same 422 (under `where`) when it fails."""
    try:
        return parse()
    except ValidationError as exc:
        errors = [{**e, "loc": (*where, *e.get("loc", ()))} for e in exc.errors()]
        raise RequestValidationError(errors) from None


@router.get(
    "/{agent_id}/snapshot",
    response_class=Response,
    responses={200: {"content": {MEDIA_TYPE: {"schema": {"type": "string", "format": "binary"}}}}},
)
def get_snapshot(agent: AgentDep) -> Response:
    """The whole agent as a portable file, to make it again with POST /v1/agents."""
    with agent.lock:
        data = export_snapshot(agent)
    return Response(
        data,
        media_type=MEDIA_TYPE,
        headers={"content-disposition": f'attachment; filename="agent-{agent.id}.npz"'},
    )


@router.get("")
def list_agents(registry: RegistryDep) -> AgentList:
    """Every agent."""
    return AgentList(agents=[info(agent) for agent in registry.all()])


@router.get("/{agent_id}")
def get_agent(agent: AgentDep) -> AgentInfo:
    """An agent's configuration and statistics."""
    with agent.lock:
        return info(agent)


@router.delete("/{agent_id}", status_code=status.HTTP_204_NO_CONTENT)
def delete_agent(agent_id: str, registry: RegistryDep, metrics: MetricsDep) -> Response:
    """Forget an agent."""
    registry.delete(agent_id)  # marks it deleted under its lock: no step records after this
    metrics.forget(agent_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.post("/{agent_id}/step", response_model=PlanResponse)
def step(
    body: StepRequest, agent: AgentDep, metrics: MetricsDep, after: BackgroundTasks
) -> Response:
    """One simulator step: record the transition, learn, plan, answer the next action."""
    reply, untrained, work = take_step(agent, body, metrics)
    if untrained:  # learn_after_reply: once the answer is out
        after.add_task(agent.learn)
    return Response(reply, media_type="application/json", headers=server_timing(work))


@router.post("/{agent_id}/steps", response_model=BatchStepResponse)
def steps(
    body: BatchStepRequest, agent: AgentDep, metrics: MetricsDep, after: BackgroundTasks
) -> Response:
    """One step of K environments (a vectorised simulator): each is the agent's stream k,
    with its own plan and context; all K transitions are learned from, then all K plan.
    A batch whose steps would take over MAX_BATCH_SECONDS is refused (422) with the size
    that fits."""
    reply, untrained, work = take_steps(agent, body, metrics)
    if untrained:
        after.add_task(agent.learn)
    return Response(reply, media_type="application/json", headers=server_timing(work))


@router.post("/{agent_id}/plan", response_model=PlanResponse)
def plan(body: PlanRequest, agent: AgentDep, metrics: MetricsDep) -> Response:
    """Plan from a given state without recording or learning anything."""
    with agent.lock:
        start = time.perf_counter()
        result = agent.plan(body.state, body.initial_plan)
        work = time.perf_counter() - start
        error = agent.model.error
    metrics.plan.observe(result.solve_time)
    reply = PlanResponse.from_result(result, error).model_dump_json()  # serialised once
    return Response(reply, media_type="application/json", headers=server_timing(work))


@router.post("/{agent_id}/transitions")
def add_transitions(body: TransitionBatch, agent: AgentDep) -> TransitionsAccepted:
    """Learn from a batch of recorded (offline or replayed) transitions; a batch that would
    take over MAX_BATCH_SECONDS to learn from is refused (422) with the size that fits."""
    arch = agent.model.graph.arch
    check_cost(
        agent, "transitions", len(body.transitions), "learn from", lambda c: c.per_transition
    )
    batch = body.to_core()
    for name, width in (
        ("states", arch.state_dim),
        ("actions", arch.action_dim),
        ("next_states", arch.state_dim),
        ("reinforcements", arch.reinforcement_dim),
    ):
        for k, row in enumerate(getattr(batch, name)):
            if len(row) != width:
                check.array(f"transitions.{k}.{name[:-1]}", row, (width,))
    with agent.lock:
        accepted = agent.add_transitions(batch)
        return TransitionsAccepted(
            accepted=accepted, transitions=agent.stats.transitions, model_error=agent.model.error
        )


@router.put("/{agent_id}/objective")
def set_objective(body: ObjectiveSchema, agent: AgentDep) -> AgentInfo:
    """Replace the objective at run time; no model or network is retrained (section 3)."""
    objective = body.to_core()
    with agent.lock:
        agent.set_objective(objective)
        return info(agent)


@router.get("/{agent_id}/model")
def get_model(agent: AgentDep) -> ModelWeights:
    """The learned weights and normalisation statistics as JSON."""
    with agent.lock:
        return export_weights(agent)


@router.put("/{agent_id}/model")
def put_model(body: ModelWeights, agent: AgentDep) -> AgentInfo:
    """Replace the learned weights (all checked before any is changed)."""
    with agent.lock:
        import_weights(agent, body)
        agent.saved()  # a durable agent snapshots what it imported
        return info(agent)
