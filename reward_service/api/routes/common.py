"""Small helpers the routes share: the body format, OpenAPI request bodies and body bounds."""

from __future__ import annotations

import time
from functools import partial
from typing import Any, TypeVar

import numpy as np
from fastapi import Request
from pydantic import BaseModel

from ...config import RequestLimits, Settings
from ...errors import InvalidInputError
from ...options import (
    MAX_EXTRA_WORDS,
    MAX_FRAMES_CEILING,
    MAX_NEGATIVE_PROMPTS,
    MAX_VOCABULARY_WORDS,
    MAX_WINDOW_FRAMES,
)
from ...serving.service import RewardService
from ..codecs import (
    MEDIA_JSON,
    MSGPACK_ALIASES,
    MsgpackLimits,
    decode_frames,
    is_raw_block,
    media_type,
)
from ..deps import parse_json, parse_msgpack, validate


def body_format(request: Request) -> str:
    """``"msgpack"`` or ``"json"`` from Content-Type (the RequestGuard has refused the rest)."""
    ctype = media_type(request.headers.get("content-type"))
    return "msgpack" if ctype in MSGPACK_ALIASES else "json"


def json_request_body(schema_name: str, msgpack_note: str | None = None) -> dict[str, Any]:
    """OpenAPI requestBody for routes that parse their bodies themselves (JSON, and msgpack
    when ``msgpack_note`` describes it)."""
    content: dict[str, Any] = {
        MEDIA_JSON: {"schema": {"$ref": f"#/components/schemas/{schema_name}"}}
    }
    if msgpack_note is not None:
        content["application/msgpack"] = {
            "schema": {"type": "string", "format": "binary", "description": msgpack_note}
        }
    return {"requestBody": {"required": True, "content": content}}


# Any JSON body may hold this many values: parsing them costs little, and a body that breaks the
# schema's list bounds by a few items is then answered by the schema's own 422 naming the field.
MIN_JSON_VALUES = 4096


def msgpack_limits(limits: RequestLimits, task: type[BaseModel], *blocks: str) -> MsgpackLimits:
    """The longest list any request may hold (the schemas' ceiling: past the configured frame
    limit the answer is a 413 naming it), the widest map (a request's fields), the largest
    string or byte block (the body itself), the objects of the whole body (what a rewards body
    of the most frames holds, as for JSON) and its top-level fields (``task``'s and the
    ``blocks`` taken out before it validates)."""
    return MsgpackLimits(
        max_array_len=max(MAX_FRAMES_CEILING, MAX_VOCABULARY_WORDS),
        max_map_len=32,
        max_str_len=limits.max_body_bytes,
        max_bin_len=limits.max_body_bytes,
        max_objects=rewards_json_values(),
        keys=frozenset(task.model_fields) | frozenset(blocks),
    )


def rewards_json_values(frames: int = MAX_FRAMES_CEILING) -> int:
    """Values a JSON rewards (or visualize) body of ``frames`` frames may hold: a few per frame
    (a raw frame's shape has three), one target or instruction per frame, the vocabulary, extra
    words and options."""
    per_frame = 16
    return max(MIN_JSON_VALUES, per_frame * frames + MAX_VOCABULARY_WORDS + MAX_EXTRA_WORDS + 64)


def mineclip_json_values(embed_dim: int, max_windows: int) -> int:
    """Values a JSON video-reward body may hold: full windows of embeddings and the prompts."""
    return max(MIN_JSON_VALUES, max_windows * MAX_WINDOW_FRAMES * embed_dim + MAX_NEGATIVE_PROMPTS)


# A targets body is one instruction: the floor is far more than it needs.
TARGETS_JSON_VALUES = MIN_JSON_VALUES


TaskT = TypeVar("TaskT", bound=BaseModel)


async def read_frames_request(
    request: Request,
    service: RewardService,
    settings: Settings,
    json_model: type[TaskT],
    msgpack_task: type[BaseModel],
) -> tuple[TaskT | BaseModel, Any, float, list[str]]:
    """A frames-carrying body (``/v1/rewards``, ``/v1/embeddings``) → (its other fields
    validated, the decoded frames, when decoding ended, the response's ``warnings``), within
    the request limits. The warnings name frames whose aspect ratio the resize to the model
    input changes (their sizes are known only here: frames are resized as they are decoded).

    The JSON form validates as ``json_model`` (frames included); the msgpack form carries its
    frames as bytes, so they are taken out before the rest validates as ``msgpack_task``.
    """
    body = await request.body()  # size and media type already checked by the RequestGuard
    limits = service.limits
    task: TaskT | BaseModel
    if body_format(request) == "msgpack":
        payload = await parse_msgpack(service, body, msgpack_limits(limits, msgpack_task, "frames"))
        raw_frames = payload.pop("frames", None)
        task = validate(msgpack_task, payload)
    else:
        parsed = await parse_json(service, json_model, body, max_values=rewards_json_values())
        raw_frames = [frame.model_dump() for frame in parsed.frames]  # type: ignore[attr-defined]
        task = parsed
    frames, decoded_at, warnings = await decode_request_frames(service, raw_frames)
    return task, frames, decoded_at, warnings


async def decode_request_frames(
    service: RewardService, raw_frames: Any
) -> tuple[Any, float, list[str]]:
    """A request's ``frames`` value (msgpack block or list, JSON frame dicts, a handle's
    :func:`array_block`) → (the frames decoded within the request limits, each fitted to the
    model input as it is decoded; when decoding ended; the response's ``warnings``). The HTTP
    routes and the Ray handle calls decode with this one function."""
    limits = service.limits
    sizes: list[tuple[int, int]] = []

    def fit(frame: np.ndarray) -> np.ndarray:  # each decoded frame, in order, on one thread
        sizes.append((frame.shape[0], frame.shape[1]))
        return service.fit_frame(frame)

    decode = partial(
        decode_frames,
        raw_frames,
        limits.max_image_pixels,
        limits.max_frames_per_request,
        max_request_pixels=limits.max_request_pixels,
        max_jpeg_scans=limits.max_jpeg_scans,
        fit=fit,
    )
    # A raw msgpack block decodes to a view of the body: inline is cheaper than a thread hop.
    # Images (PNG/JPEG, base64) decode on the decoding threads; the event loop keeps serving.
    frames = decode() if is_raw_block(raw_frames) else await service.in_decode_pool(decode)
    decoded_at = time.perf_counter()
    if isinstance(frames, np.ndarray):  # one raw block: every frame has its size
        sizes = [(frames.shape[1], frames.shape[2])] * frames.shape[0]
    return frames, decoded_at, service.stretch_warnings(sizes)


def array_block(frames: Any) -> dict[str, Any]:
    """A handle call's frames (a uint8 numpy array [N, H, W, 3], through Ray's object store)
    as the raw block a msgpack body carries, so they pass the same checks."""
    if not isinstance(frames, np.ndarray) or frames.dtype != np.uint8:
        kind = frames.dtype if isinstance(frames, np.ndarray) else type(frames).__name__
        raise InvalidInputError(f"frames must be a uint8 numpy array [N, H, W, 3], got {kind}")
    return {"data": np.ascontiguousarray(frames).tobytes(), "shape": list(frames.shape)}
