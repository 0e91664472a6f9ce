"""Liveness and metrics."""

from __future__ import annotations

from fastapi import APIRouter, Response

from worldplan.service.deps import MetricsDep

router = APIRouter(tags=["health"])


@router.get("/healthz")
async def healthz() -> dict[str, str]:
    """The service is up."""
    return {"status": "ok"}


@router.get(
    "/metrics",
    response_class=Response,
    responses={200: {"content": {"text/plain": {}}, "description": "Prometheus text"}},
)
def metrics(collectors: MetricsDep) -> Response:
    """Prometheus text format: request counts and latencies, plan latency, model error."""
    return Response(collectors.render(), media_type="text/plain; version=0.0.4; charset=utf-8")
