"""GET /v1/model: what is loaded, and whether its rewards are real."""

from __future__ import annotations

from dataclasses import asdict

from fastapi import APIRouter

from ..deps import ServiceDep
from ..schemas import ModelInfoResponse
from .common import synthetic_warning

router = APIRouter(tags=["model"])


@router.get(
    "/v1/model",
    operation_id="model",
    summary="The loaded model, its weights (official, unverified or synthetic) and settings",
    response_model=ModelInfoResponse,
)
async def model(service: ServiceDep) -> ModelInfoResponse:
    engine = service.engine
    info = asdict(engine.info)
    info["grid"] = list(info["grid"])
    pad = engine.pad_embedding().tolist() if engine.ready else None
    return ModelInfoResponse(
        **info, warning=synthetic_warning(engine), ready=service.ready, pad_embedding=pad
    )
