"""The framework's floor for `worldplan bench service`: FastAPI routes that do no work.

Served by the same uvicorn setup as the service (uvloop, httptools, no access log), they take
the service's `StepRequest` body and answer a canned reply: the bytes of a real /step answer,
passed in $WORLDPLAN_FLOOR_REPLY. `POST /v1/agents/sync/step` is a plain `def` route (run in
the threadpool, as the service's CPU routes are); `POST /v1/agents/async/step` runs on the
event loop. Their latency is what any FastAPI step route costs here before it plans anything.
"""

from __future__ import annotations

import os

from fastapi import FastAPI, Response

from service.schemas import StepRequest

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
