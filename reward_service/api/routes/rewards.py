"""POST /v1/rewards: frames + instruction/target → focal rewards and confidence maps."""

from __future__ import annotations

import time
from functools import partial

from fastapi import APIRouter, Request, Response

from ..codecs import decode_frames, is_raw_block
from ..convert import reply, reward_options, rewards_json, rewards_msgpack
from ..deps import ServiceDep, SettingsDep, parse_json, parse_msgpack, validate
from ..errors import ERROR_RESPONSES
from ..schemas import RewardsRequest, RewardsResponse, RewardsTask
from .common import body_format, json_request_body, msgpack_limits, rewards_json_values

router = APIRouter(tags=["rewards"])

MSGPACK_NOTE = (
    "msgpack map with the same fields as the JSON form; frames as "
    '{"data": <N*H*W*3 raw RGB bytes>, "shape": [N, H, W, 3]} or a list of '
    '{"raw": <bytes>, "shape": [H, W, 3]} / {"png": <bytes>} / {"jpeg": <bytes>}. '
    "With Accept: application/msgpack the response carries rewards/maps/embeddings as "
    "little-endian float32 byte blocks with their shapes."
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
    body = await request.body()  # size and media type already checked by the RequestGuard
    limits = settings.limits
    if body_format(request) == "msgpack":
        payload = await parse_msgpack(service, body, msgpack_limits(limits))
        raw_frames = payload.pop("frames", None)
        task: RewardsTask = validate(RewardsTask, payload)
    else:
        parsed = await parse_json(service, RewardsRequest, body, max_values=rewards_json_values())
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
        options=reward_options(task.options),
        return_embeddings=task.options.return_embeddings,
    )
    timings = {"decode": round((decoded_at - started) * 1000, 3), **outcome.timings_ms}
    model = service.model
    return reply(
        request,
        partial(rewards_json, outcome.result, task, model, timings),
        partial(rewards_msgpack, outcome.result, task, model, timings),
        model,
    )
