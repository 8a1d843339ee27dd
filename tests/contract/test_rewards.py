"""POST /v1/rewards: frame encodings and options against the engine; limits, overload, batching.

Part of the v1 wire contract (DESIGN.md "Wire contract"), against the in-process app and, where
the ``api`` fixture says so, a real server; numbers are checked against the in-process engine.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import cv2
import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from reward_service.engine import RewardEngine

from .conftest import Api, ServerApi
from .helpers import (
    ATOL,
    GRID,
    MSGPACK,
    SMALL,
    SMALL_RAW,
    TINY_EMBED_DIM,
    assert_error,
    assert_same,
    assert_synthetic,
    b64,
    decode_rgb,
    frames,
    jpeg_bytes,
    metric_value,
    msgpack_post,
    packed_body,
    png_bytes,
    png_frame,
    raw_block,
    raw_frame,
    rewards_json,
    rewards_msgpack,
    window_block,
)

# --------------------------------------------------------------------------- /v1/rewards


def test_rewards_png_frames_match_engine(api: Api, engine: RewardEngine) -> None:
    batch = frames(3)
    response = api.post(
        "/v1/rewards", json={"frames": [png_frame(f) for f in batch], "target": "cow"}
    )
    got = rewards_json(response)
    assert_same(got, engine.rewards(batch, targets="cow"))
    assert got["maps"].shape == (3, *GRID)
    for result in got["results"]:
        assert set(result) >= {"reward", "target", "map", "embedding"}
        assert result["embedding"] is None
        assert len(result["map"]) == GRID[0] and all(len(row) == GRID[1] for row in result["map"])
    assert_synthetic(response, got["body"])
    assert isinstance(got["body"]["timings_ms"], dict) and got["body"]["timings_ms"]


def test_rewards_jpeg_frames_match_engine_on_decoded_jpeg(api: Api, engine: RewardEngine) -> None:
    batch = frames(2)
    jpegs = [jpeg_bytes(f) for f in batch]
    response = api.post(
        "/v1/rewards", json={"frames": [{"jpeg": b64(j)} for j in jpegs], "target": "pig"}
    )
    assert_same(
        rewards_json(response), engine.rewards([decode_rgb(j) for j in jpegs], targets="pig")
    )


def test_rewards_raw_json_frames_match_engine(api: Api, engine: RewardEngine) -> None:
    batch = frames(3)
    response = api.post(
        "/v1/rewards", json={"frames": [raw_frame(f) for f in batch], "instruction": "hunt a cow"}
    )
    got = rewards_json(response)
    assert got["targets"] == ["cow"] * 3
    assert_same(got, engine.rewards(batch, instructions="hunt a cow"))


def test_rewards_mixed_frame_encodings_in_one_json_request(api: Api, engine: RewardEngine) -> None:
    batch = frames(3)
    jpeg = jpeg_bytes(batch[2])
    body = {
        "frames": [png_frame(batch[0]), raw_frame(batch[1]), {"jpeg": b64(jpeg)}],
        "target": "sheep",
    }
    expected = engine.rewards([batch[0], batch[1], decode_rgb(jpeg)], targets="sheep")
    assert_same(rewards_json(api.post("/v1/rewards", json=body)), expected)


def test_rewards_msgpack_block_matches_engine(api: Api, engine: RewardEngine) -> None:
    batch = frames(4)
    response = api.post(
        "/v1/rewards", **msgpack_post({"frames": raw_block(batch), "target": "cow"})
    )
    got = rewards_msgpack(response)
    assert got["rewards"].shape == (4,) and got["maps"].shape == (4, *GRID)
    assert got["embeddings"] is None
    assert_same(got, engine.rewards(batch, targets="cow"))
    assert_synthetic(response, got["body"])


def test_rewards_msgpack_frame_list_matches_engine(api: Api, engine: RewardEngine) -> None:
    batch = frames(3)
    jpeg = jpeg_bytes(batch[2])
    payload = {
        "frames": [
            {"raw": batch[0].tobytes(), "shape": list(batch[0].shape)},
            {"png": png_bytes(batch[1])},
            {"jpeg": jpeg},
        ],
        "targets": ["cow", "pig", "sheep"],
    }
    expected = engine.rewards(
        [batch[0], batch[1], decode_rgb(jpeg)], targets=["cow", "pig", "sheep"]
    )
    assert_same(rewards_msgpack(api.post("/v1/rewards", **msgpack_post(payload))), expected)
    # msgpack request, JSON reply (no Accept): same numbers.
    json_reply = api.post("/v1/rewards", **msgpack_post(payload, reply="json"))
    assert_same(rewards_json(json_reply), expected)


def test_rewards_json_and_msgpack_replies_agree(api: Api) -> None:
    body = {
        "frames": [raw_frame(f) for f in frames(2)],
        "target": "cow",
        "options": {"return_embeddings": True},
    }
    as_json = rewards_json(api.post("/v1/rewards", json=body))
    as_msgpack = rewards_msgpack(api.post("/v1/rewards", json=body, headers={"Accept": MSGPACK}))
    assert as_json["targets"] == as_msgpack["targets"]
    for key in ("rewards", "maps", "embeddings"):
        np.testing.assert_array_equal(as_json[key], as_msgpack[key])
    assert as_msgpack["body"]["model"] == as_json["body"]["model"]
    assert as_msgpack["body"]["warning"] == as_json["body"]["warning"]


def test_rewards_results_follow_frame_order(api: Api, engine: RewardEngine) -> None:
    batch = frames(4)
    targets = ["cow", "pig", "sheep", "grass"]
    forward = rewards_json(
        api.post("/v1/rewards", json={"frames": [raw_frame(f) for f in batch], "targets": targets})
    )
    backward = rewards_json(
        api.post(
            "/v1/rewards",
            json={"frames": [raw_frame(f) for f in batch[::-1]], "targets": targets[::-1]},
        )
    )
    assert forward["targets"] == targets and backward["targets"] == targets[::-1]
    np.testing.assert_allclose(forward["rewards"], backward["rewards"][::-1], atol=ATOL, rtol=0)
    np.testing.assert_allclose(forward["maps"], backward["maps"][::-1], atol=ATOL, rtol=0)
    assert_same(forward, engine.rewards(batch, targets=targets))


def test_rewards_per_frame_instructions_resolve_per_frame(api: Api, engine: RewardEngine) -> None:
    batch = frames(3)
    instructions = ["hunt a cow", "hunt a pig", "hunt a cow"]
    got = rewards_json(
        api.post(
            "/v1/rewards",
            json={"frames": [raw_frame(f) for f in batch], "instructions": instructions},
        )
    )
    assert got["targets"] == ["cow", "pig", "cow"]
    assert_same(got, engine.rewards(batch, instructions=instructions))


def test_rewards_msgpack_per_frame_instructions(api: Api, engine: RewardEngine) -> None:
    batch = frames(2)
    payload = {"frames": raw_block(batch), "instructions": ["hunt a pig", "hunt a cow"]}
    got = rewards_msgpack(api.post("/v1/rewards", **msgpack_post(payload)))
    assert got["targets"] == ["pig", "cow"]
    assert_same(got, engine.rewards(batch, targets=["pig", "cow"]))


# Thresholds sit inside the tiny model's range of cow probabilities on these frames (about
# 0.0001..0.04 with the 66 default words; COPL's 0.2 / 0.5 would zero every reward here), so each
# option visibly changes the rewards and a server that ignores it fails.
OPTION_CASES = [
    pytest.param({"kernel": "gaussian"}, id="gaussian"),
    pytest.param({"kernel": "gaussian_thin"}, id="gaussian_thin"),
    pytest.param({"kernel": "linear"}, id="linear"),
    pytest.param({"kernel": "none"}, id="flat"),
    pytest.param({"argmax_mask": True}, id="argmax"),
    pytest.param({"argmax_mask": True, "binarize": 0.02}, id="argmax_binarize"),
    pytest.param({"binarize": 0.015}, id="binarize"),
    pytest.param({"denoise": 0.03}, id="denoise"),
    pytest.param({"vocabulary": ["cow", "pig", "sheep", "grass", "sky"]}, id="vocabulary"),
    pytest.param({"extra_words": ["mooshroom"]}, id="extra_words"),
    pytest.param(
        {"kernel": "linear", "argmax_mask": True, "denoise": 0.6, "vocabulary": ["pig", "sky"]},
        id="combined",
    ),
]
DEFAULT_OPTIONS = {"kernel": "gaussian"}


@pytest.mark.parametrize("options", OPTION_CASES)
def test_rewards_options_match_engine(
    api: Api, engine: RewardEngine, options: dict[str, Any]
) -> None:
    """Plumbing: every option reaches the engine over JSON and msgpack, and each one changes the
    reward. Not a check of the math: both sides run the same engine code, so a reward-math bug
    passes here by construction. The math is checked independently against the official
    implementation's outputs in ``tests/golden/test_golden_engine.py`` (kernels, every focal
    variant, prompt denoising, the video reward; slow, full-size model) and by hand-computed
    values in ``tests/test_focal.py`` (fast); ``bench/mutations.py`` keeps those honest.
    """
    batch = frames(2)
    body = {"frames": [raw_frame(f) for f in batch], "target": "cow", "options": options}
    got = rewards_json(api.post("/v1/rewards", json=body))
    expected = engine.rewards(batch, targets="cow", **options)
    assert_same(got, expected)
    as_msgpack = rewards_msgpack(
        api.post("/v1/rewards", **msgpack_post({**body, "frames": raw_block(batch)}))
    )
    assert_same(as_msgpack, expected)
    if options.get("kernel") == "none" and len(options) == 1:  # flat kernel: the map's mean
        np.testing.assert_allclose(got["rewards"], got["maps"].mean(axis=(1, 2)), atol=ATOL)
    assert np.all(expected.rewards > 0), "a case that scores 0 cannot show its option is used"
    for name, value in options.items():
        if DEFAULT_OPTIONS.get(name) == value:
            continue
        without = {key: v for key, v in options.items() if key != name}
        unchanged = engine.rewards(batch, targets="cow", **without).rewards
        assert np.abs(expected.rewards - unchanged).max() > 100 * ATOL, f"{name} has no effect"


def test_rewards_options_change_the_reward(api: Api) -> None:
    body = {"frames": [raw_frame(f) for f in frames(2)], "target": "cow"}
    rewards = {
        kernel: rewards_json(api.post("/v1/rewards", json={**body, "options": {"kernel": kernel}}))[
            "rewards"
        ]
        for kernel in ("gaussian", "linear", "none")
    }
    assert not np.allclose(rewards["gaussian"], rewards["none"])
    assert not np.allclose(rewards["linear"], rewards["none"])


def test_rewards_return_maps_false_omits_maps(api: Api, engine: RewardEngine) -> None:
    batch = frames(2)
    options = {"return_maps": False}
    got = rewards_json(
        api.post(
            "/v1/rewards",
            json={"frames": [raw_frame(f) for f in batch], "target": "cow", "options": options},
        )
    )
    assert [r["map"] for r in got["results"]] == [None, None]
    assert_same(got, engine.rewards(batch, targets="cow"), maps=False)
    packed = rewards_msgpack(
        api.post(
            "/v1/rewards",
            **msgpack_post({"frames": raw_block(batch), "target": "cow", "options": options}),
        )
    )
    assert packed["maps"] is None
    assert_same(packed, engine.rewards(batch, targets="cow"), maps=False)


def test_rewards_return_embeddings_gives_cls_embeddings(api: Api, engine: RewardEngine) -> None:
    batch = frames(3)
    options = {"return_embeddings": True}
    expected = engine.rewards(batch, targets="cow", return_embeddings=True)
    assert expected.embeddings is not None
    got = rewards_json(
        api.post(
            "/v1/rewards",
            json={"frames": [raw_frame(f) for f in batch], "target": "cow", "options": options},
        )
    )
    assert all(len(r["embedding"]) == TINY_EMBED_DIM for r in got["results"])
    np.testing.assert_allclose(got["embeddings"], expected.embeddings, atol=ATOL, rtol=0)
    packed = rewards_msgpack(
        api.post(
            "/v1/rewards",
            **msgpack_post({"frames": raw_block(batch), "target": "cow", "options": options}),
        )
    )
    assert packed["embeddings"].shape == (3, TINY_EMBED_DIM)
    np.testing.assert_allclose(packed["embeddings"], expected.embeddings, atol=ATOL, rtol=0)


def test_rewards_frames_of_other_sizes_are_resized(api: Api, engine: RewardEngine) -> None:
    native = frames(1)[0]
    small = cv2.resize(frames(2)[1], (128, 80), interpolation=cv2.INTER_AREA)
    alone = rewards_json(
        api.post("/v1/rewards", json={"frames": [raw_frame(small)], "target": "pig"})
    )
    assert alone["maps"].shape == (1, *GRID)
    assert_same(alone, engine.rewards([small], targets="pig"))
    mixed = rewards_json(
        api.post(
            "/v1/rewards",
            json={"frames": [raw_frame(native), raw_frame(small)], "target": "pig"},
        )
    )
    assert_same(mixed, engine.rewards([native, small.copy()], targets="pig"))
    packed = rewards_msgpack(
        api.post(
            "/v1/rewards",
            **msgpack_post(
                {
                    "frames": [
                        {"raw": native.tobytes(), "shape": list(native.shape)},
                        {"raw": small.tobytes(), "shape": list(small.shape)},
                    ],
                    "target": "pig",
                }
            ),
        )
    )
    assert_same(packed, engine.rewards([native, small.copy()], targets="pig"))


def test_rewards_echo_client_request_id(api: Api) -> None:
    rid = "contract-test-0123456789"
    ok = api.post(
        "/v1/rewards",
        json={"frames": [raw_frame(SMALL)], "target": "cow"},
        headers={"X-Request-ID": rid},
    )
    assert ok.status_code == 200 and ok.headers["x-request-id"] == rid
    bad = api.post(
        "/v1/rewards", json={"frames": [], "target": "cow"}, headers={"X-Request-ID": rid}
    )
    assert assert_error(bad, 422, "invalid_input")["request_id"] == rid
    missing = api.get("/v1/missing", headers={"X-Request-ID": rid})
    assert assert_error(missing, 404, "not_found")["request_id"] == rid


def test_rewards_request_ids_differ_between_requests(api: Api) -> None:
    ids = {api.get("/healthz").headers["x-request-id"] for _ in range(3)}
    assert len(ids) == 3


# ------------------------------------------------------- limits, overload, batching (in process)


def test_rewards_too_many_frames_is_413(run_app: Callable[..., Any]) -> None:
    def scenario(client: TestClient, _app: Any) -> None:
        five = [SMALL] * 5
        as_json = client.post(
            "/v1/rewards", json={"frames": [raw_frame(f) for f in five], "target": "cow"}
        )
        assert_error(as_json, 413, "payload_too_large", "5 frames", "4")
        block = client.post(
            "/v1/rewards", **packed_body({"frames": raw_block(five), "target": "cow"})
        )
        assert_error(block, 413, "payload_too_large", "5 frames")
        listed = client.post(
            "/v1/rewards",
            **packed_body(
                {
                    "frames": [{"raw": f.tobytes(), "shape": [8, 8, 3]} for f in five],
                    "target": "cow",
                }
            ),
        )
        assert_error(listed, 413, "payload_too_large", "5 frames")
        four = client.post(
            "/v1/rewards", **packed_body({"frames": raw_block(five[:4]), "target": "cow"})
        )
        assert four.status_code == 200, four.text

    run_app(
        scenario,
        limits={"max_frames_per_request": 4},
        batching={"max_queue_frames": 4, "max_batch_frames": 4},
    )


def test_rewards_body_over_limit_is_413(run_app: Callable[..., Any]) -> None:
    limit = 2048

    def chunks(count: int) -> Any:
        for _ in range(count):
            yield b" " * 512

    def scenario(client: TestClient, _app: Any) -> None:
        big = np.zeros((32, 32, 3), dtype=np.uint8)  # 3 KiB raw, 4 KiB as base64
        declared = client.post("/v1/rewards", json={"frames": [raw_frame(big)], "target": "cow"})
        assert_error(declared, 413, "payload_too_large", str(limit))
        packed = client.post(
            "/v1/rewards", **packed_body({"frames": raw_block([big]), "target": "cow"})
        )
        assert_error(packed, 413, "payload_too_large", str(limit))
        streamed = client.post(
            "/v1/rewards", content=chunks(8), headers={"Content-Type": "application/json"}
        )
        assert "content-length" not in streamed.request.headers
        assert_error(streamed, 413, "payload_too_large", str(limit))
        windows = np.zeros((4, 4, TINY_EMBED_DIM), dtype=np.float32)
        mineclip = client.post(
            "/v1/mineclip-rewards",
            **packed_body({"embeddings": window_block(windows), "prompt": "x"}),
        )
        assert_error(mineclip, 413, "payload_too_large", str(limit))
        small = client.post("/v1/rewards", json={"frames": [SMALL_RAW], "target": "cow"})
        assert small.status_code == 200, small.text

    run_app(scenario, limits={"max_body_bytes": limit})


def test_rewards_overload_is_503_with_retry_after(run_app: Callable[..., Any]) -> None:
    batch = frames(12)

    def scenario(client: TestClient, app: Any) -> list[httpx.Response]:
        bodies = [
            msgpack_post({"frames": raw_block([batch[i % 12]]), "target": "cow"}) for i in range(32)
        ]
        responses = all_at_once(client, bodies)
        assert app.state.service.batcher.stats.rejected >= 1
        return responses

    responses = run_app(
        scenario,
        batching={"max_batch_frames": 1, "max_queue_frames": 1, "max_wait_ms": 0},
        limits={"max_frames_per_request": 1},
    )
    statuses = [r.status_code for r in responses]
    assert set(statuses) <= {200, 503}, statuses
    assert 503 in statuses and 200 in statuses, statuses
    for response in responses:
        if response.status_code == 503:
            assert_error(response, 503, "overloaded", "queue")
            assert int(response.headers["retry-after"]) >= 1
        else:
            assert rewards_msgpack(response)["rewards"].shape == (1,)


def all_at_once(client: TestClient, bodies: list[dict[str, Any]]) -> list[httpx.Response]:
    """POST every body to /v1/rewards at once, from a thread each (lined up on a barrier): the
    in-process app sees them together, as a server sees concurrent clients."""
    ready = threading.Barrier(len(bodies))

    def post(body: dict[str, Any]) -> httpx.Response:
        ready.wait(timeout=30)
        return client.post("/v1/rewards", **body)

    with ThreadPoolExecutor(len(bodies)) as pool:
        return list(pool.map(post, bodies))


TARGET_CYCLE = ("cow", "pig", "sheep", "grass")


def _concurrent_request(index: int, frame: np.ndarray) -> tuple[dict[str, Any], Callable[..., Any]]:
    """Alternate the wire forms so batching merges requests of different encodings."""
    target = TARGET_CYCLE[index % len(TARGET_CYCLE)]
    if index % 2:
        return msgpack_post({"frames": raw_block([frame]), "target": target}), rewards_msgpack
    return {"json": {"frames": [png_frame(frame)], "target": target}}, rewards_json


def test_rewards_batching_is_invariant_under_concurrency(
    run_app: Callable[..., Any], engine: RewardEngine
) -> None:
    batch = frames(12)
    requests = [_concurrent_request(i, f) for i, f in enumerate(batch)]

    def scenario(client: TestClient, app: Any) -> None:
        alone = [parse(client.post("/v1/rewards", **req)) for req, parse in requests]
        stats = app.state.service.batcher.stats
        batches_before = stats.batches
        together = all_at_once(client, [req for req, _ in requests])
        assert stats.batches - batches_before < len(requests), "no batch merged two requests"
        for (_, parse), single, response in zip(requests, alone, together, strict=True):
            merged = parse(response)
            assert merged["targets"] == single["targets"]
            np.testing.assert_allclose(merged["rewards"], single["rewards"], atol=ATOL, rtol=0)
            np.testing.assert_allclose(merged["maps"], single["maps"], atol=ATOL, rtol=0)
        expected = engine.rewards(batch, targets=[TARGET_CYCLE[i % 4] for i in range(12)])
        np.testing.assert_allclose(
            np.concatenate([s["maps"] for s in alone]), expected.maps, atol=ATOL, rtol=0
        )
        text = client.get("/metrics").text
        singles = metric_value(text, "reward_batch_frames_bucket", le="1.0")
        assert metric_value(text, "reward_batch_frames_count") > singles, "no batch had > 1 frame"

    run_app(scenario, batching={"max_wait_ms": 20})


@pytest.mark.slow
def test_server_concurrent_requests_match_sequential(server_api: ServerApi) -> None:
    """A real uvicorn process under concurrent clients answers each as if it were alone."""
    batch = frames(8)
    requests = [_concurrent_request(i, f) for i, f in enumerate(batch)]
    alone = [parse(server_api.post("/v1/rewards", **req)) for req, parse in requests]
    ready = threading.Barrier(len(requests))  # connected first, then all post at once

    def one(item: tuple[dict[str, Any], Callable[..., Any]]) -> dict[str, Any]:
        request, parse = item
        with httpx.Client(base_url=server_api.base_url, timeout=30) as client:
            assert client.get("/healthz").status_code == 200
            ready.wait(timeout=30)
            return parse(client.post("/v1/rewards", **request))

    batches_before = metric_value(server_api.get("/metrics").text, "reward_batch_frames_count")
    with ThreadPoolExecutor(max_workers=len(requests)) as pool:
        together = list(pool.map(one, requests))
    batches = (
        metric_value(server_api.get("/metrics").text, "reward_batch_frames_count") - batches_before
    )
    assert batches < len(requests), "no batch merged two requests"
    for single, merged in zip(alone, together, strict=True):
        assert merged["targets"] == single["targets"]
        np.testing.assert_allclose(merged["rewards"], single["rewards"], atol=ATOL, rtol=0)
        np.testing.assert_allclose(merged["maps"], single["maps"], atol=ATOL, rtol=0)
