"""Liveness, readiness and metrics. Readiness means *ready to answer fast*: the model is loaded,
the default vocabulary is warm and the server is not draining."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response

from ...errors import NotReadyError
from ..schemas import ErrorResponse, HealthResponse

router = APIRouter(tags=["health"])


@router.get("/healthz", operation_id="health", response_model=HealthResponse)
async def health() -> HealthResponse:
    return HealthResponse(status="ok")


@router.get(
    "/readyz",
    operation_id="ready",
    response_model=HealthResponse,
    responses={503: {"model": ErrorResponse, "description": "loading, warming up or draining"}},
)
async def ready(request: Request) -> HealthResponse:
    service = getattr(request.app.state, "service", None)
    if service is None:
        raise NotReadyError("the model is still loading")
    service.check_ready()
    return HealthResponse(status="ready")


@router.get(
    "/metrics",
    operation_id="metrics",
    response_class=Response,
    responses={200: {"content": {"text/plain": {}}, "description": "Prometheus text format"}},
)
async def metrics(request: Request) -> Response:
    return Response(
        request.app.state.metrics.render(), media_type="text/plain; version=0.0.4; charset=utf-8"
    )
