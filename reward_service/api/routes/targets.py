"""POST /v1/targets: instruction → target object (and whether the task is object-centric)."""

from __future__ import annotations

from fastapi import APIRouter

from ..deps import ServiceDep
from ..errors import ERROR_RESPONSES
from ..schemas import TargetsRequest, TargetsResponse

router = APIRouter(tags=["targets"])


@router.post(
    "/v1/targets",
    operation_id="targets",
    summary="Resolve an instruction to the object a focal reward should centre",
    response_model=TargetsResponse,
    responses=ERROR_RESPONSES,
)
async def targets(body: TargetsRequest, service: ServiceDep) -> TargetsResponse:
    resolution = await service.resolve(body.instruction)
    return TargetsResponse(
        target=resolution.target,
        object_centric=resolution.object_centric,
        source=resolution.source,
    )
