"""GET /v1/model: what is loaded, and whether its rewards are real."""

from __future__ import annotations

from fastapi import APIRouter

from ..convert import model_info_response
from ..deps import ServiceDep
from ..schemas import ModelInfoResponse

router = APIRouter(tags=["model"])


@router.get(
    "/v1/model",
    operation_id="model",
    summary="The loaded model, its weights (official, unverified or synthetic) and settings",
    response_model=ModelInfoResponse,
)
async def model(service: ServiceDep) -> ModelInfoResponse:
    return model_info_response(await service.info())
