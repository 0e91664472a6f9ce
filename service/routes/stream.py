"""WebSocket /v1/agents/{agent_id}/stream: step messages over one connection.

Every text message is a step request and gets one answer: a plan response, or a problem
message (`{"type", "title", "status", "detail"}` as over HTTP). A message with a `states`
field is a batched step of K environments, answered as `POST .../steps` answers. Binary
frames, malformed JSON and messages over the body cap get a problem message and the
connection stays open.
A stream to an agent that does not exist is refused before the handshake with a 404
problem response (a server without the denial-response extension closes with 4404).
Close codes: 4404 when the agent is deleted while the stream is open (at once, even while
the stream is idle); 1012 when a failed store write replaced the agent
by its stored self (reconnect);
1009 from the server (uvicorn's `ws_max_size`) for a frame far over the cap.
"""

from __future__ import annotations

import asyncio
import json
import logging

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from fastapi.responses import JSONResponse

from worldplan.models.errors import NotFound
from worldplan.service import operations
from worldplan.service.problems import PROBLEM, problem_body, problem_for
from worldplan.service.schemas import BatchStepRequest, StepRequest

router = APIRouter(tags=["agents"])
log = logging.getLogger(__name__)
GONE = 4404
"""Close code: the agent does not exist, or was deleted while the stream was open."""
RELOADED = 1012
"""Close code (RFC 6455's "service restart"): the agent was replaced by its stored self."""


@router.websocket("/v1/agents/{agent_id}/stream")
async def stream(websocket: WebSocket, agent_id: str) -> None:
    """Each text message is a step request; each answer a plan response or a problem."""
    host = websocket.app.state.agents
    loop, deleted, replaced = asyncio.get_running_loop(), asyncio.Event(), []

    def on_delete(was_replaced: bool) -> None:  # from whichever thread deletes
        replaced.append(was_replaced)
        loop.call_soon_threadsafe(deleted.set)

    try:
        unwatch = await host.watch(agent_id, on_delete)
    except NotFound as exc:
        await _refuse(websocket, exc)
        return
    await websocket.accept()
    cap = websocket.app.state.settings.max_body_bytes
    metrics = websocket.app.state.metrics
    closer = asyncio.ensure_future(_close_when(deleted, websocket, agent_id, replaced))
    learning = None  # learn_after_reply: gradient steps running while the simulator moves
    try:
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return
            if deleted.is_set():  # the closer says why (GONE or RELOADED), not a plain close
                await closer
                return
            text = message.get("text")
            try:
                if text is None:
                    raise _Refused(422, "body: binary frames are not accepted; send JSON text")
                if len(text) > cap:
                    raise _Refused(413, f"message exceeds {cap} bytes")
                if '"states"' in text:
                    operation, body = operations.steps, BatchStepRequest.model_validate_json(text)
                else:
                    operation, body = operations.step, StepRequest.model_validate_json(text)
                if learning is not None:
                    await learning  # the previous step's gradient steps land first
                    learning = None
                done = await host.call(agent_id, operation, body)
                metrics.record(agent_id, done.notes)
                await websocket.send_text(done.reply)
                if done.untrained:
                    learning = asyncio.ensure_future(host.call(agent_id, operations.learn))
            except NotFound as exc:
                await websocket.close(code=GONE, reason=str(exc))
                return
            except _Refused as exc:
                await websocket.send_text(_problem(exc.status, exc.detail))
            except Exception as exc:  # noqa: BLE001 - answered as HTTP would; the stream stays open
                await websocket.send_text(json.dumps(problem_for(exc)))
    except (WebSocketDisconnect, RuntimeError):  # RuntimeError: closed by `closer` meanwhile
        return
    finally:
        unwatch()
        closer.cancel()
        if learning is not None:
            await learning


async def _refuse(websocket: WebSocket, exc: NotFound) -> None:
    """Refuse the stream to an unknown agent before the handshake: with a 404 problem where
    the server can send one, else by closing with GONE."""
    if "websocket.http.response" in websocket.scope.get("extensions", {}):
        body = {**problem_for(exc), "instance": websocket.url.path}
        denial = JSONResponse(body, status_code=404, media_type=PROBLEM)
        await websocket.send_denial_response(denial)
    else:
        await websocket.close(code=GONE, reason=str(exc))


async def _close_when(
    deleted: asyncio.Event, websocket: WebSocket, agent_id: str, replaced: list[bool]
) -> None:
    """Close the stream once its agent is deleted, even while it waits idle: GONE, or
    RELOADED when the agent was replaced by what the store holds of it."""
    await deleted.wait()
    if replaced and replaced[0]:
        reason = f"agent {agent_id!r} was reloaded from the store after a failed write; reconnect"
        await websocket.close(code=RELOADED, reason=reason)
    else:
        await websocket.close(code=GONE, reason=f"agent {agent_id!r} was deleted")


class _Refused(Exception):
    def __init__(self, status: int, detail: str) -> None:
        self.status, self.detail = status, detail


def _problem(status: int, detail: str) -> str:
    return json.dumps(problem_body(status, "Invalid message", detail))
