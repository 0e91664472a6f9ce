"""GET /ui: the live view, one static page that lists the agents and plots one agent's
trace (`GET /v1/agents/{id}/trace`) as a client steps it. Served by the app itself, so it
works offline and through a Ray cluster's front."""

from __future__ import annotations

from importlib.resources import files

from fastapi import APIRouter
from fastapi.responses import HTMLResponse

router = APIRouter(include_in_schema=False)
PAGE = files("worldplan.service").joinpath("ui/index.html").read_text(encoding="utf-8")


@router.get("/ui", response_class=HTMLResponse)
async def live_view() -> HTMLResponse:
    return HTMLResponse(PAGE)
