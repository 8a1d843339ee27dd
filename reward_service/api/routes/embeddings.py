"""POST /v1/embeddings: frames → their CLS image embeddings (the MineCLIP video reward's input).

The frames travel as in ``/v1/rewards`` (JSON: base64 PNG/JPEG/raw; msgpack: one raw block or
a list) and go through the same decoding, limits and batcher; no target and no vocabulary are
involved, so a client keeping a video window needs no stand-in target to get them.
"""

from __future__ import annotations

import time
from functools import partial

from fastapi import APIRouter, Request, Response

from ..codecs import decode_frames, is_raw_block
from ..convert import embeddings_payload, reply
from ..deps import ServiceDep, SettingsDep, parse_json, parse_msgpack, validate
from ..errors import ERROR_RESPONSES
from ..schemas import EmbeddingsRequest, EmbeddingsResponse, EmbeddingsTask
from .common import body_format, json_request_body, msgpack_limits, rewards_json_values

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
    body = await request.body()  # size and media type already checked by the RequestGuard
    limits = settings.limits
    if body_format(request) == "msgpack":
        payload = await parse_msgpack(service, body, msgpack_limits(limits))
        raw_frames = payload.pop("frames", None)
        validate(EmbeddingsTask, payload)  # no other field
    else:
        parsed = await parse_json(
            service, EmbeddingsRequest, body, max_values=rewards_json_values()
        )
        raw_frames = [frame.model_dump() for frame in parsed.frames]
    decode = partial(
        decode_frames,
        raw_frames,
        limits.max_image_pixels,
        limits.max_frames_per_request,
        max_request_pixels=limits.max_request_pixels,
        fit=service.fit_frame,
    )
    frames = decode() if is_raw_block(raw_frames) else await service.in_decode_pool(decode)
    decoded_at = time.perf_counter()
    outcome = await service.embeddings(frames)
    timings = {"decode": round((decoded_at - started) * 1000, 3), **outcome.timings_ms}
    model = service.model
    return reply(
        request,
        partial(embeddings_payload, outcome.embeddings, model, timings, binary=False),
        partial(embeddings_payload, outcome.embeddings, model, timings, binary=True),
        model,
    )
