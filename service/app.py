"""The FastAPI application factory."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from fastapi_offline import FastAPIOffline
from starlette.concurrency import run_in_threadpool

from worldplan.service import problems
from worldplan.service.auth import GUARDED, AuthMiddleware, tokens_from_environment
from worldplan.service.hosts import AgentHost, InProcess, RayHost, registry_for
from worldplan.service.limits import RequestLimitMiddleware
from worldplan.service.metrics import Metrics, MetricsMiddleware
from worldplan.service.quotas import CreationRate
from worldplan.service.routes import agents, health, steps, stream, ui
from worldplan.service.schemas import Problem
from worldplan.service.settings import Settings

DESCRIPTION = """Trajectory optimisation with a world model learned while it controls
(Thrun, Möller and Linden, *Planning with an Adaptive World Model*, NIPS 1990).

A simulator creates an agent, then calls `step` once per control step: the agent learns from
the transition, plans N actions by gradient descent through a chain of N model copies and
answers the first. Errors are `application/problem+json` bodies naming the field and value."""


def create_app(settings: Settings | None = None, host: AgentHost | None = None) -> FastAPI:
    """Build the planning service: its agents in this process, or in Ray actors (`ray`)."""
    settings = settings or Settings()
    # /docs and /redoc load their scripts from the app itself (fastapi-offline's copies),
    # not from a CDN: simulators and robots often run offline. No redirect of a trailing
    # slash: it would send the client to whatever Host it gave.
    if host is None:
        host = (
            RayHost(settings)
            if settings.ray is not None
            else InProcess(registry_for(settings), settings.jit)
        )

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # Stored agents are back before the server answers anything, /healthz included;
        # at a graceful stop, after the last request, every agent is snapshotted.
        await run_in_threadpool(host.open)
        yield
        await run_in_threadpool(host.close)

    app = FastAPIOffline(
        title="worldplan",
        version="0.1.0",
        description=DESCRIPTION,
        redirect_slashes=False,
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.agents = host
    app.state.metrics = Metrics()
    app.state.creations = CreationRate(settings.tenant_creations_per_minute)
    problems.install(app)
    app.include_router(steps.router)  # first: every route before them costs each step a test
    app.include_router(health.router)
    app.include_router(agents.router)
    app.include_router(stream.router)
    app.include_router(ui.router)
    app.add_middleware(
        RequestLimitMiddleware,
        max_bytes=settings.max_body_bytes,
        max_snapshot_bytes=settings.max_snapshot_bytes,
    )
    tokens = tokens_from_environment(settings.tokens)
    if tokens is not None:  # inside the metrics: refusals are counted too
        app.add_middleware(AuthMiddleware, tokens=tokens, owner=host.owner)
    app.add_middleware(MetricsMiddleware, metrics=app.state.metrics)
    app.openapi = lambda: _openapi_with_problems(app)
    return app


def _openapi_with_problems(app: FastAPI) -> dict:
    """The generated spec, with every error response declared as application/problem+json."""
    if app.openapi_schema is None:
        schema = get_openapi(
            title=app.title, version=app.version, description=app.description, routes=app.routes
        )
        components = schema.setdefault("components", {}).setdefault("schemas", {})
        components["Problem"] = Problem.model_json_schema()
        schema["components"]["securitySchemes"] = {
            "bearer": {
                "type": "http",
                "scheme": "bearer",
                "description": "A token of the server's tokens file, when it checks tokens "
                "(`worldplan serve --tokens FILE`); its tenant sees only its own agents",
            }
        }
        for path, methods in schema["paths"].items():
            for operation in methods.values():
                if path.startswith(GUARDED):  # optional: a server without tokens checks none
                    operation["security"] = [{"bearer": []}, {}]
                    operation["responses"]["401"] = {
                        "description": "A missing or wrong bearer token (application/problem+json)"
                    }
                for code, response in operation.get("responses", {}).items():
                    if int(code) >= 400:
                        response["content"] = {
                            "application/problem+json": {
                                "schema": {"$ref": "#/components/schemas/Problem"}
                            }
                        }
        for unused in ("HTTPValidationError", "ValidationError"):
            components.pop(unused, None)
        app.openapi_schema = schema
    return app.openapi_schema
