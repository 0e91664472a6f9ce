"""RFC 9457 problem responses: every error leaves the service as application/problem+json."""

from __future__ import annotations

import logging

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute
from pydantic import ValidationError
from starlette.exceptions import HTTPException
from starlette.routing import Match

from worldplan.models.errors import InvalidArgument, NotFound, WorldplanError
from worldplan.service.store import StoreError

log = logging.getLogger(__name__)
PROBLEM = "application/problem+json"


def problem_body(status: int, title: str, detail: str, instance: str = "", **extra) -> dict:
    """The RFC 9457 body every error carries, over HTTP and the WebSocket."""
    body = {"type": "about:blank", "title": title, "status": status, "detail": detail}
    if instance:
        body["instance"] = instance
    body.update(extra)
    return body


def problem(
    status: int,
    title: str,
    detail: str,
    instance: str = "",
    headers: dict[str, str] | None = None,
    **extra,
) -> JSONResponse:
    """A problem+json response."""
    body = problem_body(status, title, detail, instance, **extra)
    return JSONResponse(body, status_code=status, media_type=PROBLEM, headers=headers)


def _location(loc: tuple) -> str:
    parts = [str(p) for p in loc if p not in ("body",)]
    return ".".join(parts) or "body"


def _short(value: object, limit: int = 80) -> str:
    text = " ".join(repr(value).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def validation_detail(errors: list[dict]) -> tuple[str, list[dict]]:
    """One line per error, each naming the field and the value received."""
    lines, items = [], []
    for error in errors:
        if error.get("type") == "json_invalid":
            position = (error.get("loc") or ("?",))[-1]  # loc is () for a bare string
            reason = (error.get("ctx") or {}).get("error", "invalid JSON")
            message = f"malformed JSON at character {position}: {reason}"
            lines.append(f"body: {message}")
            items.append({"field": "body", "message": message, "value": ""})
            continue
        field = _location(tuple(error.get("loc", ())))
        value = error.get("input")
        if field == "body" and error.get("type") == "value_error":  # a check across fields
            lines.append(str(error.get("msg", "invalid")).removeprefix("Value error, "))
            items.append({"field": field, "message": lines[-1], "value": ""})
            continue
        lines.append(f"{field}={_short(value)}: {error.get('msg', 'invalid')}")
        items.append({"field": field, "message": error.get("msg", ""), "value": _short(value)})
    return "; ".join(lines), items


def _allowed_methods(request: Request) -> list[str]:
    """Every method some route accepts at this path (FastAPI keeps one route per method)."""
    methods: set[str] = set()
    for route in request.app.routes:
        if isinstance(route, APIRoute) and route.matches(request.scope)[0] != Match.NONE:
            methods |= route.methods
    return sorted(methods)


def problem_for(exc: Exception) -> dict:
    """The problem body (without `instance`) that an error becomes, over HTTP and the
    WebSocket alike: 422 for a request or value that is not valid, 404 for an unknown
    agent, 503/507 for the store, the error's own status (else 409) for the core's other
    refusals, 500 for anything unexpected (logged; nothing was changed)."""
    if isinstance(exc, (RequestValidationError, ValidationError)):
        detail, items = validation_detail(list(exc.errors()))
        return problem_body(422, "Invalid request", detail, errors=items)
    if isinstance(exc, InvalidArgument):
        item = {"field": exc.field, "message": exc.reason, "value": _short(exc.value)}
        return problem_body(422, "Invalid value", str(exc), errors=[item])
    if isinstance(exc, NotFound):
        return problem_body(404, "Not found", str(exc))
    if isinstance(exc, StoreError):
        title = "Store full" if exc.status == 507 else "Store unavailable"
        return problem_body(exc.status, title, str(exc))
    if isinstance(exc, WorldplanError):  # AgentUnavailable says its own status and title
        status, title = getattr(exc, "status", 409), getattr(exc, "title", "Cannot do that")
        return problem_body(status, title, str(exc))
    log.error("unexpected error", exc_info=exc)
    return problem_body(500, "Internal error", "the server failed; nothing was changed")


HANDLED = (RequestValidationError, ValidationError, WorldplanError, StoreError, Exception)
"""What `problem_for` answers (WorldplanError covers InvalidArgument and NotFound)."""


def install(app: FastAPI) -> None:
    """Register the one set of exception handlers: `problem_for`, and HTTP's own errors
    (404 for an unknown path, 405 with the methods it has)."""

    async def _problem(request: Request, exc: Exception) -> JSONResponse:
        body = problem_for(exc)
        body["instance"] = request.url.path
        headers = getattr(exc, "headers", None)  # Retry-After of a 429, say
        return JSONResponse(body, status_code=body["status"], media_type=PROBLEM, headers=headers)

    for kind in HANDLED:
        app.add_exception_handler(kind, _problem)

    @app.exception_handler(HTTPException)
    async def _http(request: Request, exc: HTTPException) -> JSONResponse:
        headers = dict(getattr(exc, "headers", None) or {})
        if exc.status_code == 405:
            headers["Allow"] = ", ".join(_allowed_methods(request))
        return problem(
            exc.status_code, "HTTP error", str(exc.detail), request.url.path, headers=headers
        )
