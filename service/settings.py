"""Service settings, from `worldplan serve` flags and WORLDPLAN_* environment variables."""

from __future__ import annotations

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """How the planning service runs."""

    model_config = SettingsConfigDict(env_prefix="WORLDPLAN_", frozen=True)

    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    workers: int = Field(1, ge=1, le=64)
    log_level: str = "warning"
    max_agents: int = Field(64, ge=1, description="Agents alive at once")
    max_body_bytes: int = Field(1 << 20, ge=1024, description="Largest request body accepted")
    jit: bool = Field(True, description="Compile planning and training kernels in the background")
