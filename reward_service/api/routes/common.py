"""Small translation helpers the routes share (media types, model summary, synthetic warning)."""

from __future__ import annotations

from typing import Any

from fastapi import Request

from ...engine import RewardEngine
from ..codecs import MEDIA_JSON, MSGPACK_ALIASES, media_type
from ..schemas import SYNTHETIC_WARNING


def body_format(request: Request) -> str:
    """``"msgpack"`` or ``"json"`` from Content-Type (the RequestGuard has refused the rest)."""
    ctype = media_type(request.headers.get("content-type"))
    return "msgpack" if ctype in MSGPACK_ALIASES else "json"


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
