"""Who may do what: bearer tokens, each naming a tenant, and agents seen only by their own.

The tokens come from a file (`worldplan serve --tokens FILE`, `WORLDPLAN_TOKENS`) or from the
environment (`WORLDPLAN_TOKEN_LIST`), one `TENANT TOKEN` per line (`#` starts a comment).
The tenant `admin` sees every agent. Without tokens nothing is checked, and the server
binds loopback only (`service/serve.py`).

`AuthMiddleware` guards every path under /v1 (HTTP and the WebSocket alike, so that a route
added later is guarded too): a missing or wrong token is a 401 problem with
`WWW-Authenticate`, a WebSocket without one is closed with 1008 (policy violation) before
any message. An agent's paths answer 404 to any tenant but its owner and `admin`, exactly as
for an agent that does not exist. /healthz, /metrics (counts and latencies per route and
agent id, nothing a token guards), the docs, the contract and the /ui page stay open; /ui's
own requests carry the token its user types in.

Tokens are compared in constant time (`hmac.compare_digest`, against every token), and
never logged, put in an error or a metric label.
"""

from __future__ import annotations

import hmac
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

from starlette.types import ASGIApp, Receive, Scope, Send

from worldplan.models.errors import NotFound
from worldplan.service.problems import PROBLEM, problem_body

ADMIN = "admin"
"""The tenant that sees every agent."""
TENANT = re.compile(r"[A-Za-z0-9._-]{1,64}")
MIN_TOKEN_LENGTH = 16
GUARDED = "/v1/"
AGENT_PATH = re.compile(r"^/v1/agents/([^/]+)")
POLICY_VIOLATION = 1008
CHALLENGE = (b"www-authenticate", b'Bearer realm="worldplan"')


@dataclass(frozen=True, slots=True)
class Tokens:
    """Every token with its tenant."""

    tenants: tuple[tuple[bytes, str], ...]

    @classmethod
    def parse(cls, text: str, where: str) -> Tokens:
        """`TENANT TOKEN` lines; a line that is not one is a ValueError naming it by number
        (never by its content, which may hold a token)."""
        pairs: list[tuple[bytes, str]] = []
        for number, line in enumerate(text.splitlines(), start=1):
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            parts = line.split()
            if len(parts) != 2 or not TENANT.fullmatch(parts[0]):
                raise ValueError(
                    f"{where}: line {number} is not TENANT TOKEN (a tenant of 1-64 letters, "
                    "digits or ._-, a space, a token)"
                )
            if len(parts[1]) < MIN_TOKEN_LENGTH:
                raise ValueError(
                    f"{where}: line {number}: the token is shorter than {MIN_TOKEN_LENGTH} "
                    "characters"
                )
            token = parts[1].encode()
            if any(token == known for known, _ in pairs):
                raise ValueError(f"{where}: line {number}: the token is given twice")
            pairs.append((token, parts[0]))
        if not pairs:
            raise ValueError(f"{where}: no tokens")
        return cls(tuple(pairs))

    def tenant(self, token: bytes) -> str | None:
        """The tenant of `token`, or None; as long whichever token matches, or none."""
        found = None
        for known, tenant in self.tenants:
            if hmac.compare_digest(known, token):
                found = tenant
        return found


def load_tokens(path: str | None, listed: str | None = None) -> Tokens | None:
    """The tokens of the file at `path` and of the text `listed` (`WORLDPLAN_TOKEN_LIST`),
    or None when neither is given (no authentication). A file that cannot be read, or a
    line that is not `TENANT TOKEN`, is a ValueError naming the file and the line."""
    texts = []
    if path is not None:
        try:
            texts.append((Path(path).expanduser().read_text(), f"tokens {path}"))
        except OSError as exc:
            raise ValueError(f"tokens {path}: {exc.strerror or exc}") from None
    if listed:
        texts.append((listed.replace(";", "\n"), "WORLDPLAN_TOKEN_LIST"))
    if not texts:
        return None
    pairs: list[tuple[bytes, str]] = []
    for text, where in texts:
        pairs.extend(Tokens.parse(text, where).tenants)
    return Tokens(tuple(pairs))


def tokens_from_environment(path: str | None) -> Tokens | None:
    """`load_tokens` of the settings' file and the environment's list."""
    return load_tokens(path, os.environ.get("WORLDPLAN_TOKEN_LIST"))


def tenant_of(scope: Scope) -> str | None:
    """The tenant a request was authenticated as (None: authentication is off)."""
    return scope.get("state", {}).get("tenant")


def may_see(tenant: str | None, owner: str) -> bool:
    """Whether `tenant` may see an agent of `owner` (everyone may, without authentication)."""
    return tenant is None or tenant == ADMIN or tenant == owner


class AuthMiddleware:
    """Authenticates every request under /v1 and hides other tenants' agents (404)."""

    def __init__(self, app: ASGIApp, tokens: Tokens, owner) -> None:
        """`owner(agent_id)`: an awaitable of the agent's owner, or None if there is none."""
        self.app, self.tokens, self.owner = app, tokens, owner

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket") or not scope["path"].startswith(GUARDED):
            await self.app(scope, receive, send)
            return
        tenant = self.tokens.tenant(_bearer(scope))
        if tenant is None:
            await _refuse(scope, receive, send, 401, "Unauthorized", _missing(scope))
            return
        scope.setdefault("state", {})["tenant"] = tenant
        match = AGENT_PATH.match(scope["path"])
        if match is not None and tenant != ADMIN:
            agent_id = match.group(1)
            owner = await self.owner(agent_id)
            if owner is not None and owner != tenant:  # as if it did not exist
                hidden = str(NotFound("agent", agent_id))  # as for an agent that is not there
                await _refuse(scope, receive, send, 404, "Not found", hidden)
                return
        await self.app(scope, receive, send)


def _bearer(scope: Scope) -> bytes:
    for name, value in scope["headers"]:
        if name == b"authorization":
            scheme, _, token = value.partition(b" ")
            return token.strip() if scheme.lower() == b"bearer" else b""
    return b""


def _missing(scope: Scope) -> str:
    for name, _ in scope["headers"]:
        if name == b"authorization":
            return "the bearer token is not valid here"
    return "this path needs an Authorization: Bearer token"


async def _refuse(
    scope: Scope, receive: Receive, send: Send, status: int, title: str, detail: str
) -> None:
    """A problem over HTTP; over the WebSocket, the connection accepted and closed at once
    (1008 for a token refused, 4404 for an agent hidden), before any message."""
    body = json.dumps({**problem_body(status, title, detail), "instance": scope["path"]}).encode()
    headers = [(b"content-type", PROBLEM.encode()), (b"content-length", str(len(body)).encode())]
    if status == 401:
        headers.append(CHALLENGE)
    kind = "http"
    if scope["type"] == "websocket":
        await receive()  # websocket.connect
        if status == 401 or "websocket.http.response" not in scope.get("extensions", {}):
            await send({"type": "websocket.accept"})
            code = POLICY_VIOLATION if status == 401 else 4404
            await send({"type": "websocket.close", "code": code, "reason": detail[:120]})
            return
        kind = "websocket.http"  # a hidden agent: refused as an unknown one is
    await send({"type": f"{kind}.response.start", "status": status, "headers": headers})
    await send({"type": f"{kind}.response.body", "body": body})
