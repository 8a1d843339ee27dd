"""Domain results → wire responses, and wire options → domain options: the one place that does.

Every scoring response says which weights produced it (``model``), warns when they are synthetic
(``warning``) and carries the ``X-Reward-Weights`` header, so even a proxy log shows untrained
weights. JSON carries arrays as nested lists; msgpack as float32 blocks
(:func:`~reward_service.api.codecs.float32_field`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict
from typing import Any

import numpy as np
from fastapi import Request, Response
from fastapi.responses import JSONResponse

from ..engine import ModelInfo, RewardResult, TopWords
from ..options import REWARD_OPTION_NAMES, RewardOptions
from ..serving.service import ServiceInfo
from ..targets import Resolution
from .codecs import MEDIA_MSGPACK, float32_field, pack_msgpack, uint16_field, wants_msgpack
from .schemas import (
    SYNTHETIC_WARNING,
    ModelInfoResponse,
    RequestLimitsModel,
    RewardOptionsModel,
    RewardsTask,
    TargetsResponse,
)


def reward_options(options: RewardOptionsModel) -> RewardOptions:
    """Wire options → the domain's validated options, field by field by the domain's names
    (lists become the tuples the frozen options hold)."""
    values: dict[str, Any] = {}
    for name in REWARD_OPTION_NAMES:
        value = getattr(options, name)
        values[name] = tuple(value) if isinstance(value, list) else value
    return RewardOptions(**values)


def model_stamp(model: ModelInfo) -> dict[str, Any]:
    """The ``model`` field of every scoring response (schema ``ModelStamp``)."""
    return {
        "name": model.name,
        "fingerprint": model.fingerprint,
        "weights": model.weights,
        "synthetic": model.synthetic,
    }


def synthetic_warning(model: ModelInfo) -> str | None:
    return SYNTHETIC_WARNING if model.synthetic else None


def model_headers(model: ModelInfo) -> dict[str, str]:
    """Headers on every model response, so even a proxy log shows untrained weights."""
    return {"X-Reward-Weights": model.weights}


def top_words_json(top: TopWords) -> dict[str, Any]:
    """One frame's ``TopWordsModel``: its words, [rows][cols][k] indices and probabilities."""
    return {"words": list(top.words), "indices": top.indices.tolist(), "probs": top.probs.tolist()}


def top_words_msgpack(top: TopWords) -> dict[str, Any]:
    """One frame's top words with its indices and probabilities as blocks (uint16, float32)."""
    return {
        "words": list(top.words),
        "indices": uint16_field(top.indices),
        "probs": float32_field(top.probs),
    }


def rewards_json(
    result: RewardResult, task: RewardsTask, model: ModelInfo, timings: dict[str, float]
) -> dict[str, Any]:
    """``RewardsResponse`` as JSON: one entry per frame, in frame order."""
    maps = result.maps.tolist() if task.options.return_maps else None
    embeddings = result.embeddings.tolist() if result.embeddings is not None else None
    top = result.top_words
    results = [
        {
            "reward": float(result.rewards[i]),
            "target": result.targets[i],
            "map": maps[i] if maps is not None else None,
            "embedding": embeddings[i] if embeddings is not None else None,
            "top_words": top_words_json(top[i]) if top is not None else None,
        }
        for i in range(len(result.targets))
    ]
    return {
        "results": results,
        "model": model_stamp(model),
        "warning": synthetic_warning(model),
        "timings_ms": timings,
    }


def rewards_msgpack(
    result: RewardResult, task: RewardsTask, model: ModelInfo, timings: dict[str, float]
) -> dict[str, Any]:
    """The msgpack rewards response: columns as float32 blocks with their shapes (top words
    per frame: each frame's k may differ when its vocabulary has fewer than k words)."""
    top = result.top_words
    return {
        "rewards": float32_field(result.rewards),
        "maps": float32_field(result.maps) if task.options.return_maps else None,
        "embeddings": float32_field(result.embeddings),
        "top_words": [top_words_msgpack(t) for t in top] if top is not None else None,
        "targets": result.targets,
        "model": model_stamp(model),
        "warning": synthetic_warning(model),
        "timings_ms": timings,
    }


def embeddings_payload(
    embeddings: np.ndarray, model: ModelInfo, timings: dict[str, float], *, binary: bool
) -> dict[str, Any]:
    """``EmbeddingsResponse``: [N, E] as nested lists (JSON) or one float32 block (msgpack)."""
    return {
        "embeddings": float32_field(embeddings) if binary else embeddings.tolist(),
        "model": model_stamp(model),
        "warning": synthetic_warning(model),
        "timings_ms": timings,
    }


def mineclip_rewards_payload(
    rewards: np.ndarray, model: ModelInfo, *, binary: bool
) -> dict[str, Any]:
    """``MineclipRewardsResponse``: the rewards as a list (JSON) or a float32 block (msgpack)."""
    return {
        "rewards": float32_field(rewards) if binary else [float(r) for r in rewards],
        "model": model_stamp(model),
        "warning": synthetic_warning(model),
    }


def model_info_response(info: ServiceInfo) -> ModelInfoResponse:
    """``GET /v1/model`` from the service's description."""
    fields = asdict(info.model)
    fields["grid"] = list(fields["grid"])
    pad = info.pad_embedding.tolist() if info.pad_embedding is not None else None
    return ModelInfoResponse(
        **fields,
        warning=synthetic_warning(info.model),
        ready=info.ready,
        pad_embedding=pad,
        limits=RequestLimitsModel.model_validate(info.limits, from_attributes=True),
    )


def targets_response(resolution: Resolution) -> TargetsResponse:
    return TargetsResponse(
        target=resolution.target,
        object_centric=resolution.object_centric,
        source=resolution.source,
        resolver=resolution.resolver,
    )


def reply(
    request: Request,
    json_payload: Callable[[], dict[str, Any]],
    msgpack_payload: Callable[[], dict[str, Any]],
    model: ModelInfo,
    *,
    warnings: list[str] | None = None,
) -> Response:
    """Answer in the format the caller's ``Accept`` asks for, with the model headers.

    ``json_payload`` / ``msgpack_payload`` are called with no arguments; only the chosen one
    is built. ``warnings`` (responses about frames: ``[]`` when there is nothing to say) is the
    payload's ``warnings`` field in both formats.
    """
    headers = model_headers(model)
    binary = wants_msgpack(request.headers.get("accept"))
    payload = msgpack_payload() if binary else json_payload()
    if warnings is not None:
        payload["warnings"] = warnings
    if binary:
        return Response(pack_msgpack(payload), media_type=MEDIA_MSGPACK, headers=headers)
    return JSONResponse(payload, headers=headers)
