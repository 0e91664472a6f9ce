"""WebSocket /v1/agents/{agent_id}/stream: step messages over one connection."""

from __future__ import annotations

import asyncio
import json

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool

from models.errors import InvalidArgument, NotFound
from service.problems import validation_detail
from service.schemas import PlanResponse, StepRequest, as_vector

router = APIRouter(tags=["agents"])


@router.websocket("/v1/agents/{agent_id}/stream")
async def stream(websocket: WebSocket, agent_id: str) -> None:
    """Each text message is a step request; each answer a plan response or a problem."""
    try:
        agent = websocket.app.state.registry.get(agent_id)
    except NotFound as exc:
        await websocket.close(code=4404, reason=str(exc))
        return
    await websocket.accept()

    def step(body: StepRequest) -> tuple[str, bool]:
        """The answer, and whether gradient steps were left for after it."""
        with agent.lock:
            result = agent.step(
                body.state, as_vector(body.reinforcement), body.terminal, body.truncated
            )
            reply = PlanResponse.from_result(result, agent.model.error).model_dump_json()
            return reply, agent.untrained is not None

    learning = None  # learn_after_reply: gradient steps running while the simulator moves
    try:
        while True:
            message = await websocket.receive_text()
            try:
                body = StepRequest.model_validate_json(message)
                reply, untrained = await run_in_threadpool(step, body)
                await websocket.send_text(reply)
                if untrained:
                    learning = asyncio.ensure_future(run_in_threadpool(agent.learn))
            except ValidationError as exc:
                detail, items = validation_detail(exc.errors())
                await websocket.send_text(_problem(422, detail, errors=items))
            except InvalidArgument as exc:
                await websocket.send_text(_problem(422, str(exc)))
    except WebSocketDisconnect:
        return
    finally:
        if learning is not None:
            await learning


def _problem(status: int, detail: str, **extra) -> str:
    return json.dumps(
        {
            "type": "about:blank",
            "title": "Invalid message",
            "status": status,
            "detail": detail,
            **extra,
        }
    )
