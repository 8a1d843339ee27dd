"""POST /v1/visualize: one frame + target → PNG with the confidence map and reward drawn on it."""

from __future__ import annotations

import numpy as np
from fastapi import APIRouter, Request, Response

from ...overlay import encode_png, render_overlay
from ..codecs import decode_frames
from ..convert import model_headers, reward_options
from ..deps import ServiceDep, SettingsDep, parse_json
from ..errors import ERROR_RESPONSES
from ..schemas import VisualizeRequest
from .common import json_request_body, rewards_json_values

router = APIRouter(tags=["rewards"])

WARNINGS_HEADER = "X-Reward-Warnings"


@router.post(
    "/v1/visualize",
    operation_id="visualize",
    summary="The frame with its confidence map overlaid and the reward written on it (PNG)",
    response_class=Response,
    responses={
        200: {
            "content": {"image/png": {}},
            "description": "overlay image, 2x the model's view of the frame "
            "(input_size of /v1/model)",
            "headers": {
                WARNINGS_HEADER: {
                    "description": "set when the frame's aspect ratio differs from the model "
                    "input's (it was stretched): the warning /v1/rewards puts in `warnings`",
                    "schema": {"type": "string"},
                }
            },
        },
        **ERROR_RESPONSES,
    },
    openapi_extra=json_request_body("VisualizeRequest"),
)
async def visualize(request: Request, service: ServiceDep, settings: SettingsDep) -> Response:
    # Parsed here, not by FastAPI: the body is bounded before parsing and a big one parses in a
    # thread (FastAPI would parse any body on the event loop first).
    body = await parse_json(
        service, VisualizeRequest, await request.body(), max_values=rewards_json_values(1)
    )
    limits = service.limits
    # The frame is resized to the model input as it is decoded, so the overlay is drawn on what
    # the model saw and its size is bounded whatever size the request declares.
    sizes: list[tuple[int, int]] = []

    def fit(frame: np.ndarray) -> np.ndarray:
        sizes.append((frame.shape[0], frame.shape[1]))
        return service.fit_frame(frame)

    frames = await service.in_decode_pool(
        decode_frames,
        [body.frame.model_dump()],
        limits.max_image_pixels,
        1,
        max_request_pixels=limits.max_request_pixels,
        max_jpeg_scans=limits.max_jpeg_scans,
        fit=fit,
    )
    warnings = service.stretch_warnings(sizes)
    outcome = await service.rewards(
        frames,
        targets=body.target,
        instructions=body.instruction,
        options=reward_options(body.options),
    )
    result = outcome.result
    image = await service.in_decode_pool(
        render_overlay,
        frames[0],
        result.maps[0],
        target=result.targets[0],
        reward=float(result.rewards[0]),
        synthetic=result.synthetic,
        map_scale=body.scale,
    )
    headers = model_headers(service.model)
    if warnings:  # a PNG has no JSON body to carry them; header values are ASCII
        headers[WARNINGS_HEADER] = "; ".join(warnings).replace("×", "x")
    return Response(encode_png(image), media_type="image/png", headers=headers)
