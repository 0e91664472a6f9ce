"""The framework's floor for `worldplan bench service`: FastAPI routes that do no work.

Served by the same uvicorn setup as the service (uvloop, httptools, no access log), they take
the service's `StepRequest` body and answer a canned reply: the bytes of a real /step answer,
passed in $WORLDPLAN_FLOOR_REPLY. `POST /v1/agents/sync/step` is a plain `def` route (run in
the threadpool, as the service's CPU routes are); `POST /v1/agents/async/step` runs on the
event loop. `WebSocket /v1/agents/echo/stream` parses each message as a step in the
threadpool (one hop, as the service's stream does) and answers the same bytes. Their latency
is what any FastAPI step route costs here before it plans anything.
"""

from __future__ import annotations

import os

from fastapi import FastAPI, Response, WebSocket, WebSocketDisconnect
from starlette.concurrency import run_in_threadpool

from worldplan.service.schemas import StepRequest

REPLY = os.environ.get("WORLDPLAN_FLOOR_REPLY", "{}").encode()

app = FastAPI(title="worldplan framework floor")


@app.get("/healthz")
async def healthz() -> dict[str, str]:
    """The same answer as the service's."""
    return {"status": "ok"}


@app.post("/v1/agents/sync/step")
def sync_step(body: StepRequest) -> Response:
    """A threadpool route that parses a step and answers at once."""
    return Response(REPLY, media_type="application/json")


@app.post("/v1/agents/async/step")
async def async_step(body: StepRequest) -> Response:
    """An event-loop route that parses a step and answers at once."""
    return Response(REPLY, media_type="application/json")


@app.websocket("/v1/agents/echo/stream")
async def echo_stream(websocket: WebSocket) -> None:
    """Parse each message as a step off the event loop, answer the canned reply."""
    await websocket.accept()
    try:
        while True:
            message = await websocket.receive_text()
            await run_in_threadpool(StepRequest.model_validate_json, message)
            await websocket.send_text(REPLY.decode())
    except WebSocketDisconnect:
        return
