"""The error body: an RFC 9457 problem."""

from __future__ import annotations

from pydantic import BaseModel, Field


class Problem(BaseModel):
    """An RFC 9457 problem: every error response has this body."""

    type: str = "about:blank"
    title: str
    status: int
    detail: str = Field(description="Names the field and the value at fault")
    instance: str | None = None
    errors: list[dict[str, str]] | None = None
