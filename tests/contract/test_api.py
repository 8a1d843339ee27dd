"""The v1 wire contract (DESIGN.md "Wire contract"), against the in-process app and a real server.

Numbers are checked against the in-process ``RewardEngine`` (same synthetic weights, same frames):
the HTTP layer may only decode, batch and encode, never change a result.
"""

from __future__ import annotations

import asyncio
import re
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import cv2
import httpx
import msgpack
import numpy as np
import pytest

from reward_service.engine import RewardEngine, RewardResult
from reward_service.overlay import render_overlay

from .conftest import Api, ServerApi
from .helpers import (
    MSGPACK,
    assert_error,
    b64,
    block_array,
    decode_rgb,
    frames,
    jpeg_bytes,
    packb,
    png_bytes,
    png_claiming,
    png_frame,
    raw_block,
    raw_frame,
    rewards_json,
    rewards_msgpack,
)

ATOL = 1e-6
GRID = (10, 16)
TINY_EMBED_DIM = 32
SMALL = np.full((8, 8, 3), 127, dtype=np.uint8)
SYNTHETIC_HEADER = ("X-Reward-Weights", "synthetic")
PIPELINE_PROMPT = "a cow in the grass"
LABEL_ROWS = 22  # the overlay's top band: target, reward and max printed in text


def assert_same(got: dict[str, Any], expected: RewardResult, *, maps: bool = True) -> None:
    """An HTTP reply carries exactly the engine's rewards, targets and (optionally) maps."""
    assert got["targets"] == expected.targets
    np.testing.assert_allclose(got["rewards"], expected.rewards, atol=ATOL, rtol=0)
    if maps:
        assert got["maps"] is not None and got["maps"].shape == expected.maps.shape
        np.testing.assert_allclose(got["maps"], expected.maps, atol=ATOL, rtol=0)


def assert_synthetic(response: httpx.Response, body: dict[str, Any]) -> None:
    """Untrained weights are announced in the body and in a header."""
    assert body["model"]["synthetic"] is True
    assert body["model"]["weights"] == "synthetic"
    assert body["model"]["name"] and body["model"]["fingerprint"]
    assert body["warning"] and "synthetic" in body["warning"].lower()
    assert response.headers.get(SYNTHETIC_HEADER[0]) == SYNTHETIC_HEADER[1]


def msgpack_post(payload: dict[str, Any], *, reply: str = "msgpack") -> dict[str, Any]:
    headers = {"Content-Type": MSGPACK}
    if reply == "msgpack":
        headers["Accept"] = MSGPACK
    return {"content": packb(payload), "headers": headers}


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


# ------------------------------------------------------------------- other endpoints


def test_targets_resolves_object_centric_instruction(api: Api, engine: RewardEngine) -> None:
    response = api.post("/v1/targets", json={"instruction": "hunt a cow"})
    assert response.status_code == 200, response.text
    assert response.json() == {"target": "cow", "object_centric": True, "source": "rules"}
    wool = api.post("/v1/targets", json={"instruction": "obtain wool with shears"}).json()
    expected = engine.resolve("obtain wool with shears")
    assert wool == {
        "target": expected.target,
        "object_centric": expected.object_centric,
        "source": expected.source,
    }


def test_targets_reports_non_object_centric_task(api: Api) -> None:
    response = api.post("/v1/targets", json={"instruction": "craft a wooden sword"})
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["target"] is None and body["object_centric"] is False
    assert body["source"] in {"rules", "llm"}


def prompt_windows(engine: RewardEngine, prompt: str) -> np.ndarray:
    """Three windows [3, 4, E] near the prompt's own text embedding, at growing noise levels.

    Random windows and the real frames' windows lose to the 31 default negatives on the tiny
    model (reward exactly 0), which would let a service that drops the negatives pass; these beat
    chance by different margins, so every expected reward is non-zero and distinct.
    """
    text = engine.prompt_embeddings.features([prompt])[0]  # [E]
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


def test_model_describes_the_loaded_weights(api: Api, engine: RewardEngine) -> None:
    response = api.get("/v1/model")
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["grid"] == list(GRID)
    assert body["synthetic"] is True and body["weights"] == "synthetic"
    assert body["warning"] and "synthetic" in body["warning"].lower()
    assert body["ready"] is True
    assert body["name"] == engine.info.name == "mineclip-tiny"
    assert body["fingerprint"] == engine.info.fingerprint
    assert body["embed_dim"] == TINY_EMBED_DIM
    assert body["vocabulary_size"] == 66
    assert body["device"] == "cpu" and body["dtype"] == "float32"
    assert isinstance(body["pad_embedding"], list) and len(body["pad_embedding"]) == TINY_EMBED_DIM
    np.testing.assert_allclose(body["pad_embedding"], engine.pad_embedding(), atol=ATOL, rtol=0)


def test_healthz_is_ok(api: Api) -> None:
    response = api.get("/healthz")
    assert response.status_code == 200 and response.json() == {"status": "ok"}


def test_readyz_is_ready_after_warm_up(api: Api) -> None:
    response = api.get("/readyz")
    assert response.status_code == 200 and response.json() == {"status": "ready"}


def _metric(text: str, name: str, **labels: str) -> float:
    """The value of one sample in Prometheus text (labels must match exactly those given)."""
    total = None
    for line in text.splitlines():
        match = re.fullmatch(r"([a-zA-Z_:][\w:]*)(?:\{(.*)\})? (\S+)", line)
        if not match or match.group(1) != name:
            continue
        found = dict(re.findall(r'(\w+)="([^"]*)"', match.group(2) or ""))
        if all(found.get(k) == v for k, v in labels.items()):
            total = (total or 0.0) + float(match.group(3))
    assert total is not None, f"no sample {name}{labels} in /metrics"
    return total


def test_metrics_count_requests_and_batches(api: Api) -> None:
    ok = api.post("/v1/rewards", json={"frames": [raw_frame(SMALL)] * 2, "target": "cow"})
    assert ok.status_code == 200
    api.post("/v1/rewards", json={"frames": [], "target": "cow"})
    response = api.get("/metrics")
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/plain")
    text = response.text
    assert "reward_http_requests_total" in text and "reward_batch_frames" in text
    served = _metric(
        text, "reward_http_requests_total", route="/v1/rewards", method="POST", status="200"
    )
    refused = _metric(
        text, "reward_http_requests_total", route="/v1/rewards", method="POST", status="422"
    )
    assert served >= 1 and refused >= 1
    assert _metric(text, "reward_batch_frames_count") >= 1
    assert _metric(text, "reward_batch_frames_sum") >= 2
    assert _metric(text, "reward_frames_total") >= 2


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


# ----------------------------------------------------------------------------- errors


def _json(body: Any) -> dict[str, Any]:
    return {"json": body}


def _packed(payload: Any) -> dict[str, Any]:
    return {"content": packb(payload), "headers": {"Content-Type": MSGPACK}}


def _bytes(content: bytes, content_type: str) -> dict[str, Any]:
    return {"content": content, "headers": {"Content-Type": content_type}}


SMALL_RAW = raw_frame(SMALL)
SMALL_BLOCK = raw_block([SMALL])
HUGE = 100_000

Case = tuple[dict[str, Any], int, str | set[str], tuple[str, ...]]

REWARDS_ERRORS: dict[str, Case] = {
    "empty_frames_json": (
        _json({"frames": [], "target": "cow"}),
        422,
        "invalid_input",
        ("frames",),
    ),
    "missing_frames_json": (_json({"target": "cow"}), 422, "invalid_input", ("frames",)),
    "empty_frames_msgpack_list": (
        _packed({"frames": [], "target": "cow"}),
        422,
        "invalid_input",
        ("frames", "empty"),
    ),
    "empty_frames_msgpack_block": (
        _packed({"frames": {"data": b"", "shape": [0, 8, 8, 3]}, "target": "cow"}),
        422,
        "invalid_input",
        ("empty",),
    ),
    "missing_frames_msgpack": (_packed({"target": "cow"}), 422, "invalid_input", ("frames",)),
    "undecodable_png": (
        _json(
            {"frames": [{"png": b64(png_claiming(16, 16) + b"not pixels" * 8)}], "target": "cow"}
        ),
        422,
        "invalid_input",
        ("frames[0]", "decode", "png"),
    ),
    "not_a_png": (
        _json({"frames": [{"png": b64(b"GIF89a" + bytes(64))}], "target": "cow"}),
        422,
        "invalid_input",
        ("frames[0]", "not a png"),
    ),
    "not_a_jpeg": (
        _json({"frames": [{"jpeg": b64(b"\x89PNG" + bytes(64))}], "target": "cow"}),
        422,
        "invalid_input",
        ("frames[0]", "jpeg"),
    ),
    "undecodable_png_msgpack": (
        _packed({"frames": [{"png": png_claiming(16, 16) + b"junk"}], "target": "cow"}),
        422,
        "invalid_input",
        ("frames[0]", "png"),
    ),
    "bad_base64_png": (
        _json({"frames": [{"png": "this is *not* base64!"}], "target": "cow"}),
        422,
        "invalid_input",
        ("frames[0].png", "base64"),
    ),
    "bad_base64_raw": (
        _json({"frames": [{"raw": "@@@@", "shape": [8, 8, 3]}], "target": "cow"}),
        422,
        "invalid_input",
        ("frames[0].raw", "base64"),
    ),
    "raw_bytes_shape_mismatch": (
        _json({"frames": [{"raw": b64(bytes(100)), "shape": [8, 8, 3]}], "target": "cow"}),
        422,
        "invalid_input",
        ("100 bytes", "[8, 8, 3]"),
    ),
    "raw_bytes_shape_mismatch_msgpack_block": (
        _packed({"frames": {"data": bytes(100), "shape": [1, 8, 8, 3]}, "target": "cow"}),
        422,
        "invalid_input",
        ("100 bytes", "shape"),
    ),
    "wrong_channel_count": (
        _json({"frames": [{"raw": b64(bytes(8 * 8 * 4)), "shape": [8, 8, 4]}], "target": "cow"}),
        422,
        "invalid_input",
        ("3 channels",),
    ),
    "wrong_channel_count_msgpack_block": (
        _packed({"frames": {"data": bytes(8 * 8 * 4), "shape": [1, 8, 8, 4]}, "target": "cow"}),
        422,
        "invalid_input",
        ("3 channels",),
    ),
    "two_dimensional_raw_shape": (
        _json({"frames": [{"raw": b64(bytes(64)), "shape": [8, 8]}], "target": "cow"}),
        422,
        "invalid_input",
        ("shape",),
    ),
    "batch_shape_in_single_raw_frame": (
        _packed({"frames": [{"raw": SMALL.tobytes(), "shape": [1, 8, 8, 3]}], "target": "cow"}),
        422,
        "invalid_input",
        ("[h, w, 3]",),
    ),
    "raw_without_shape": (
        _json({"frames": [{"raw": SMALL_RAW["raw"]}], "target": "cow"}),
        422,
        "invalid_input",
        ("shape",),
    ),
    "two_encodings_in_one_frame": (
        _json({"frames": [{**SMALL_RAW, "png": b64(png_bytes(SMALL))}], "target": "cow"}),
        422,
        "invalid_input",
        ("exactly one of png, jpeg or raw",),
    ),
    "not_object_centric": (
        _json({"frames": [SMALL_RAW], "instruction": "craft a wooden sword"}),
        422,
        "not_object_centric",
        ("craft a wooden sword", "object-centric"),
    ),
    "not_object_centric_per_frame": (
        _json({"frames": [SMALL_RAW] * 2, "instructions": ["hunt a cow", "craft a wooden sword"]}),
        422,
        "not_object_centric",
        ("craft a wooden sword",),
    ),
    "not_object_centric_msgpack": (
        _packed({"frames": SMALL_BLOCK, "instruction": "craft a wooden sword"}),
        422,
        "not_object_centric",
        ("object-centric",),
    ),
    "instruction_and_target": (
        _json({"frames": [SMALL_RAW], "instruction": "hunt a cow", "target": "cow"}),
        422,
        "invalid_input",
        ("exactly one of", "instruction", "target"),
    ),
    "no_instruction_or_target": (
        _json({"frames": [SMALL_RAW]}),
        422,
        "invalid_input",
        ("exactly one of",),
    ),
    "instruction_and_target_msgpack": (
        _packed({"frames": SMALL_BLOCK, "instruction": "hunt a cow", "targets": ["cow"]}),
        422,
        "invalid_input",
        ("exactly one of",),
    ),
    "targets_count_mismatch": (
        _json({"frames": [SMALL_RAW], "targets": ["cow", "pig"]}),
        422,
        "invalid_input",
        ("2 targets", "1 frames"),
    ),
    "instructions_count_mismatch": (
        _packed({"frames": raw_block([SMALL] * 3), "instructions": ["hunt a cow"]}),
        422,
        "invalid_input",
        ("1 instructions", "3 frames"),
    ),
    "empty_target": (
        _json({"frames": [SMALL_RAW], "target": ""}),
        422,
        "invalid_input",
        ("empty",),
    ),
    "blank_instruction": (
        _json({"frames": [SMALL_RAW], "instruction": "   "}),
        422,
        {"invalid_input", "not_object_centric"},
        ("instruction",),
    ),
    "unknown_kernel": (
        _json({"frames": [SMALL_RAW], "target": "cow", "options": {"kernel": "gaussian_fat"}}),
        422,
        {"invalid_input", "unknown_option"},
        ("kernel", "gaussian"),
    ),
    "unknown_kernel_msgpack": (
        _packed({"frames": SMALL_BLOCK, "target": "cow", "options": {"kernel": "box"}}),
        422,
        {"invalid_input", "unknown_option"},
        ("kernel",),
    ),
    "binarize_out_of_range": (
        _json({"frames": [SMALL_RAW], "target": "cow", "options": {"binarize": 1.5}}),
        422,
        "invalid_input",
        ("binarize",),
    ),
    "vocabulary_without_competitors": (
        _json({"frames": [SMALL_RAW], "target": "cow", "options": {"vocabulary": ["cow"]}}),
        422,
        "invalid_input",
        ("vocabulary",),
    ),
    "unknown_field": (
        _json({"frames": [SMALL_RAW], "target": "cow", "colour": "red"}),
        422,
        "invalid_input",
        ("colour",),
    ),
    "unknown_option": (
        _json({"frames": [SMALL_RAW], "target": "cow", "options": {"sigma": 2.0}}),
        422,
        "invalid_input",
        ("options.sigma",),
    ),
    "unknown_frame_field": (
        _json({"frames": [{**SMALL_RAW, "dtype": "uint8"}], "target": "cow"}),
        422,
        "invalid_input",
        ("dtype",),
    ),
    "unknown_field_msgpack": (
        _packed({"frames": SMALL_BLOCK, "target": "cow", "colour": "red"}),
        422,
        "invalid_input",
        ("colour",),
    ),
    "huge_png_header": (
        _json({"frames": [{"png": b64(png_claiming(HUGE, HUGE))}], "target": "cow"}),
        413,
        "payload_too_large",
        ("frames[0]", "100000", "pixels"),
    ),
    "huge_png_header_msgpack": (
        _packed({"frames": [{"png": png_claiming(HUGE, 200)}], "target": "cow"}),
        413,
        "payload_too_large",
        ("pixels",),
    ),
    "huge_raw_shape": (
        _json({"frames": [{"raw": b64(bytes(3)), "shape": [HUGE, HUGE, 3]}], "target": "cow"}),
        413,
        "payload_too_large",
        ("pixels",),
    ),
    "huge_msgpack_block_shape": (
        _packed({"frames": {"data": bytes(3), "shape": [1, HUGE, HUGE, 3]}, "target": "cow"}),
        413,
        "payload_too_large",
        ("pixels",),
    ),
    "text_content_type": (
        _bytes(b'{"frames": [], "target": "cow"}', "text/plain"),
        415,
        "unsupported_media_type",
        ("text/plain",),
    ),
    "form_content_type": (
        _bytes(b"target=cow", "application/x-www-form-urlencoded"),
        415,
        "unsupported_media_type",
        ("content-type",),
    ),
    "invalid_json": (
        _bytes(b'{"frames": [{"png": ', "application/json"),
        422,
        "invalid_input",
        ("json",),
    ),
    "json_not_an_object": (_bytes(b"[1, 2, 3]", "application/json"), 422, "invalid_input", ()),
    "invalid_msgpack": (_bytes(b"\xc1\xc1", MSGPACK), 422, "invalid_input", ("msgpack",)),
    "truncated_msgpack": (
        _bytes(packb({"frames": SMALL_BLOCK, "target": "cow"})[:-40], MSGPACK),
        422,
        "invalid_input",
        ("msgpack",),
    ),
    "msgpack_not_a_map": (_bytes(packb([1, 2]), MSGPACK), 422, "invalid_input", ("map",)),
    "msgpack_block_data_as_text": (
        _packed({"frames": {"data": "AAAA", "shape": [1, 1, 1, 3]}, "target": "cow"}),
        422,
        "invalid_input",
        ("bytes",),
    ),
}


@pytest.mark.parametrize("case", list(REWARDS_ERRORS.values()), ids=list(REWARDS_ERRORS))
def test_rewards_rejects_bad_input_with_envelope(api: Api, case: Case) -> None:
    request, status, code, needles = case
    assert_error(api.post("/v1/rewards", **request), status, code, *needles)


def _window_block(array: np.ndarray) -> dict[str, Any]:
    data = np.ascontiguousarray(array, dtype="<f4")
    return {"data": data.tobytes(), "shape": list(data.shape)}


ZEROS = [[[0.0] * TINY_EMBED_DIM]]

MINECLIP_ERRORS: dict[str, Case] = {
    "wrong_embedding_width": (
        _json({"embeddings": [[[0.0] * 31]], "prompt": "hunt a cow"}),
        422,
        "invalid_input",
        (str(TINY_EMBED_DIM),),
    ),
    "ragged_windows": (
        _json({"embeddings": [ZEROS[0], ZEROS[0] * 2], "prompt": "hunt a cow"}),
        422,
        "invalid_input",
        ("same t",),
    ),
    "window_too_long": (
        _json({"embeddings": [ZEROS[0] * 33], "prompt": "hunt a cow"}),
        422,
        "invalid_input",
        ("window length",),
    ),
    "no_windows": (
        _json({"embeddings": [], "prompt": "hunt a cow"}),
        422,
        "invalid_input",
        ("embeddings",),
    ),
    "empty_prompt": (_json({"embeddings": ZEROS, "prompt": ""}), 422, "invalid_input", ("prompt",)),
    "missing_prompt": (_json({"embeddings": ZEROS}), 422, "invalid_input", ("prompt",)),
    "unknown_field": (
        _json({"embeddings": ZEROS, "prompt": "hunt a cow", "temperature": 1.0}),
        422,
        "invalid_input",
        ("temperature",),
    ),
    "nan_embeddings_msgpack": (
        _packed(
            {"embeddings": _window_block(np.full((1, 2, TINY_EMBED_DIM), np.nan)), "prompt": "x"}
        ),
        422,
        "invalid_input",
        ("nan",),
    ),
    "block_size_mismatch_msgpack": (
        _packed({"embeddings": {"data": bytes(8), "shape": [1, 1, TINY_EMBED_DIM]}, "prompt": "x"}),
        422,
        "invalid_input",
        ("bytes",),
    ),
    "nested_lists_in_msgpack": (
        _packed({"embeddings": ZEROS, "prompt": "hunt a cow"}),
        422,
        "invalid_input",
        ("embeddings",),
    ),
    "text_content_type": (
        _bytes(b'{"embeddings": [], "prompt": "x"}', "text/plain"),
        415,
        "unsupported_media_type",
        ("text/plain",),
    ),
    "invalid_json": (_bytes(b"{", "application/json"), 422, "invalid_input", ("json",)),
    "invalid_msgpack": (_bytes(b"\xc1", MSGPACK), 422, "invalid_input", ("msgpack",)),
}


@pytest.mark.parametrize("case", list(MINECLIP_ERRORS.values()), ids=list(MINECLIP_ERRORS))
def test_mineclip_rewards_rejects_bad_input_with_envelope(api: Api, case: Case) -> None:
    request, status, code, needles = case
    assert_error(api.post("/v1/mineclip-rewards", **request), status, code, *needles)


OTHER_ERRORS: dict[str, tuple[str, str, dict[str, Any], int, str, tuple[str, ...]]] = {
    "targets_empty_instruction": (
        "POST",
        "/v1/targets",
        _json({"instruction": ""}),
        422,
        "invalid_input",
        ("instruction",),
    ),
    "targets_unknown_field": (
        "POST",
        "/v1/targets",
        _json({"instruction": "hunt a cow", "target": "cow"}),
        422,
        "invalid_input",
        ("target",),
    ),
    "targets_invalid_json": (
        "POST",
        "/v1/targets",
        _bytes(b'{"instruction": ', "application/json"),
        422,
        "invalid_input",
        ("json",),
    ),
    "visualize_not_object_centric": (
        "POST",
        "/v1/visualize",
        _json({"frame": SMALL_RAW, "instruction": "craft a wooden sword"}),
        422,
        "not_object_centric",
        ("object-centric",),
    ),
    "visualize_instruction_and_target": (
        "POST",
        "/v1/visualize",
        _json({"frame": SMALL_RAW, "instruction": "hunt a cow", "target": "cow"}),
        422,
        "invalid_input",
        ("exactly one of",),
    ),
    "visualize_undecodable_png": (
        "POST",
        "/v1/visualize",
        _json({"frame": {"png": b64(png_claiming(16, 16))}, "target": "cow"}),
        422,
        "invalid_input",
        ("png",),
    ),
    "visualize_huge_png_header": (
        "POST",
        "/v1/visualize",
        _json({"frame": {"png": b64(png_claiming(HUGE, HUGE))}, "target": "cow"}),
        413,
        "payload_too_large",
        ("pixels",),
    ),
    "unknown_route": ("GET", "/v1/nothing-here", {}, 404, "not_found", ()),
    "unknown_route_post": ("POST", "/v2/rewards", _json({}), 404, "not_found", ()),
    "rewards_wrong_method": ("GET", "/v1/rewards", {}, 405, "method_not_allowed", ()),
    "model_wrong_method": ("DELETE", "/v1/model", {}, 405, "method_not_allowed", ()),
    "healthz_wrong_method": ("POST", "/healthz", {}, 405, "method_not_allowed", ()),
}


@pytest.mark.parametrize("case", list(OTHER_ERRORS.values()), ids=list(OTHER_ERRORS))
def test_errors_use_envelope_on_every_route(api: Api, case: tuple[Any, ...]) -> None:
    method, path, request, status, code, needles = case
    response = api.request(method, path, **request)
    assert_error(response, status, code, *needles)
    if status == 405:
        assert response.headers.get("allow"), response.headers


# ------------------------------------------------------- limits, overload, batching (in process)


def test_rewards_too_many_frames_is_413(run_app: Callable[..., Any]) -> None:
    async def scenario(client: httpx.AsyncClient, _app: Any) -> None:
        five = [SMALL] * 5
        as_json = await client.post(
            "/v1/rewards", json={"frames": [raw_frame(f) for f in five], "target": "cow"}
        )
        assert_error(as_json, 413, "payload_too_large", "5 frames", "4")
        block = await client.post(
            "/v1/rewards", **_packed({"frames": raw_block(five), "target": "cow"})
        )
        assert_error(block, 413, "payload_too_large", "5 frames")
        listed = await client.post(
            "/v1/rewards",
            **_packed(
                {
                    "frames": [{"raw": f.tobytes(), "shape": [8, 8, 3]} for f in five],
                    "target": "cow",
                }
            ),
        )
        assert_error(listed, 413, "payload_too_large", "5 frames")
        four = await client.post(
            "/v1/rewards", **_packed({"frames": raw_block(five[:4]), "target": "cow"})
        )
        assert four.status_code == 200, four.text

    run_app(
        scenario,
        limits={"max_frames_per_request": 4},
        batching={"max_queue_frames": 4, "max_batch_frames": 4},
    )


def test_rewards_body_over_limit_is_413(run_app: Callable[..., Any]) -> None:
    limit = 2048

    async def chunks(count: int) -> Any:
        for _ in range(count):
            yield b" " * 512

    async def scenario(client: httpx.AsyncClient, _app: Any) -> None:
        big = np.zeros((32, 32, 3), dtype=np.uint8)  # 3 KiB raw, 4 KiB as base64
        declared = await client.post(
            "/v1/rewards", json={"frames": [raw_frame(big)], "target": "cow"}
        )
        assert_error(declared, 413, "payload_too_large", str(limit))
        packed = await client.post(
            "/v1/rewards", **_packed({"frames": raw_block([big]), "target": "cow"})
        )
        assert_error(packed, 413, "payload_too_large", str(limit))
        streamed = await client.post(
            "/v1/rewards", content=chunks(8), headers={"Content-Type": "application/json"}
        )
        assert "content-length" not in streamed.request.headers
        assert_error(streamed, 413, "payload_too_large", str(limit))
        windows = np.zeros((4, 4, TINY_EMBED_DIM), dtype=np.float32)
        mineclip = await client.post(
            "/v1/mineclip-rewards", **_packed({"embeddings": _window_block(windows), "prompt": "x"})
        )
        assert_error(mineclip, 413, "payload_too_large", str(limit))
        small = await client.post("/v1/rewards", json={"frames": [SMALL_RAW], "target": "cow"})
        assert small.status_code == 200, small.text

    run_app(scenario, limits={"max_body_bytes": limit})


def test_unhandled_error_is_500_counted_and_keeps_its_request_id(
    run_app: Callable[..., Any],
) -> None:
    """A bug inside a route (not a domain error) still gets the envelope, the caller's request
    id, a 500 in the request counter, and leaves the in-flight gauge at 0."""

    async def boom(*_args: Any, **_kwargs: Any) -> Any:
        raise RuntimeError("simulated bug")

    async def scenario(_client: httpx.AsyncClient, app: Any) -> tuple[httpx.Response, str]:
        app.state.service.rewards = boom
        transport = httpx.ASGITransport(app=app, raise_app_exceptions=False)
        async with httpx.AsyncClient(transport=transport, base_url="http://t") as client:
            response = await client.post(
                "/v1/rewards",
                json={"frames": [SMALL_RAW], "target": "cow"},
                headers={"X-Request-ID": "bug-1"},
            )
            return response, (await client.get("/metrics")).text

    response, metrics = run_app(scenario)
    error = assert_error(response, 500, "internal_error")
    assert error["request_id"] == "bug-1" and "simulated bug" not in response.text
    assert response.headers["x-request-id"] == "bug-1"
    assert _metric(metrics, "reward_http_requests_total", route="/v1/rewards", status="500") == 1
    assert _metric(metrics, "reward_in_flight_requests") == 1  # only the /metrics call itself


def test_visualize_body_over_limit_is_413(run_app: Callable[..., Any]) -> None:
    async def scenario(client: httpx.AsyncClient, _app: Any) -> httpx.Response:
        frame = raw_frame(np.zeros((32, 32, 3), dtype=np.uint8))
        return await client.post("/v1/visualize", json={"frame": frame, "target": "cow"})

    response = run_app(scenario, limits={"max_body_bytes": 2048})
    assert_error(response, 413, "payload_too_large")


def test_targets_wrong_content_type_is_415(run_app: Callable[..., Any]) -> None:
    async def scenario(client: httpx.AsyncClient, _app: Any) -> httpx.Response:
        return await client.post(
            "/v1/targets", content=b"instruction=hunt", headers={"content-type": "text/plain"}
        )

    assert_error(run_app(scenario), 415, "unsupported_media_type")


def test_targets_body_over_limit_is_413(run_app: Callable[..., Any]) -> None:
    async def scenario(client: httpx.AsyncClient, _app: Any) -> httpx.Response:
        return await client.post("/v1/targets", json={"instruction": "hunt a cow " * 300})

    assert_error(run_app(scenario, limits={"max_body_bytes": 2048}), 413, "payload_too_large")


def test_rewards_overload_is_503_with_retry_after(run_app: Callable[..., Any]) -> None:
    batch = frames(12)

    async def scenario(client: httpx.AsyncClient, app: Any) -> list[httpx.Response]:
        requests = [
            client.post(
                "/v1/rewards",
                **msgpack_post({"frames": raw_block([batch[i % 12]]), "target": "cow"}),
            )
            for i in range(32)
        ]
        responses = await asyncio.gather(*requests)
        assert app.state.service.batcher.stats.rejected >= 1
        return list(responses)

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

    async def scenario(client: httpx.AsyncClient, app: Any) -> None:
        alone = [parse(await client.post("/v1/rewards", **req)) for req, parse in requests]
        stats = app.state.service.batcher.stats
        batches_before = stats.batches
        together = await asyncio.gather(*(client.post("/v1/rewards", **req) for req, _ in requests))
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
        text = (await client.get("/metrics")).text
        singles = _metric(text, "reward_batch_frames_bucket", le="1.0")
        assert _metric(text, "reward_batch_frames_count") > singles, "no batch had > 1 frame"

    run_app(scenario, batching={"max_wait_ms": 20})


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

    batches_before = _metric(server_api.get("/metrics").text, "reward_batch_frames_count")
    with ThreadPoolExecutor(max_workers=len(requests)) as pool:
        together = list(pool.map(one, requests))
    batches = _metric(server_api.get("/metrics").text, "reward_batch_frames_count") - batches_before
    assert batches < len(requests), "no batch merged two requests"
    for single, merged in zip(alone, together, strict=True):
        assert merged["targets"] == single["targets"]
        np.testing.assert_allclose(merged["rewards"], single["rewards"], atol=ATOL, rtol=0)
        np.testing.assert_allclose(merged["maps"], single["maps"], atol=ATOL, rtol=0)
