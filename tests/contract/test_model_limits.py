"""GET /v1/model advertises what a client needs to shape its requests: the model's input size
and the request limits (issue 18 item 8), equal to the settings the service enforces."""

from __future__ import annotations

from typing import Any

import httpx
from fastapi.testclient import TestClient

from reward_service.config import LimitSettings
from reward_service.engine import RewardEngine

from .conftest import Api
from .helpers import assert_error, frames, raw_frame

LIMIT_NAMES = (
    "max_body_bytes",
    "max_frames_per_request",
    "max_image_pixels",
    "max_request_pixels",
    "max_new_words_per_request",
    "max_new_prompts_per_request",
)


def test_model_advertises_the_input_size_and_the_default_limits(
    api: Api, engine: RewardEngine
) -> None:
    body = api.get("/v1/model").json()
    assert body["input_size"] == list(engine.info.input_size) == [160, 256]
    defaults = LimitSettings().for_input(engine.info.input_size)
    assert body["limits"] == {name: getattr(defaults, name) for name in LIMIT_NAMES}


def test_model_advertises_the_limits_it_enforces(run_app) -> None:
    def call(client: TestClient, _app: Any) -> tuple[dict, httpx.Response]:
        model = client.get("/v1/model").json()
        refused = client.post(
            "/v1/rewards", json={"frames": [raw_frame(f) for f in frames(3)], "target": "cow"}
        )
        return model, refused

    limits = {
        "max_frames_per_request": 2,
        "max_body_bytes": 200_000,
        "max_new_words_per_request": 3,
    }
    model, refused = run_app(call, limits=limits)
    for name, value in limits.items():
        assert model["limits"][name] == value
    assert_error(refused, 413, "payload_too_large", "at most 2")
