"""Domain results → wire responses, and wire options → domain options: the one place that does.

Every scoring response says which weights produced it (``model``), warns when they are synthetic
(``warning``) and carries the ``X-Reward-Weights`` header, so even a proxy log shows untrained
weights. One function per response builds it for every transport, in a :class:`WireForm`:
JSON carries arrays as nested lists (per frame), msgpack as float32 blocks
(:func:`~reward_service.api.codecs.float32_field`), a Ray handle's reply
(``reward_service.ray``) as numpy arrays; the fields are the same in all three.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from functools import partial
from typing import Any

import numpy as np
from fastapi import Request, Response

from ..engine import ModelInfo, RewardResult, TopWords
from ..options import JSON_OFF_LOOP_VALUES, REWARD_OPTION_NAMES, RewardOptions
from ..serving.service import RewardService, ServiceInfo
from ..targets import Resolution
from .codecs import (
    MEDIA_JSON,
    MEDIA_MSGPACK,
    dump_json,
    float32_field,
    pack_msgpack,
    uint16_field,
    wants_msgpack,
)
from .schemas import (
    SYNTHETIC_WARNING,
    ModelInfoResponse,
    RequestLimitsModel,
    RewardOptionsModel,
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


@dataclass(frozen=True)
class WireForm:
    """How one transport carries a reply's arrays: the conversions below build every transport's
    reply with one function per response, so a field cannot reach one transport and miss another.

    Attributes:
        name: ``json``, ``msgpack`` or ``handle`` (a Ray handle's reply).
        floats: a float array → its wire value (nested lists, a float32 block, a float32 array).
        indices: small int indices → theirs (nested lists, a uint16 block, a uint16 array).
        per_frame: results as one object per frame (JSON's ``results``) instead of columns.
    """

    name: str
    floats: Callable[[np.ndarray], Any]
    indices: Callable[[np.ndarray], Any]
    per_frame: bool = False


def _lists(array: np.ndarray) -> Any:
    return array.tolist()


JSON = WireForm("json", _lists, _lists, per_frame=True)
MSGPACK = WireForm("msgpack", float32_field, uint16_field)
# Through Ray's object store numpy arrays travel as they are: no bytes, no lists.
HANDLE = WireForm(
    "handle", partial(np.asarray, dtype=np.float32), partial(np.asarray, dtype=np.uint16)
)

# JSON's per-frame field of each column, in the order a ``results`` entry lists them.
FRAME_FIELDS = {
    "rewards": "reward",
    "targets": "target",
    "maps": "map",
    "embeddings": "embedding",
    "top_words": "top_words",
}


def top_words_payload(top: TopWords, form: WireForm) -> dict[str, Any]:
    """One frame's ``TopWordsModel``: its words, [rows][cols][k] indices and probabilities."""
    return {
        "words": list(top.words),
        "indices": form.indices(top.indices),
        "probs": form.floats(top.probs),
    }


def stamped(
    body: dict[str, Any],
    model: ModelInfo,
    timings: dict[str, float] | None = None,
    warnings: list[str] | None = None,
) -> dict[str, Any]:
    """``body`` with the fields of every model response: ``model``, ``warning``, and
    ``timings_ms`` / ``warnings`` where the response has them (frames: ``[]`` when there is
    nothing to say)."""
    payload = {**body, "model": model_stamp(model), "warning": synthetic_warning(model)}
    if timings is not None:
        payload["timings_ms"] = timings
    if warnings is not None:
        payload["warnings"] = warnings
    return payload


def rewards_payload(
    result: RewardResult,
    return_maps: bool,
    model: ModelInfo,
    timings: dict[str, float],
    warnings: list[str],
    form: WireForm,
) -> dict[str, Any]:
    """``RewardsResponse``: columns in frame order (msgpack, handle; top words per frame: each
    frame's k may differ when its vocabulary has fewer than k words), or one ``results`` entry
    per frame (JSON)."""
    top = result.top_words
    columns: dict[str, Any] = {
        "rewards": form.floats(result.rewards),
        "maps": form.floats(result.maps) if return_maps else None,
        "embeddings": form.floats(result.embeddings) if result.embeddings is not None else None,
        "top_words": [top_words_payload(t, form) for t in top] if top is not None else None,
        "targets": list(result.targets),
    }
    if not form.per_frame:
        return stamped(columns, model, timings, warnings)
    results = [
        {
            field: columns[name][i] if columns[name] is not None else None
            for name, field in FRAME_FIELDS.items()
        }
        for i in range(len(result.targets))
    ]
    return stamped({"results": results}, model, timings, warnings)


def embeddings_payload(
    embeddings: np.ndarray,
    model: ModelInfo,
    timings: dict[str, float],
    warnings: list[str],
    form: WireForm,
) -> dict[str, Any]:
    """``EmbeddingsResponse``: [N, E] as the form carries floats."""
    return stamped({"embeddings": form.floats(embeddings)}, model, timings, warnings)


def mineclip_rewards_payload(
    rewards: np.ndarray, model: ModelInfo, form: WireForm
) -> dict[str, Any]:
    """``MineclipRewardsResponse``: the rewards [B] as the form carries floats."""
    return stamped({"rewards": form.floats(rewards)}, model)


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


def rewards_values(result: RewardResult, return_maps: bool) -> int:
    """How many numbers the rewards answer carries (its size, before it is built)."""
    values = result.rewards.size
    if return_maps:
        values += result.maps.size
    if result.embeddings is not None:
        values += result.embeddings.size
    for top in result.top_words or ():
        values += top.indices.size + top.probs.size
    return values


def _json_body(payload: Callable[[WireForm], dict[str, Any]]) -> bytes:
    return dump_json(payload(JSON))


async def reply(
    request: Request,
    payload: Callable[[WireForm], dict[str, Any]],
    model: ModelInfo,
    *,
    service: RewardService,
    values: int = 0,
) -> Response:
    """Answer in the format the caller's ``Accept`` asks for, with the model headers.

    ``payload`` (one of the conversions above, its other arguments bound) is built once, in
    the chosen form. A JSON answer of ``values`` numbers from ``JSON_OFF_LOOP_VALUES`` on is
    built and dumped on the service's decoding threads (nested lists of every number, dumped
    item by item so the thread yields the GIL; the msgpack one is a few byte blocks, cheap
    anywhere).
    """
    headers = model_headers(model)
    if wants_msgpack(request.headers.get("accept")):
        body = pack_msgpack(payload(MSGPACK))
        return Response(body, media_type=MEDIA_MSGPACK, headers=headers)
    if values >= JSON_OFF_LOOP_VALUES:
        body = await service.in_decode_pool(_json_body, payload)
    else:
        body = _json_body(payload)
    return Response(body, media_type=MEDIA_JSON, headers=headers)
