"""uvicorn's httptools protocol with the edges a service on a shared network needs.

Below the ASGI app, where no route or middleware can answer, uvicorn replies to a request it
cannot parse with a plain-text 400, accepts headers of any size and waits for them forever.
This protocol answers the 400 as problem+json like every other error, closes a connection
whose headers pass `MAX_HEADER_BYTES` while they arrive (431), and closes one whose request
headers take longer than `HEADER_SECONDS` to arrive (a slow client holding a connection).
"""

from __future__ import annotations

import asyncio
import json
import os

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

from worldplan.service.limits import MAX_HEADER_BYTES
from worldplan.service.problems import PROBLEM, problem_body

HEADER_SECONDS = float(os.environ.get("WORLDPLAN_HEADER_SECONDS", "10"))
"""Time a request's headers may take to arrive ($WORLDPLAN_HEADER_SECONDS, default 10):
from the connection's opening for the first request, from its first byte for the next."""
READ_SLACK = 64 * 1024
"""Body bytes that may share a read with the end of the headers."""


class HardenedHttpTools(HttpToolsProtocol):
    """`HttpToolsProtocol` with problem+json 400s, a header size cap and a header deadline."""

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._header_bytes, self._in_headers, self._header_timer = 0, True, None
        self._arm_header_timer()

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm_header_timer()
        super().connection_lost(exc)

    def data_received(self, data: bytes) -> None:
        if self._in_headers:
            self._header_bytes += len(data)
            if self._header_bytes > MAX_HEADER_BYTES + READ_SLACK:
                self._refuse(
                    431, "Request headers too large", f"headers exceed {MAX_HEADER_BYTES} bytes"
                )
                return
        super().data_received(data)

    def on_headers_complete(self) -> None:
        self._in_headers = False
        self._disarm_header_timer()
        super().on_headers_complete()

    def on_message_begin(self) -> None:
        super().on_message_begin()
        self._in_headers = True  # a request's headers begin (idle time between requests is
        if self._header_timer is None:  # uvicorn's keep-alive timeout's business)
            self._header_bytes = 0
            self._arm_header_timer()

    def send_400_response(self, msg: str) -> None:
        self._refuse(400, "Bad request", f"unreadable HTTP: {msg}")

    def _refuse(self, status: int, title: str, detail: str) -> None:
        self._disarm_header_timer()
        body = json.dumps(problem_body(status, title, detail)).encode()
        reason = {400: b"Bad Request", 431: b"Request Header Fields Too Large"}[status]
        head = [
            b"HTTP/1.1 %d %s\r\n" % (status, reason),
            b"content-type: " + PROBLEM.encode() + b"\r\n",
            b"content-length: %d\r\n" % len(body),
            b"connection: close\r\n\r\n",
        ]
        if not self.transport.is_closing():
            self.transport.write(b"".join(head) + body)
            self.transport.close()

    def _arm_header_timer(self) -> None:
        self._disarm_header_timer()
        self._header_timer = self.loop.call_later(HEADER_SECONDS, self._headers_too_slow)

    def _disarm_header_timer(self) -> None:
        timer = getattr(self, "_header_timer", None)
        if timer is not None:
            timer.cancel()
            self._header_timer = None

    def _headers_too_slow(self) -> None:
        self._header_timer = None
        if self._in_headers and not self.transport.is_closing():
            self.transport.close()
