"""POST /v1/embeddings: frames → CLS image embeddings, in process and against a real server.

The oracle is the in-process engine: the route's embeddings must equal the CLS embeddings the
engine computes for the same frames, and those ``/v1/rewards`` returns with
``return_embeddings`` — the MineCLIP video reward takes either.
"""

from __future__ import annotations

from typing import Any

import httpx
import msgpack
import numpy as np
import pytest
from fastapi.testclient import TestClient

from reward_service.engine import RewardEngine

from .conftest import Api
from .helpers import (
    MSGPACK,
    MSGPACK_HEADERS,
    assert_error,
    block_array,
    frames,
    jpeg_frame,
    packb,
    png_frame,
    raw_block,
    raw_frame,
    rewards_json,
)

ATOL = 1e-6
TINY_EMBED_DIM = 32


def msgpack_post(payload: dict[str, Any]) -> dict[str, Any]:
    return {"content": packb(payload), "headers": MSGPACK_HEADERS}


def cls_of(engine: RewardEngine, batch: list[np.ndarray]) -> np.ndarray:
    return engine.encode_frames(np.stack(batch)).cls_embeddings.numpy()


def embeddings_json(response: httpx.Response) -> np.ndarray:
    assert response.status_code == 200, response.text
    assert response.headers["content-type"].startswith("application/json")
    body = response.json()
    assert set(body) == {"embeddings", "model", "warning", "warnings", "timings_ms"}
    return np.asarray(body["embeddings"], dtype=np.float32)


def embeddings_msgpack(response: httpx.Response) -> np.ndarray:
    assert response.status_code == 200, response.text
    assert response.headers["content-type"].startswith(MSGPACK)
    block = block_array(msgpack.unpackb(response.content, raw=False)["embeddings"])
    assert block is not None
    return block


def test_embeddings_json_equal_the_engines_cls_embeddings(api: Api, engine: RewardEngine) -> None:
    batch = frames(3)
    response = api.post("/v1/embeddings", json={"frames": [raw_frame(f) for f in batch]})
    got = embeddings_json(response)
    assert got.shape == (3, TINY_EMBED_DIM)
    np.testing.assert_allclose(got, cls_of(engine, batch), atol=ATOL, rtol=0)
    assert not np.allclose(got[0], got[1])  # distinct frames, distinct embeddings
    body = response.json()
    assert body["model"]["synthetic"] is True and "synthetic" in body["warning"].lower()
    assert response.headers["X-Reward-Weights"] == "synthetic"
    assert body["timings_ms"]["model"] >= 0 and body["timings_ms"]["batch_frames"] >= 3


@pytest.mark.parametrize("form", ["block", "list"])
def test_embeddings_msgpack_equal_the_engines(api: Api, engine: RewardEngine, form: str) -> None:
    batch = frames(4)
    listed = [{"raw": f.tobytes(), "shape": list(f.shape)} for f in batch]
    encoded = raw_block(batch) if form == "block" else listed
    got = embeddings_msgpack(api.post("/v1/embeddings", **msgpack_post({"frames": encoded})))
    np.testing.assert_allclose(got, cls_of(engine, batch), atol=ATOL, rtol=0)


def test_embeddings_equal_what_rewards_returns_with_return_embeddings(api: Api) -> None:
    batch = frames(3)
    raw = [raw_frame(f) for f in batch]
    scored = rewards_json(
        api.post(
            "/v1/rewards",
            json={"frames": raw, "target": "cow", "options": {"return_embeddings": True}},
        )
    )
    got = embeddings_json(api.post("/v1/embeddings", json={"frames": raw}))
    np.testing.assert_allclose(got, scored["embeddings"], atol=ATOL, rtol=0)


def test_embeddings_of_encoded_and_other_sized_frames_are_those_of_the_decoded_resized_frame(
    api: Api, engine: RewardEngine
) -> None:
    frame = frames(1)[0]
    large = np.ascontiguousarray(np.repeat(np.repeat(frame, 2, axis=0), 2, axis=1))  # 320×512
    payload = {
        "frames": [png_frame(frame), {"raw": raw_frame(large)["raw"], "shape": [320, 512, 3]}]
    }
    got = embeddings_json(api.post("/v1/embeddings", json=payload))
    expected = np.concatenate([cls_of(engine, [frame]), cls_of(engine, [large])])
    np.testing.assert_allclose(got, expected, atol=ATOL, rtol=0)
    jpeg = embeddings_json(api.post("/v1/embeddings", json={"frames": [jpeg_frame(frame)]}))
    assert jpeg.shape == (1, TINY_EMBED_DIM) and np.isfinite(jpeg).all()


@pytest.mark.parametrize(
    ("payload", "needle"),
    [
        ({"frames": []}, "frames"),
        ({"frames": [raw_frame(frames(1)[0])], "target": "cow"}, "target"),
        ({"frames": [{"raw": "AAAA", "shape": [2, 2, 3]}]}, "do not match shape"),
    ],
    ids=["empty", "unknown-field", "short-raw"],
)
def test_embeddings_bad_json_is_a_422_naming_the_problem(api: Api, payload, needle) -> None:
    assert_error(api.post("/v1/embeddings", json=payload), 422, "invalid_input", needle)


def test_embeddings_msgpack_with_another_field_or_no_frames_is_a_422(api: Api) -> None:
    extra = msgpack_post({"frames": raw_block(frames(1)), "vocabulary": ["cow"]})
    assert_error(api.post("/v1/embeddings", **extra), 422, "invalid_input", "vocabulary")
    assert_error(api.post("/v1/embeddings", **msgpack_post({})), 422, "invalid_input", "frames")


def test_embeddings_over_the_frame_limit_is_a_413_naming_it(run_app) -> None:
    def call(client: TestClient, _app: Any) -> httpx.Response:
        payload = {"frames": [raw_frame(f) for f in frames(3)]}
        return client.post("/v1/embeddings", json=payload)

    response = run_app(call, limits={"max_frames_per_request": 2})
    assert_error(response, 413, "payload_too_large", "3 frames", "at most 2")
