"""POST /v1/mineclip-rewards: the MineCLIP video reward against the engine, and its bad input.

Part of the v1 wire contract (DESIGN.md "Wire contract"), against the in-process app and, where
the ``api`` fixture says so, a real server; numbers are checked against the in-process engine.
"""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from reward_service.engine import RewardEngine

from .conftest import Api
from .helpers import (
    ATOL,
    MSGPACK,
    PIPELINE_PROMPT,
    TINY_EMBED_DIM,
    Case,
    assert_error,
    assert_synthetic,
    block_array,
    bytes_body,
    frames,
    json_body,
    msgpack_post,
    packed_body,
    raw_block,
    rewards_msgpack,
    window_block,
)


def prompt_windows(engine: RewardEngine, prompt: str) -> np.ndarray:
    """Three windows [3, 4, E] near the prompt's own text embedding, at growing noise levels.

    Random windows and the real frames' windows lose to the 31 default negatives on the tiny
    model (reward exactly 0), which would let a service that drops the negatives pass; these beat
    chance by different margins, so every expected reward is non-zero and distinct.
    """
    text = engine.text.prompts.features([prompt])[0]  # [E]
    noise = np.random.default_rng(0).standard_normal((3, 4, text.shape[0]))
    scale = np.array([0.0, 0.1, 0.2])[:, None, None]
    return (text + scale * noise).astype(np.float32)


def test_mineclip_rewards_json_matches_engine(api: Api, engine: RewardEngine) -> None:
    windows = prompt_windows(engine, "hunt a cow")
    response = api.post(
        "/v1/mineclip-rewards", json={"embeddings": windows.tolist(), "prompt": "hunt a cow"}
    )
    assert response.status_code == 200, response.text
    body = response.json()
    assert len(body["rewards"]) == 3
    expected = engine.mineclip_rewards(windows, "hunt a cow")
    assert np.all(expected > 0.05) and len(set(expected.tolist())) == 3
    np.testing.assert_allclose(body["rewards"], expected, atol=ATOL, rtol=0)
    assert_synthetic(response, body)
    negatives = ["dig a hole", "craft a wooden sword", "swim in the water"]
    custom = api.post(
        "/v1/mineclip-rewards",
        json={
            "embeddings": windows.tolist(),
            "prompt": "hunt a cow",
            "negative_prompts": negatives,
        },
    )
    assert custom.status_code == 200, custom.text
    expected_custom = engine.mineclip_rewards(windows, "hunt a cow", negatives)
    assert np.all(expected_custom > 0.05) and not np.allclose(expected_custom, expected)
    np.testing.assert_allclose(custom.json()["rewards"], expected_custom, atol=ATOL, rtol=0)


def test_mineclip_rewards_msgpack_from_returned_embeddings(api: Api, engine: RewardEngine) -> None:
    """The documented pipeline: return_embeddings → a window → the MineCLIP video reward.

    "a cow in the grass" is a prompt this window of real frames scores well above chance against
    the default negatives on the tiny model ("hunt a cow" scores exactly 0 there).
    """
    got = rewards_msgpack(
        api.post(
            "/v1/rewards",
            **msgpack_post(
                {
                    "frames": raw_block(frames(4)),
                    "target": "cow",
                    "options": {"return_embeddings": True, "return_maps": False},
                }
            ),
        )
    )
    window = np.ascontiguousarray(got["embeddings"][None], dtype="<f4")  # [1, 4, E]
    payload = {
        "embeddings": {"data": window.tobytes(), "shape": list(window.shape)},
        "prompt": PIPELINE_PROMPT,
    }
    response = api.post("/v1/mineclip-rewards", **msgpack_post(payload))
    assert response.status_code == 200, response.text
    assert response.headers["content-type"].startswith(MSGPACK)
    body = msgpack.unpackb(response.content, raw=False)
    rewards = block_array(body["rewards"])
    assert rewards is not None and rewards.shape == (1,)
    expected = engine.mineclip_rewards(window, PIPELINE_PROMPT)
    assert expected[0] > 0.05
    np.testing.assert_allclose(rewards, expected, atol=ATOL)
    assert body["model"]["synthetic"] is True and body["warning"]
    as_json = api.post("/v1/mineclip-rewards", **msgpack_post(payload, reply="json"))
    np.testing.assert_array_equal(as_json.json()["rewards"], rewards)


ZEROS = [[[0.0] * TINY_EMBED_DIM]]

MINECLIP_ERRORS: dict[str, Case] = {
    "wrong_embedding_width": (
        json_body({"embeddings": [[[0.0] * 31]], "prompt": "hunt a cow"}),
        422,
        "invalid_input",
        (str(TINY_EMBED_DIM),),
    ),
    "ragged_windows": (
        json_body({"embeddings": [ZEROS[0], ZEROS[0] * 2], "prompt": "hunt a cow"}),
        422,
        "invalid_input",
        ("same t",),
    ),
    "window_too_long": (
        json_body({"embeddings": [ZEROS[0] * 33], "prompt": "hunt a cow"}),
        422,
        "invalid_input",
        ("window length",),
    ),
    "no_windows": (
        json_body({"embeddings": [], "prompt": "hunt a cow"}),
        422,
        "invalid_input",
        ("embeddings",),
    ),
    "empty_prompt": (
        json_body({"embeddings": ZEROS, "prompt": ""}),
        422,
        "invalid_input",
        ("prompt",),
    ),
    "missing_prompt": (json_body({"embeddings": ZEROS}), 422, "invalid_input", ("prompt",)),
    "unknown_field": (
        json_body({"embeddings": ZEROS, "prompt": "hunt a cow", "temperature": 1.0}),
        422,
        "invalid_input",
        ("temperature",),
    ),
    "nan_embeddings_msgpack": (
        packed_body(
            {"embeddings": window_block(np.full((1, 2, TINY_EMBED_DIM), np.nan)), "prompt": "x"}
        ),
        422,
        "invalid_input",
        ("nan",),
    ),
    "block_size_mismatch_msgpack": (
        packed_body(
            {"embeddings": {"data": bytes(8), "shape": [1, 1, TINY_EMBED_DIM]}, "prompt": "x"}
        ),
        422,
        "invalid_input",
        ("bytes",),
    ),
    "nested_lists_in_msgpack": (
        packed_body({"embeddings": ZEROS, "prompt": "hunt a cow"}),
        422,
        "invalid_input",
        ("embeddings",),
    ),
    "text_content_type": (
        bytes_body(b'{"embeddings": [], "prompt": "x"}', "text/plain"),
        415,
        "unsupported_media_type",
        ("text/plain",),
    ),
    "invalid_json": (bytes_body(b"{", "application/json"), 422, "invalid_input", ("json",)),
    "invalid_msgpack": (bytes_body(b"\xc1", MSGPACK), 422, "invalid_input", ("msgpack",)),
}


@pytest.mark.parametrize("case", list(MINECLIP_ERRORS.values()), ids=list(MINECLIP_ERRORS))
def test_mineclip_rewards_rejects_bad_input_with_envelope(api: Api, case: Case) -> None:
    request, status, code, needles = case
    assert_error(api.post("/v1/mineclip-rewards", **request), status, code, *needles)
