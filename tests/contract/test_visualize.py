"""POST /v1/visualize: the PNG overlay of the engine's own map, and its body limit.

Part of the v1 wire contract (DESIGN.md "Wire contract"), against the in-process app and, where
the ``api`` fixture says so, a real server; numbers are checked against the in-process engine.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import cv2
import httpx
import numpy as np
from fastapi.testclient import TestClient

from reward_service.engine import RewardEngine
from reward_service.overlay import render_overlay

from .conftest import Api
from .helpers import (
    SYNTHETIC_HEADER,
    assert_error,
    b64,
    decode_rgb,
    frames,
    jpeg_bytes,
    png_frame,
    raw_frame,
)

LABEL_ROWS = 22  # the overlay's top band: target, reward and max printed in text


def expected_overlay(engine: RewardEngine, frame: np.ndarray, target: str) -> np.ndarray:
    """The overlay of the engine's own map and reward for ``frame`` (what the route must draw)."""
    result = engine.rewards([frame], targets=target)
    return render_overlay(
        frame, result.maps[0], target=target, reward=float(result.rewards[0]), synthetic=True
    )


def differing_share(a: np.ndarray, b: np.ndarray) -> float:
    """Share of pixels that differ below the label band (its printed digits may round apart)."""
    return float((a[LABEL_ROWS:] != b[LABEL_ROWS:]).any(axis=-1).mean())


def test_visualize_returns_png_overlay(api: Api, engine: RewardEngine) -> None:
    frame = frames(1)[0]
    response = api.post("/v1/visualize", json={"frame": png_frame(frame), "target": "cow"})
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "image/png"
    assert response.headers.get(SYNTHETIC_HEADER[0]) == SYNTHETIC_HEADER[1]
    image = cv2.imdecode(np.frombuffer(response.content, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    assert image is not None and image.shape[:2] == (320, 512)
    cow = decode_rgb(response.content)
    # the frame's own map is drawn: (nearly) every pixel as the engine's overlay, and a map of
    # another target changes far more of the picture than float noise could
    assert differing_share(cow, expected_overlay(engine, frame, "cow")) < 0.001
    pig = api.post("/v1/visualize", json={"frame": png_frame(frame), "target": "pig"})
    assert pig.status_code == 200, pig.text
    assert differing_share(cow, decode_rgb(pig.content)) > 0.05
    jpeg = jpeg_bytes(frames(2)[1])
    by_instruction = api.post(
        "/v1/visualize",
        json={
            "frame": {"jpeg": b64(jpeg)},
            "instruction": "hunt a pig",
            "options": {"kernel": "linear"},
        },
    )
    assert by_instruction.status_code == 200, by_instruction.text
    drawn = decode_rgb(by_instruction.content)
    expected = expected_overlay(engine, decode_rgb(jpeg), "pig")
    assert drawn.shape == (320, 512, 3)
    assert differing_share(drawn, expected) < 0.001


def test_visualize_body_over_limit_is_413(run_app: Callable[..., Any]) -> None:
    def scenario(client: TestClient, _app: Any) -> httpx.Response:
        frame = raw_frame(np.zeros((32, 32, 3), dtype=np.uint8))
        return client.post("/v1/visualize", json={"frame": frame, "target": "cow"})

    response = run_app(scenario, limits={"max_body_bytes": 2048})
    assert_error(response, 413, "payload_too_large")
