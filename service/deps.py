"""Dependencies of the routes, as `Annotated` aliases.

They are `async` because they only look things up: FastAPI would run a plain `def`
dependency in the threadpool, one thread hop each per request.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from service.agent import Agent
from service.metrics import Metrics
from service.registry import AgentRegistry
from service.settings import Settings


async def get_registry(request: Request) -> AgentRegistry:
    """The app's agent registry."""
    return request.app.state.registry


async def get_settings(request: Request) -> Settings:
    """The app's settings."""
    return request.app.state.settings


async def get_metrics(request: Request) -> Metrics:
    """The app's metrics."""
    return request.app.state.metrics


RegistryDep = Annotated[AgentRegistry, Depends(get_registry)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
MetricsDep = Annotated[Metrics, Depends(get_metrics)]


async def get_agent(agent_id: str, registry: RegistryDep) -> Agent:
    """The agent named in the path, or 404."""
    return registry.get(agent_id)


AgentDep = Annotated[Agent, Depends(get_agent)]
