"""Caps on request size: headers (431) and body (413), enforced before anything is parsed."""

from __future__ import annotations

import json

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from worldplan.service.problems import PROBLEM, problem_body

SNAPSHOT_TYPE = "application/vnd.worldplan.snapshot"
"""The media type of a whole-agent snapshot (`service/snapshots.py`), capped on its own."""

MAX_HEADER_BYTES = 64 * 1024
"""Cap on a request's headers, names and values together (as nginx's default buffers)."""


class RequestLimitMiddleware:
    """Answers 431 problem+json to headers over MAX_HEADER_BYTES, and 413 to bodies over
    `max_bytes`, declared (Content-Length) or streamed (chunked): the body is read here, up
    to the cap, before the app sees it, so that no parser upstream turns the overflow into
    a 400."""

    def __init__(self, app: ASGIApp, max_bytes: int, max_snapshot_bytes: int) -> None:
        self.app, self.max_bytes, self.max_snapshot_bytes = app, max_bytes, max_snapshot_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = scope.get("headers", ())
        if sum(len(name) + len(value) for name, value in headers) > MAX_HEADER_BYTES:
            await _problem(
                send, 431, "Request headers too large", f"headers exceed {MAX_HEADER_BYTES} bytes"
            )
            return
        fields = dict(headers)
        snapshot = fields.get(b"content-type", b"").startswith(SNAPSHOT_TYPE.encode())
        cap = self.max_snapshot_bytes if snapshot else self.max_bytes  # a whole agent's file
        declared = fields.get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > cap:
            await self._reject(send, cap)
            return
        chunks, seen = [], 0
        while True:
            message = await receive()
            if message["type"] != "http.request":  # the client went away
                await self.app(scope, _replay([message], receive), send)
                return
            chunks.append(message)
            seen += len(message.get("body", b""))
            if seen > cap:
                await self._reject(send, cap)
                return
            if not message.get("more_body", False):
                break
        await self.app(scope, _replay(chunks, receive), send)

    async def _reject(self, send: Send, cap: int) -> None:
        await _problem(send, 413, "Payload too large", f"request body exceeds {cap} bytes")


async def _problem(send: Send, status: int, title: str, detail: str) -> None:
    """Answer a problem+json and close the connection (the rest of the request is unread)."""
    body = json.dumps(problem_body(status, title, detail)).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", PROBLEM.encode()),
                (b"content-length", str(len(body)).encode()),
                (b"connection", b"close"),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})


def _replay(messages: list[Message], receive: Receive) -> Receive:
    """A `receive` that hands out the buffered messages, then defers to the real one (for
    the disconnect a streaming response listens for)."""
    pending = list(messages)

    async def replayed() -> Message:
        if pending:
            return pending.pop(0)
        return await receive()

    return replayed
