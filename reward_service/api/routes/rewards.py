"""POST /v1/rewards: frames + instruction/target → focal rewards and confidence maps."""

from __future__ import annotations

import time
from functools import partial
from typing import cast

from fastapi import APIRouter, Request, Response

from ..convert import reply, reward_options, rewards_json, rewards_msgpack, rewards_values
from ..deps import ServiceDep, SettingsDep
from ..errors import ERROR_RESPONSES
from ..schemas import RewardsRequest, RewardsResponse, RewardsTask
from .common import json_request_body, read_frames_request

router = APIRouter(tags=["rewards"])

MSGPACK_NOTE = (
    "msgpack map with the same fields as the JSON form; frames as "
    '{"data": <N*H*W*3 raw RGB bytes>, "shape": [N, H, W, 3]} or a list of '
    '{"raw": <bytes>, "shape": [H, W, 3]} / {"png": <bytes>} / {"jpeg": <bytes>}. '
    "With Accept: application/msgpack the response carries rewards/maps/embeddings as "
    "little-endian float32 byte blocks with their shapes; top_words as a list, per frame, of "
    '{"words": [...], "indices": <uint16 block [rows, cols, k]>, '
    '"probs": <float32 block [rows, cols, k]>}.'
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
    parsed, frames, decoded_at, warnings = await read_frames_request(
        request, service, settings, RewardsRequest, RewardsTask
    )
    task = cast(RewardsTask, parsed)  # RewardsRequest is a RewardsTask with its frames
    outcome = await service.rewards(
        frames,
        targets=task.target if task.target is not None else task.targets,
        instructions=task.instruction if task.instruction is not None else task.instructions,
        options=reward_options(task.options),
        return_embeddings=task.options.return_embeddings,
        top_words=task.options.top_words,
    )
    timings = {"decode": round((decoded_at - started) * 1000, 3), **outcome.timings_ms}
    model = service.model
    return await reply(
        request,
        partial(rewards_json, outcome.result, task, model, timings),
        partial(rewards_msgpack, outcome.result, task, model, timings),
        model,
        service=service,
        values=rewards_values(outcome.result, task),
        warnings=warnings,
    )
