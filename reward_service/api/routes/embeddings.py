"""POST /v1/embeddings: frames → their CLS image embeddings (the MineCLIP video reward's input).

The frames travel as in ``/v1/rewards`` (JSON: base64 PNG/JPEG/raw; msgpack: one raw block or
a list) and go through the same decoding, limits and batcher; no target and no vocabulary are
involved, so a client keeping a video window needs no stand-in target to get them.
"""

from __future__ import annotations

import time
from functools import partial

from fastapi import APIRouter, Request, Response

from ..convert import embeddings_payload, reply
from ..deps import ServiceDep, SettingsDep
from ..errors import ERROR_RESPONSES
from ..schemas import EmbeddingsRequest, EmbeddingsResponse, EmbeddingsTask
from .common import json_request_body, read_frames_request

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
    outcome = await service.embeddings(frames)
    timings = {"decode": round((decoded_at - started) * 1000, 3), **outcome.timings_ms}
    model = service.model
    return await reply(
        request,
        partial(embeddings_payload, outcome.embeddings, model, timings, binary=False),
        partial(embeddings_payload, outcome.embeddings, model, timings, binary=True),
        model,
        service=service,
        values=outcome.embeddings.size,
        warnings=warnings,
    )
