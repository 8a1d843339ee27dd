"""POST /v1/embeddings: frames → their CLS image embeddings (the MineCLIP video reward's input).

The frames travel as in ``/v1/rewards`` (JSON: base64 PNG/JPEG/raw; msgpack: one raw block or
a list) and go through the same decoding, limits and batcher; no target and no vocabulary are
involved, so a client keeping a video window needs no stand-in target to get them.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from functools import partial
from typing import Any

from fastapi import APIRouter, Request, Response

from ...serving.service import RewardService
from ..convert import HANDLE, WireForm, embeddings_payload, reply
from ..deps import ServiceDep, SettingsDep
from ..errors import ERROR_RESPONSES
from ..schemas import EmbeddingsRequest, EmbeddingsResponse, EmbeddingsTask
from .common import array_block, decode_request_frames, json_request_body, read_frames_request

router = APIRouter(tags=["rewards"])

MSGPACK_NOTE = (
    'msgpack map {"frames": ...}, frames as in /v1/rewards: {"data": <N*H*W*3 raw RGB bytes>, '
    '"shape": [N, H, W, 3]} or a list of {"raw": <bytes>, "shape": [H, W, 3]} / {"png": <bytes>} '
    '/ {"jpeg": <bytes>}. With Accept: application/msgpack the embeddings come as one '
    "little-endian float32 block with its shape [N, E]."
)


@router.post(
    "/v1/embeddings",
    operation_id="embeddings",
    summary="CLS image embeddings of a batch of frames (input of the MineCLIP video reward)",
    response_model=EmbeddingsResponse,
    responses=ERROR_RESPONSES,
    openapi_extra=json_request_body("EmbeddingsRequest", MSGPACK_NOTE),
)
async def embeddings(request: Request, service: ServiceDep, settings: SettingsDep) -> Response:
    started = time.perf_counter()
    _, frames, decoded_at, warnings = await read_frames_request(
        request, service, settings, EmbeddingsRequest, EmbeddingsTask
    )
    payload, values = await embedded(service, frames, decoded_at - started, warnings)
    return await reply(request, payload, service.model, service=service, values=values)


async def embeddings_by_handle(service: RewardService, frames: Any) -> dict[str, Any]:
    """``RewardDeployment.embeddings`` (``reward_service.ray``): the route's path for a uint8
    array [N, H, W, 3], answered in the handle's form."""
    started = time.perf_counter()
    decoded, decoded_at, warnings = await decode_request_frames(service, array_block(frames))
    payload, _ = await embedded(service, decoded, decoded_at - started, warnings)
    return payload(HANDLE)


async def embedded(
    service: RewardService, frames: Any, decode_s: float, warnings: list[str]
) -> tuple[Callable[[WireForm], dict[str, Any]], int]:
    """Embed the decoded frames → (their reply, in whichever form; how many numbers it
    carries)."""
    outcome = await service.embeddings(frames)
    timings = {"decode": round(decode_s * 1000, 3), **outcome.timings_ms}
    payload = partial(embeddings_payload, outcome.embeddings, service.model, timings, warnings)
    return payload, int(outcome.embeddings.size)
