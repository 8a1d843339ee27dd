"""The pixel limits on the two frame forms the other tests leave out: the msgpack raw block
against ``max_request_pixels`` (N·H·W, not N·W) and a non-square JPEG against
``max_image_pixels`` (its header's height and width, in that order), in process (issue 29)."""

from __future__ import annotations

from typing import Any

import httpx
from fastapi.testclient import TestClient

from .helpers import assert_error, b64, frames, jpeg_bytes, msgpack_post, raw_block

HEIGHT, WIDTH = 160, 256  # the test frames: not square, so a swap of the two shows


def test_rewards_raw_block_over_the_request_pixel_budget_is_a_413_counting_n_h_w(run_app) -> None:
    budget = 2 * HEIGHT * WIDTH  # two frames fit, three do not

    def call(client: TestClient, _app: Any) -> tuple[httpx.Response, httpx.Response]:
        def post(count: int) -> httpx.Response:
            payload = {"frames": raw_block(frames(count)), "targets": ["cow"] * count}
            return client.post("/v1/rewards", **msgpack_post(payload, reply="json"))

        return post(3), post(2)

    limits = {"max_image_pixels": HEIGHT * WIDTH, "max_request_pixels": budget}
    refused, accepted = run_app(call, limits=limits)
    error = assert_error(refused, 413, "payload_too_large", "max_request_pixels")
    assert error["details"] == {"pixels": 3 * HEIGHT * WIDTH, "max": budget}
    assert accepted.status_code == 200, accepted.text


def test_rewards_non_square_jpeg_over_the_image_limit_names_its_height_and_width(run_app) -> None:
    frame = frames(1)[0]
    assert frame.shape[:2] == (HEIGHT, WIDTH)

    def call(client: TestClient, _app: Any) -> httpx.Response:
        payload = {"frames": [{"jpeg": b64(jpeg_bytes(frame))}], "targets": ["cow"]}
        return client.post("/v1/rewards", json=payload)

    limit = HEIGHT * WIDTH - 1
    response = run_app(call, limits={"max_image_pixels": limit})
    error = assert_error(response, 413, "payload_too_large", f"{HEIGHT}×{WIDTH} pixels")
    want = {"field": "frames[0]", "height": HEIGHT, "width": WIDTH, "max": limit}
    assert error["details"] == want
