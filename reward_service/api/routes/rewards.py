"""POST /v1/rewards: frames + instruction/target → focal rewards and confidence maps."""

from __future__ import annotations

import time
from functools import partial
from typing import Any

import numpy as np
from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse

from ...engine import RewardOptions, RewardResult
from ..codecs import (
    MEDIA_MSGPACK,
    decode_frames,
    float32_block,
    is_raw_block,
    pack_msgpack,
    wants_msgpack,
)
from ..deps import ServiceDep, SettingsDep, parse_json, parse_msgpack, validate
from ..errors import ERROR_RESPONSES
from ..schemas import RewardOptionsModel, RewardsRequest, RewardsResponse, RewardsTask
from .common import (
    body_format,
    json_request_body,
    model_headers,
    model_summary,
    msgpack_limits,
    rewards_json_values,
    synthetic_warning,
)

router = APIRouter(tags=["rewards"])

MSGPACK_NOTE = (
    "msgpack map with the same fields as the JSON form; frames as "
    '{"data": <N*H*W*3 raw RGB bytes>, "shape": [N, H, W, 3]} or a list of '
    '{"raw": <bytes>, "shape": [H, W, 3]} / {"png": <bytes>} / {"jpeg": <bytes>}. '
    "With Accept: application/msgpack the response carries rewards/maps/embeddings as "
    "little-endian float32 byte blocks with their shapes."
)


def engine_options(opts: RewardOptionsModel) -> RewardOptions:
    """Wire options → the engine's validated options."""
    return RewardOptions(
        kernel=opts.kernel,
        argmax_mask=opts.argmax_mask,
        binarize=opts.binarize,
        denoise=opts.denoise,
        vocabulary=tuple(opts.vocabulary) if opts.vocabulary is not None else None,
        extra_words=tuple(opts.extra_words),
    )


@router.post(
    "/v1/rewards",
    operation_id="rewards",
    summary="Focal rewards and confidence maps for a batch of frames",
    response_model=RewardsResponse,
    responses=ERROR_RESPONSES,
    openapi_extra=json_request_body("RewardsRequest", MSGPACK_NOTE),
)
async def rewards(request: Request, service: ServiceDep, settings: SettingsDep) -> Response:
    started = time.perf_counter()
    fmt = body_format(request)
    body = await request.body()  # size and media type already checked by the RequestGuard
    limits = settings.limits
    if fmt == "msgpack":
        payload = await parse_msgpack(body, msgpack_limits(limits))
        raw_frames = payload.pop("frames", None)
        task: RewardsTask = validate(RewardsTask, payload)
    else:
        parsed = await parse_json(RewardsRequest, body, max_values=rewards_json_values())
        raw_frames = [frame.model_dump() for frame in parsed.frames]
        task = parsed
    decode = partial(
        decode_frames,
        raw_frames,
        limits.max_image_pixels,
        limits.max_frames_per_request,
        max_request_pixels=limits.max_request_pixels,
        fit=service.fit_frame,
    )
    # A raw msgpack block decodes to a view of the body: inline is cheaper than a thread hop.
    # Images (PNG/JPEG, base64) decode on the decoding threads; the event loop keeps serving.
    frames = decode() if is_raw_block(raw_frames) else await service.in_decode_pool(decode)
    decoded_at = time.perf_counter()
    outcome = await service.rewards(
        frames,
        targets=task.target if task.target is not None else task.targets,
        instructions=task.instruction if task.instruction is not None else task.instructions,
        options=engine_options(task.options),
        return_embeddings=task.options.return_embeddings,
    )
    timings = {"decode": round((decoded_at - started) * 1000, 3), **outcome.timings_ms}
    engine = service.engine
    headers = model_headers(engine)
    if wants_msgpack(request.headers.get("accept")):
        content = pack_msgpack(msgpack_result(outcome.result, task, engine, timings))
        return Response(content, media_type=MEDIA_MSGPACK, headers=headers)
    return JSONResponse(json_result(outcome.result, task, engine, timings), headers=headers)


def json_result(
    result: RewardResult, task: RewardsTask, engine: Any, timings: dict[str, float]
) -> dict[str, Any]:
    maps = result.maps.tolist() if task.options.return_maps else None
    embeddings = result.embeddings.tolist() if result.embeddings is not None else None
    results = [
        {
            "reward": float(result.rewards[i]),
            "target": result.targets[i],
            "map": maps[i] if maps is not None else None,
            "embedding": embeddings[i] if embeddings is not None else None,
        }
        for i in range(len(result.targets))
    ]
    return {
        "results": results,
        "model": model_summary(engine),
        "warning": synthetic_warning(engine),
        "timings_ms": timings,
    }


def msgpack_result(
    result: RewardResult, task: RewardsTask, engine: Any, timings: dict[str, float]
) -> dict[str, Any]:
    def block(array: np.ndarray | None) -> dict[str, Any] | None:
        if array is None:
            return None
        return {"data": float32_block(array), "shape": list(array.shape), "dtype": "<f4"}

    return {
        "rewards": block(result.rewards),
        "maps": block(result.maps) if task.options.return_maps else None,
        "embeddings": block(result.embeddings),
        "targets": result.targets,
        "model": model_summary(engine),
        "warning": synthetic_warning(engine),
        "timings_ms": timings,
    }
