"""POST /v1/mineclip-rewards: the MineCLIP video reward baseline from windows of CLS embeddings."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse

from ...errors import InvalidInputError, PayloadTooLargeError
from ..codecs import (
    MEDIA_MSGPACK,
    float32_block,
    pack_msgpack,
    wants_msgpack,
)
from ..deps import ServiceDep, SettingsDep, parse_json, parse_msgpack, validate
from ..errors import ERROR_RESPONSES
from ..schemas import (
    MAX_WINDOWS,
    MineclipRewardsRequest,
    MineclipRewardsResponse,
    MineclipRewardsTask,
)
from .common import (
    body_format,
    json_request_body,
    mineclip_json_values,
    model_headers,
    model_summary,
    msgpack_limits,
    synthetic_warning,
)

router = APIRouter(tags=["rewards"])


MSGPACK_NOTE = (
    'msgpack map: {"embeddings": {"data": <B*T*E little-endian float32 bytes>, '
    '"shape": [B, T, E]}, "prompt": str, "negative_prompts": [str] | null}'
)


def _embeddings_block(value: Any) -> np.ndarray:
    if not isinstance(value, dict) or not isinstance(value.get("data"), bytes):
        raise InvalidInputError('embeddings must be {"data": <float32 bytes>, "shape": [B, T, E]}')
    shape = value.get("shape")
    if (
        not isinstance(shape, list)
        or len(shape) != 3
        or not all(isinstance(s, int) and not isinstance(s, bool) for s in shape)
    ):
        raise InvalidInputError("embeddings.shape must be [B, T, E]")
    if any(s < 1 for s in shape):
        raise InvalidInputError(f"embeddings.shape {shape} has an empty dimension")
    if shape[0] > MAX_WINDOWS:
        raise PayloadTooLargeError(
            f"{shape[0]} windows in one request; at most {MAX_WINDOWS} are allowed",
            details={"windows": shape[0], "max": MAX_WINDOWS},
        )
    data = value["data"]
    expected = math.prod(shape) * 4  # exact: np.prod wraps around at 2**63
    if len(data) != expected:
        raise InvalidInputError(f"embeddings: {len(data)} bytes for shape {shape} ({expected})")
    return np.frombuffer(data, dtype="<f4").reshape(shape)


@router.post(
    "/v1/mineclip-rewards",
    operation_id="mineclip_rewards",
    summary="MineCLIP video reward (COPL's baseline) from windows of frame embeddings",
    response_model=MineclipRewardsResponse,
    responses=ERROR_RESPONSES,
    openapi_extra=json_request_body("MineclipRewardsRequest", MSGPACK_NOTE),
)
async def mineclip_rewards(
    request: Request, service: ServiceDep, settings: SettingsDep
) -> Response:
    fmt = body_format(request)
    body = await request.body()  # size and media type already checked by the RequestGuard
    if fmt == "msgpack":
        payload = await parse_msgpack(body, msgpack_limits(settings.limits))
        embeddings = _embeddings_block(payload.pop("embeddings", None))
        parsed: MineclipRewardsTask = validate(MineclipRewardsTask, payload)
    else:
        values = mineclip_json_values(service.engine.info.embed_dim, MAX_WINDOWS)
        request_json = await parse_json(MineclipRewardsRequest, body, max_values=values)
        lengths = {len(window) for window in request_json.embeddings}
        widths = {len(row) for window in request_json.embeddings for row in window}
        if len(lengths) != 1 or len(widths) != 1:
            raise InvalidInputError("every window must have the same T and every row the same E")
        embeddings = np.asarray(request_json.embeddings, dtype=np.float32)
        parsed = request_json
    rewards = await service.mineclip_rewards(embeddings, parsed.prompt, parsed.negative_prompts)
    if not np.isfinite(rewards).all():  # finite but huge inputs overflow float32 in the model
        raise InvalidInputError("embeddings are out of range: the reward is not finite")
    engine = service.engine
    headers = model_headers(engine)
    if wants_msgpack(request.headers.get("accept")):
        payload_out = {
            "rewards": {"data": float32_block(rewards), "shape": [len(rewards)], "dtype": "<f4"},
            "model": model_summary(engine),
            "warning": synthetic_warning(engine),
        }
        return Response(pack_msgpack(payload_out), media_type=MEDIA_MSGPACK, headers=headers)
    content = {
        "rewards": [float(r) for r in rewards],
        "model": model_summary(engine),
        "warning": synthetic_warning(engine),
    }
    return JSONResponse(content, headers=headers)
