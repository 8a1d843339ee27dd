"""POST /v1/mineclip-rewards: the MineCLIP video reward baseline from windows of CLS embeddings."""

from __future__ import annotations

from functools import partial

from fastapi import APIRouter, Request, Response

from ...options import MAX_VIDEO_WINDOWS
from ..codecs import decode_embedding_windows, embedding_windows_from_lists
from ..convert import mineclip_rewards_payload, reply
from ..deps import ServiceDep, parse_json, parse_msgpack, validate
from ..errors import ERROR_RESPONSES
from ..schemas import (
    MineclipRewardsRequest,
    MineclipRewardsResponse,
    MineclipRewardsTask,
)
from .common import body_format, json_request_body, mineclip_json_values, msgpack_limits

router = APIRouter(tags=["rewards"])


MSGPACK_NOTE = (
    'msgpack map: {"embeddings": {"data": <B*T*E little-endian float32 bytes>, '
    '"shape": [B, T, E]}, "prompt": str, "negative_prompts": [str] | null}'
)


@router.post(
    "/v1/mineclip-rewards",
    operation_id="mineclip_rewards",
    summary="MineCLIP video reward (COPL's baseline) from windows of frame embeddings",
    response_model=MineclipRewardsResponse,
    responses=ERROR_RESPONSES,
    openapi_extra=json_request_body("MineclipRewardsRequest", MSGPACK_NOTE),
)
async def mineclip_rewards(request: Request, service: ServiceDep) -> Response:
    body = await request.body()  # size and media type already checked by the RequestGuard
    model = service.model
    if body_format(request) == "msgpack":
        limits = msgpack_limits(service.limits, MineclipRewardsTask, "embeddings")
        payload = await parse_msgpack(service, body, limits)
        embeddings = decode_embedding_windows(payload.pop("embeddings", None), MAX_VIDEO_WINDOWS)
        task: MineclipRewardsTask = validate(MineclipRewardsTask, payload)
    else:
        values = mineclip_json_values(model.embed_dim, MAX_VIDEO_WINDOWS)
        parsed = await parse_json(service, MineclipRewardsRequest, body, max_values=values)
        embeddings = embedding_windows_from_lists(parsed.embeddings)
        task = parsed
    rewards = await service.mineclip_rewards(embeddings, task.prompt, task.negative_prompts)
    return await reply(
        request, partial(mineclip_rewards_payload, rewards, model), model, service=service
    )
