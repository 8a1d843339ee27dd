"""POST /v1/rewards: frames + instruction/target → focal rewards and confidence maps."""

from __future__ import annotations

import time
from collections.abc import Callable
from functools import partial
from typing import Any, cast

from fastapi import APIRouter, Request, Response

from ...serving.service import RewardService
from ..convert import HANDLE, WireForm, reply, reward_options, rewards_payload, rewards_values
from ..deps import ServiceDep, SettingsDep, validate
from ..errors import ERROR_RESPONSES
from ..schemas import RewardsRequest, RewardsResponse, RewardsTask
from .common import array_block, decode_request_frames, json_request_body, read_frames_request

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
    payload, values = await scored(service, task, frames, decoded_at - started, warnings)
    return await reply(request, payload, service.model, service=service, values=values)


async def rewards_by_handle(
    service: RewardService, frames: Any, task: dict[str, Any], options: dict[str, Any] | None
) -> dict[str, Any]:
    """``RewardDeployment.rewards`` (``reward_service.ray``): the route's path for a uint8
    array [N, H, W, 3] and the task's fields, answered in the handle's form."""
    started = time.perf_counter()
    parsed = validate(RewardsTask, {**task, "options": options or {}})
    decoded, decoded_at, warnings = await decode_request_frames(service, array_block(frames))
    payload, _ = await scored(service, parsed, decoded, decoded_at - started, warnings)
    return payload(HANDLE)


async def scored(
    service: RewardService, task: RewardsTask, frames: Any, decode_s: float, warnings: list[str]
) -> tuple[Callable[[WireForm], dict[str, Any]], int]:
    """Score the decoded frames of a validated task → (its reply, in whichever form; how many
    numbers it carries)."""
    outcome = await service.rewards(
        frames,
        targets=task.target if task.target is not None else task.targets,
        instructions=task.instruction if task.instruction is not None else task.instructions,
        options=reward_options(task.options),
        return_embeddings=task.options.return_embeddings,
        top_words=task.options.top_words,
    )
    timings = {"decode": round(decode_s * 1000, 3), **outcome.timings_ms}
    payload = partial(
        rewards_payload,
        outcome.result,
        task.options.return_maps,
        service.model,
        timings,
        warnings,
    )
    return payload, rewards_values(outcome.result, task.options.return_maps)
