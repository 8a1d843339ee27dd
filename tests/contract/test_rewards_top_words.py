"""``options.top_words`` on POST /v1/rewards: each patch's most likely vocabulary words.

The words come from the softmax that makes the map, so they are checked against that softmax
computed directly on the engine's features of the same frames; the JSON and msgpack forms carry
the same numbers; the bound is a 422 naming the option; the client passes the option through
and decodes both forms.
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np
import pytest

from reward_client import RewardClient, TopWords
from reward_service.engine import RewardEngine
from reward_service.options import MAX_TOP_WORDS, RewardOptions
from reward_service.rewards.confidence import score_vocabulary

from .conftest import Api
from .helpers import (
    MSGPACK,
    assert_error,
    frames,
    msgpack_post,
    png_frame,
    raw_block,
    rewards_json,
)

K = 4


def softmax_of(engine: RewardEngine, batch: list[np.ndarray], target: str) -> tuple[Any, list]:
    """The target's vocabulary softmax [N, rows, cols, V] and that vocabulary, computed here."""
    vocabulary = engine.text.vocabulary_words([target], RewardOptions())
    features = engine.encode_frames(engine.prepare_frames(batch))
    probs = score_vocabulary(
        features.patch_features,
        engine.text.vocabulary_features(vocabulary),
        engine.backend.logit_scale,
    ).probs
    return probs.numpy(), vocabulary


def check_against_softmax(
    words: list[list[str]], indices: np.ndarray, probs: np.ndarray, maps: np.ndarray, expected: Any
) -> None:
    """words[n], indices/probs [N, rows, cols, K], maps [N, rows, cols] vs the softmax."""
    softmax, vocabulary = expected
    assert indices.shape == probs.shape == (*maps.shape, K)
    for frame in range(maps.shape[0]):
        # the patch where the target's map is highest, and the whole frame, agree with it
        order = np.argsort(-softmax[frame], axis=-1)[..., :K]  # [rows, cols, K]
        names = np.asarray(words[frame])[indices[frame]]
        np.testing.assert_array_equal(names, np.asarray(vocabulary)[order])
        np.testing.assert_allclose(
            probs[frame], np.take_along_axis(softmax[frame], order, -1), atol=1e-6
        )
        assert np.all(np.diff(probs[frame], axis=-1) <= 0)
        assert np.all(probs[frame].sum(axis=-1) <= 1 + 1e-6)
        row, col = np.unravel_index(np.argmax(maps[frame]), maps[frame].shape)
        if names[row, col, 0] == "cow":
            assert probs[frame, row, col, 0] == pytest.approx(maps[frame, row, col], abs=1e-6)
        else:  # the target is not the top-1 word there: it ranks lower, or outside the top K
            assert probs[frame, row, col, 0] > maps[frame, row, col]
        assert words[frame] == [w for w in vocabulary if w in set(words[frame])]


def test_rewards_top_words_json_is_the_softmax(api: Api, engine: RewardEngine) -> None:
    batch = frames(3)
    response = api.post(
        "/v1/rewards",
        json={
            "frames": [png_frame(f) for f in batch],
            "target": "cow",
            "options": {"top_words": K},
        },
    )
    got = rewards_json(response)
    tops = [result["top_words"] for result in got["results"]]
    check_against_softmax(
        [top["words"] for top in tops],
        np.asarray([top["indices"] for top in tops]),
        np.asarray([top["probs"] for top in tops], dtype=np.float32),
        got["maps"],
        softmax_of(engine, batch, "cow"),
    )


def test_rewards_top_words_msgpack_equals_json(api: Api, engine: RewardEngine) -> None:
    batch = frames(2)
    payload = {"frames": raw_block(batch), "target": "cow", "options": {"top_words": K}}
    packed = api.post("/v1/rewards", **msgpack_post(payload))
    assert packed.status_code == 200, packed.text
    assert packed.headers["content-type"].startswith(MSGPACK)
    body = msgpack.unpackb(packed.content, raw=False)
    tops = body["top_words"]
    assert len(tops) == 2 and all(top["indices"]["dtype"] == "<u2" for top in tops)
    indices = np.stack(
        [np.frombuffer(t["indices"]["data"], "<u2").reshape(t["indices"]["shape"]) for t in tops]
    )
    probs = np.stack(
        [np.frombuffer(t["probs"]["data"], "<f4").reshape(t["probs"]["shape"]) for t in tops]
    )
    maps = np.frombuffer(body["maps"]["data"], "<f4").reshape(body["maps"]["shape"])
    check_against_softmax(
        [t["words"] for t in tops], indices, probs, maps, softmax_of(engine, batch, "cow")
    )
    as_json = api.post("/v1/rewards", **msgpack_post(payload, reply="json")).json()["results"]
    for top, result in zip(tops, as_json, strict=True):
        assert top["words"] == result["top_words"]["words"]


def test_rewards_without_top_words_sends_none(api: Api) -> None:
    response = api.post("/v1/rewards", json={"frames": [png_frame(frames(1)[0])], "target": "cow"})
    assert rewards_json(response)["results"][0]["top_words"] is None
    packed = api.post(
        "/v1/rewards", **msgpack_post({"frames": raw_block(frames(1)), "target": "cow"})
    )
    assert msgpack.unpackb(packed.content, raw=False)["top_words"] is None


@pytest.mark.parametrize("bad", [-1, MAX_TOP_WORDS + 1, "many", 2.5])
def test_rewards_top_words_out_of_bounds_is_422(api: Api, bad: object) -> None:
    response = api.post(
        "/v1/rewards",
        json={"frames": [png_frame(frames(1)[0])], "target": "cow", "options": {"top_words": bad}},
    )
    assert_error(response, 422, "invalid_input", "top_words")


@pytest.mark.slow
@pytest.mark.parametrize("encoding", ["msgpack", "json"])
def test_client_rewards_top_words_passes_through(
    server_url: str, engine: RewardEngine, encoding: str
) -> None:
    batch = frames(3)
    with RewardClient(server_url, encoding=encoding) as client:
        result = client.rewards(np.stack(batch), target="cow", top_words=K)
        plain = client.rewards(np.stack(batch), target="cow")
    assert plain.top_words is None
    assert result.top_words is not None and len(result.top_words) == 3
    assert all(isinstance(top, TopWords) for top in result.top_words)
    assert result.maps is not None
    check_against_softmax(
        [list(top.words) for top in result.top_words],
        np.stack([top.indices for top in result.top_words]),
        np.stack([top.probs for top in result.top_words]),
        result.maps,
        softmax_of(engine, batch, "cow"),
    )
    pairs = result.top_words[0].at(0, 0)
    assert len(pairs) == K and pairs[0][1] == pytest.approx(
        float(result.top_words[0].probs[0, 0, 0])
    )
