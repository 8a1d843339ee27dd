"""Small translation helpers the routes share (media types, model summary, synthetic warning)."""

from __future__ import annotations

from typing import Any

from fastapi import Request

from ...engine import RewardEngine
from ..codecs import MEDIA_JSON, MSGPACK_ALIASES, media_type
from ..errors import ApiError
from ..schemas import SYNTHETIC_WARNING


def body_format(request: Request) -> str:
    """``"json"`` or ``"msgpack"`` from Content-Type; anything else is a 415."""
    ctype = media_type(request.headers.get("content-type"))
    if ctype in ("", MEDIA_JSON):
        return "json"
    if ctype in MSGPACK_ALIASES:
        return "msgpack"
    raise ApiError(
        "unsupported_media_type",
        f"unsupported Content-Type {ctype!r}; use application/json or application/msgpack",
        details={"content_type": ctype},
    )


def model_summary(engine: RewardEngine) -> dict[str, Any]:
    info = engine.info
    return {
        "name": info.name,
        "fingerprint": info.fingerprint,
        "weights": info.weights,
        "synthetic": info.synthetic,
    }


def synthetic_warning(engine: RewardEngine) -> str | None:
    return SYNTHETIC_WARNING if engine.info.synthetic else None


def model_headers(engine: RewardEngine) -> dict[str, str]:
    """Headers on every model response, so even a proxy log shows untrained weights."""
    return {"X-Reward-Weights": engine.info.weights}


def json_request_body(schema_name: str, msgpack_note: str) -> dict[str, Any]:
    """OpenAPI requestBody for routes that parse JSON or msgpack themselves."""
    return {
        "requestBody": {
            "required": True,
            "content": {
                MEDIA_JSON: {"schema": {"$ref": f"#/components/schemas/{schema_name}"}},
                "application/msgpack": {
                    "schema": {"type": "string", "format": "binary", "description": msgpack_note}
                },
            },
        }
    }
