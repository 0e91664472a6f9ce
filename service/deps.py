"""Dependencies of the routes, as `Annotated` aliases.

They are `async` because they only look things up: FastAPI would run a plain `def`
dependency in the threadpool, one thread hop each per request.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from worldplan.service.hosts import AgentHost
from worldplan.service.metrics import Metrics
from worldplan.service.settings import Settings


async def get_host(request: Request) -> AgentHost:
    """Where the app's agents run."""
    return request.app.state.agents


async def get_settings(request: Request) -> Settings:
    """The app's settings."""
    return request.app.state.settings


async def get_metrics(request: Request) -> Metrics:
    """The app's metrics."""
    return request.app.state.metrics


HostDep = Annotated[AgentHost, Depends(get_host)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
MetricsDep = Annotated[Metrics, Depends(get_metrics)]
