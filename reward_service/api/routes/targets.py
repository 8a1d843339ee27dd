"""POST /v1/targets: instruction → target object (and whether the task is object-centric)."""

from __future__ import annotations

from fastapi import APIRouter, Request

from ..convert import targets_response
from ..deps import ServiceDep, parse_json
from ..errors import ERROR_RESPONSES
from ..schemas import TargetsRequest, TargetsResponse
from .common import TARGETS_JSON_VALUES, json_request_body

router = APIRouter(tags=["targets"])


@router.post(
    "/v1/targets",
    operation_id="targets",
    summary="Resolve an instruction to the object a focal reward should centre",
    response_model=TargetsResponse,
    responses=ERROR_RESPONSES,
    openapi_extra=json_request_body("TargetsRequest"),
)
async def targets(request: Request, service: ServiceDep) -> TargetsResponse:
    # Parsed here, not by FastAPI: a body padded with two million items is refused before it is
    # parsed, and a big one parses in a thread instead of on the event loop.
    body = await parse_json(
        service, TargetsRequest, await request.body(), max_values=TARGETS_JSON_VALUES
    )
    return targets_response(await service.resolve(body.instruction))
