"""Service settings, from `worldplan serve` flags and WORLDPLAN_* environment variables."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


def default_data() -> str:
    """Where agents are stored unless told: $XDG_DATA_HOME/worldplan, else
    ~/.local/share/worldplan."""
    base = os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share"
    return str(Path(base) / "worldplan")


class Settings(BaseSettings):
    """How the planning service runs."""

    model_config = SettingsConfigDict(env_prefix="WORLDPLAN_", frozen=True)

    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    workers: int = Field(
        1, ge=1, le=64, description="uvicorn worker processes; more than 1 only with `ray`"
    )
    log_level: str = "warning"
    max_agents: int = Field(
        64, ge=1, description="Agents at once (kept in the store, or in memory without one)"
    )
    tenant_max_agents: int | None = Field(
        None, ge=1, description="Agents one tenant may have at once (None: only max_agents)"
    )
    tenant_creations_per_minute: int | None = Field(
        None, ge=1, description="Agents one tenant may create a minute; past it, 429"
    )
    idle_seconds: float | None = Field(
        600.0,
        gt=0,
        description="A stored agent unused this long is snapshotted and leaves memory (it "
        "comes back at its next request); None keeps every agent loaded",
    )
    max_body_bytes: int = Field(1 << 20, ge=1024, description="Largest request body accepted")
    max_snapshot_bytes: int = Field(
        320 << 20, ge=1024, description="Largest snapshot file accepted by POST /v1/agents"
    )
    jit: bool = Field(True, description="Compile planning and training kernels in the background")
    data: str = Field(
        default_factory=default_data,
        description="Folder of the agents' SQLite store; :memory: keeps them in memory only",
    )
    database: str | None = Field(
        None,
        pattern=r"^postgres(ql)?://",
        description="A PostgreSQL database (postgresql://user@host:port/name) to store the "
        "agents in, instead of the SQLite file in `data`: one that every node reaches",
    )
    synchronous: Literal["NORMAL", "FULL"] = Field(
        "NORMAL",
        description="SQLite's synchronous setting: NORMAL survives a killed process, FULL "
        "also a power loss",
    )
    snapshot_every: int = Field(1000, ge=1, description="Logged requests between snapshots")
    snapshot_seconds: float = Field(300.0, gt=0, description="Most seconds between snapshots")
    ray: str | None = Field(
        None,
        description="Run each agent in a Ray actor of its own: 'local' starts a Ray instance "
        "on this machine, HOST:PORT (or 'auto') joins the cluster whose head is there",
    )
    tokens: str | None = Field(
        None,
        description="A file of bearer tokens, one `TENANT TOKEN` per line (the tenant admin "
        "sees every agent); WORLDPLAN_TOKEN_LIST may list more. Without any, nothing is "
        "checked and the server binds loopback only",
    )
    insecure: bool = Field(
        False, description="Serve without tokens on a non-loopback address or with Ray"
    )
    ssl_certfile: str | None = Field(None, description="TLS: the server's certificate (PEM)")
    ssl_keyfile: str | None = Field(None, description="TLS: its private key (PEM)")
    parent_pid: int | None = Field(
        None,
        ge=1,
        description="Shut down (as on SIGTERM) once this process is gone: a launcher's own "
        "PID, so that a server it started does not outlive it when it is killed",
    )
