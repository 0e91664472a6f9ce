"""/v1/agents: create, inspect, step, plan, learn from batches, swap objectives, weights."""

from __future__ import annotations

from fastapi import APIRouter, Query, Request, Response, status
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool

from worldplan.service import operations
from worldplan.service.auth import may_see, tenant_of
from worldplan.service.deps import HostDep, MetricsDep
from worldplan.service.operations import Note
from worldplan.service.schemas import (
    AgentCreate,
    AgentInfo,
    AgentList,
    AgentTrace,
    ModelWeights,
    ObjectiveSchema,
    TransitionBatch,
    TransitionsAccepted,
)
from worldplan.service.snapshots import MEDIA_TYPE, read_snapshot

PROBLEMS = {
    400: {"description": "Unreadable body (application/problem+json)"},
    404: {"description": "Unknown agent (application/problem+json)"},
    409: {"description": "No room for another agent (application/problem+json)"},
    429: {"description": "Too many creations this minute; see Retry-After (problem+json)"},
    413: {"description": "Body over the size cap (application/problem+json)"},
    422: {"description": "Invalid request (application/problem+json)"},
    503: {"description": "The agents' store cannot be written (application/problem+json)"},
    507: {"description": "The agents' store is full (application/problem+json)"},
}
router = APIRouter(prefix="/v1/agents", tags=["agents"], responses=PROBLEMS)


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
async def create_agent(request: Request, host: HostDep, metrics: MetricsDep) -> AgentInfo:
    """Create an agent: a world model, an experience network and a planner (a JSON body), or
    the agent a snapshot file holds (its media type). Built off the event loop; a client
    that hangs up before it is built leaves no agent behind."""
    owner = tenant_of(request.scope) or ""  # "": the server checks no tokens
    request.app.state.creations.admit(owner)
    raw = await request.body()
    snapshot = request.headers.get("content-type", "").startswith(MEDIA_TYPE)
    state = None
    if snapshot:
        settings_json, state = await run_in_threadpool(read_snapshot, raw)
        body = _validated(lambda: AgentCreate.model_validate(settings_json), ("snapshot",))
    else:
        body = _validated(lambda: AgentCreate.model_validate_json(raw), ())
    created = await host.create(body.model_dump(), state, owner)
    if await request.is_disconnected():
        await host.delete(created.agent_id)
        metrics.forget(created.agent_id)
    return created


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
async def get_snapshot(agent_id: str, host: HostDep) -> Response:
    """The whole agent as a portable file, to make it again with POST /v1/agents."""
    data = await host.call(agent_id, operations.snapshot)
    return Response(
        data,
        media_type=MEDIA_TYPE,
        headers={"content-disposition": f'attachment; filename="agent-{agent_id}.npz"'},
    )


@router.get("")
async def list_agents(request: Request, host: HostDep) -> AgentList:
    """Every agent the caller may see: its tenant's (every agent for `admin`, and without
    authentication)."""
    tenant = tenant_of(request.scope)
    return AgentList(agents=[a for a in await host.all() if may_see(tenant, a.owner)])


@router.get("/{agent_id}")
async def get_agent(agent_id: str, host: HostDep) -> AgentInfo:
    """An agent's configuration and statistics."""
    return await host.call(agent_id, operations.info)


@router.get("/{agent_id}/trace", response_model_by_alias=True)
async def get_trace(
    agent_id: str,
    host: HostDep,
    step: int = Query(0, ge=0, le=2**53, description="The first step number to return"),
    episode: int = Query(0, ge=0, le=2**53, description="The first episode number to return"),
) -> AgentTrace:
    """The agent's recent steps (reinforcement, model and TD errors, plan and step times)
    and episode returns, from `step` and `episode` on: what the live view at /ui plots."""
    return AgentTrace.model_validate(await host.call(agent_id, operations.trace, step, episode))


@router.delete("/{agent_id}", status_code=status.HTTP_204_NO_CONTENT)
async def delete_agent(agent_id: str, host: HostDep, metrics: MetricsDep) -> Response:
    """Forget an agent."""
    await host.delete(agent_id)  # marks it deleted under its lock: no step records after this
    metrics.forget(agent_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.post("/{agent_id}/transitions")
async def add_transitions(
    agent_id: str, body: TransitionBatch, host: HostDep
) -> TransitionsAccepted:
    """Learn from a batch of recorded (offline or replayed) transitions; a batch that would
    take over MAX_BATCH_SECONDS to learn from is refused (422) with the size that fits."""
    return await host.call(agent_id, operations.add_transitions, body)


@router.put("/{agent_id}/objective")
async def set_objective(
    agent_id: str, body: ObjectiveSchema, host: HostDep, metrics: MetricsDep
) -> AgentInfo:
    """Replace the objective at run time; no model or network is retrained (section 3)."""
    info = await host.call(agent_id, operations.set_objective, body)
    metrics.record(agent_id, (Note(None, None, value_state=info.statistics.value_state),))
    return info


@router.get("/{agent_id}/model")
async def get_model(agent_id: str, host: HostDep) -> ModelWeights:
    """The learned weights and normalisation statistics as JSON."""
    return await host.call(agent_id, operations.get_model)


@router.put("/{agent_id}/model")
async def put_model(agent_id: str, body: ModelWeights, host: HostDep) -> AgentInfo:
    """Replace the learned weights (all checked before any is changed)."""
    return await host.call(agent_id, operations.put_model, body)
