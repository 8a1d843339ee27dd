"""A frame of another aspect ratio is not stretched silently (issue 16, "aspect-ratio change is
silent"): the response's ``warnings`` name the frames and sizes, the log says it once per size."""

from __future__ import annotations

import logging
from typing import Any

import msgpack
import numpy as np
import pytest
from fastapi.testclient import TestClient

from reward_service.frames import ASPECT_TOLERANCE, aspect_changed, stretch_warnings
from reward_service.serving import service as service_module

from .helpers import MSGPACK_HEADERS, b64, frames, packb, png_bytes, raw_block, raw_frame

INPUT = (160, 256)


def noise(height: int, width: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)


@pytest.mark.parametrize(
    ("size", "stretched"),
    [
        ((64, 64), True),
        ((360, 640), True),  # 16:9 into 1.6
        ((160, 264), True),  # 3 % wider
        ((320, 512), False),
        ((240, 384), False),
        ((100, 160), False),
        ((120, 190), False),  # 1 % off: a same-shape frame rounded to whole pixels
        ((160, 256), False),
    ],
)
def test_frame_warnings_aspect_tolerance(size: tuple[int, int], stretched: bool) -> None:
    assert ASPECT_TOLERANCE == 0.02
    assert aspect_changed(size, INPUT) is stretched


def test_frame_warnings_group_frames_by_size_in_frame_order() -> None:
    sizes = [(64, 64), (160, 256), (64, 64), (320, 512), (360, 640)]
    messages, stretched = stretch_warnings(sizes, INPUT)
    assert stretched == [(64, 64), (360, 640)]
    assert len(messages) == 2
    assert messages[0].startswith("frames 0, 2: 64×64 (aspect 1.00) stretched to the model's "
                                  "160×256 (aspect 1.60)")  # fmt: skip
    assert messages[1].startswith("frame 4: 360×640 (aspect 1.78)")


def test_frame_warnings_are_bounded_per_request() -> None:
    many_frames = [(64, 64)] * 30
    (message,), _ = stretch_warnings(many_frames, INPUT)
    assert message.startswith("frames 0, 1, 2, 3, 4, 5, 6, 7 and 22 more: 64×64")
    many_sizes = [(10, 20 + i) for i in range(20)]
    messages, stretched = stretch_warnings(many_sizes, INPUT)
    assert len(stretched) == 20
    assert len(messages) == 9
    assert messages[-1] == "12 more frame sizes are stretched to 160×256"


def post_rewards(api: TestClient, frame_list: list[dict[str, Any]]) -> dict[str, Any]:
    response = api.post("/v1/rewards", json={"frames": frame_list, "target": "cow"})
    assert response.status_code == 200, response.text
    return response.json()


def test_frame_warnings_in_rewards_response_name_the_stretched_frames(asgi_api: TestClient) -> None:
    real = frames(1)[0]
    body = post_rewards(
        asgi_api,
        [raw_frame(noise(64, 64)), raw_frame(real), {"png": b64(png_bytes(noise(320, 512)))},
         {"png": b64(png_bytes(noise(360, 640)))}],
    )  # fmt: skip
    assert len(body["results"]) == 4
    assert len(body["warnings"]) == 2
    assert body["warnings"][0].startswith("frame 0: 64×64 (aspect 1.00) stretched")
    assert body["warnings"][1].startswith("frame 3: 360×640 (aspect 1.78) stretched")


def test_frame_warnings_empty_for_frames_of_the_model_aspect(asgi_api: TestClient) -> None:
    body = post_rewards(asgi_api, [raw_frame(frames(1)[0]), raw_frame(noise(240, 384))])
    assert body["warnings"] == []


def test_frame_warnings_in_msgpack_block_and_embeddings(asgi_api: TestClient) -> None:
    block = raw_block([noise(90, 160, seed=1), noise(90, 160, seed=2)])
    response = asgi_api.post(
        "/v1/rewards", content=packb({"frames": block, "target": "cow"}), headers=MSGPACK_HEADERS
    )
    assert response.status_code == 200, response.text
    (warning,) = msgpack.unpackb(response.content)["warnings"]
    assert warning.startswith("frames 0, 1: 90×160 (aspect 1.78)")
    response = asgi_api.post("/v1/embeddings", json={"frames": [raw_frame(noise(64, 64))]})
    assert response.status_code == 200, response.text
    (warning,) = response.json()["warnings"]
    assert warning.startswith("frame 0: 64×64")
    assert response.json()["warnings"] == [warning]


def test_frame_warnings_logged_once_per_size_and_bounded(
    run_app: Any, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A fresh app (its own set of logged sizes): a size is logged once however many requests
    bring it, and no more sizes than the cap are ever logged (the cap lowered to 3 here)."""
    monkeypatch.setattr(service_module, "MAX_LOGGED_SIZES", 3)
    odd = [raw_frame(noise(8, 20 + i)) for i in range(5)]  # 5 distinct stretched sizes

    def send(client: TestClient, _app: Any) -> list[list[str]]:
        answers = []
        for batch in ([odd[0]], [odd[0], odd[0]], odd):
            response = client.post("/v1/rewards", json={"frames": batch, "target": "cow"})
            assert response.status_code == 200, response.text
            answers.append(response.json()["warnings"])
        return answers

    with caplog.at_level(logging.WARNING, logger="reward_service.serving.service"):
        answers = run_app(send)
    lines = [r.getMessage() for r in caplog.records if "are stretched" in r.getMessage()]
    assert sum("frames of 8×20 " in line for line in lines) == 1
    assert len(lines) == 3
    assert [len(a) for a in answers] == [1, 1, 5]  # every response still says it


def test_frame_warnings_client_tolerance_is_the_services() -> None:
    from reward_client import _resize

    assert _resize.ASPECT_TOLERANCE == ASPECT_TOLERANCE
    sizes = [(64, 64), (360, 640), (160, 264), (120, 190), (240, 384)]
    assert [_resize.aspect_changed(s, INPUT) for s in sizes] == [
        aspect_changed(s, INPUT) for s in sizes
    ]


@pytest.mark.slow
@pytest.mark.parametrize("encoding", ["msgpack", "json"])
def test_frame_warnings_client_logs_each_server_warning_once(
    server_url: str, encoding: str, caplog: pytest.LogCaptureFixture
) -> None:
    """A real server stretches 64×64 frames (smaller than the input: the client sends them as
    they are); the client returns the warning with every result and logs it once."""
    from reward_client import RewardClient

    small = np.stack([noise(64, 64, seed=3), noise(64, 64, seed=4)])
    with (
        caplog.at_level(logging.WARNING, logger="reward_client"),
        RewardClient(server_url, encoding=encoding) as client,
    ):
        first = client.rewards(small, target="cow")
        second = client.rewards(small, target="cow")
        embedded = client.embeddings(small)
    assert first.warnings == second.warnings == embedded.warnings
    (warning,) = first.warnings
    assert warning.startswith("frames 0, 1: 64×64 (aspect 1.00) stretched")
    logged = [r.getMessage() for r in caplog.records if "stretched" in r.getMessage()]
    assert len(logged) == 1 and logged[0].endswith(warning)


@pytest.mark.slow
def test_frame_warnings_client_warns_when_its_own_downsizing_stretches(
    server_url: str, caplog: pytest.LogCaptureFixture
) -> None:
    """360×640 frames are downsized by the client to 160×256 (the server then sees the model's
    size and has nothing to say): the client itself says, once, that they were stretched."""
    from reward_client import RewardClient

    wide = noise(360, 640, seed=5)[None]
    with (
        caplog.at_level(logging.WARNING, logger="reward_client"),
        RewardClient(server_url) as client,
    ):
        results = [client.rewards(wide, target="cow") for _ in range(2)]
    assert all(r.warnings == () for r in results)
    logged = [r.getMessage() for r in caplog.records if "stretched" in r.getMessage()]
    assert len(logged) == 1, logged
    assert "frames of 360×640 are stretched to the model's 160×256" in logged[0]


def test_frame_warnings_visualize_header(asgi_api: TestClient) -> None:
    """/v1/visualize answers a PNG: its warning travels in X-Reward-Warnings (ASCII)."""
    wide = {"png": b64(png_bytes(noise(360, 640, seed=6)))}
    response = asgi_api.post("/v1/visualize", json={"frame": wide, "target": "cow"})
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "image/png"
    assert response.headers["x-reward-warnings"].startswith(
        "frame 0: 360x640 (aspect 1.78) stretched to the model's 160x256"
    )
    same = {"png": b64(png_bytes(noise(320, 512, seed=7)))}
    response = asgi_api.post("/v1/visualize", json={"frame": same, "target": "cow"})
    assert response.status_code == 200, response.text
    assert "x-reward-warnings" not in response.headers
