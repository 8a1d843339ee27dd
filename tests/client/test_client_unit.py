"""Unit tests of reward_client over ``httpx.MockTransport``: retries, failover, errors, encoding.

No server here: each test's handler plays the service (its error envelope, its msgpack blocks),
so retry and failover decisions can be checked call by call and fast.
"""

from __future__ import annotations

import asyncio
import base64
import itertools
import json
import subprocess
import sys
import time
import types
from collections.abc import Callable

import httpx
import msgpack
import numpy as np
import pytest

import reward_client
from reward_client import (
    AsyncRewardClient,
    BadRequestError,
    NotObjectCentricError,
    PayloadTooLargeError,
    RetryPolicy,
    RewardClient,
    RewardClientError,
    ServerError,
    UnauthorizedError,
    UnavailableError,
)

MSGPACK = "application/msgpack"
URL = "http://reward.test"
FAST = RetryPolicy(max_attempts=4, backoff_s=0.001, max_backoff_s=0.01, jitter=0.0)
MODEL = {"name": "mineclip-tiny", "fingerprint": "synthetic:0", "weights": "synthetic"}

Handler = Callable[[httpx.Request], httpx.Response]


def frames(count: int = 2) -> np.ndarray:
    rng = np.random.default_rng(count)
    return rng.integers(0, 256, (count, 160, 256, 3), dtype=np.uint8)


def block(array: np.ndarray) -> dict:
    array = np.ascontiguousarray(array, dtype="<f4")
    return {"data": array.tobytes(), "shape": list(array.shape), "dtype": "<f4"}


def ok_response(count: int = 2, targets: list[str] | None = None) -> httpx.Response:
    """A /v1/rewards answer as the service writes it with ``Accept: application/msgpack``."""
    rewards = np.arange(count, dtype=np.float32) / 10
    maps = np.full((count, 10, 16), 0.25, np.float32)
    payload = {
        "rewards": block(rewards),
        "maps": block(maps),
        "embeddings": None,
        "targets": targets or ["cow"] * count,
        "model": {**MODEL, "synthetic": True},
        "warning": "synthetic",
        "timings_ms": {"total": 1.0},
    }
    return httpx.Response(200, content=msgpack.packb(payload), headers={"Content-Type": MSGPACK})


def error_response(
    status: int, code: str, message: str = "nope", headers: dict | None = None
) -> httpx.Response:
    envelope = {
        "error": {"code": code, "message": message, "details": {"why": code}, "request_id": "r-1"}
    }
    return httpx.Response(status, json=envelope, headers=headers)


class Recorder:
    """A MockTransport handler that answers from a script and remembers every request.

    ``GET /v1/model`` (which the client reads once before its first frames) is answered aside
    from the script — by ``model`` when given, else with a 404 as a server that describes no
    limits — and kept in ``model_requests``, not ``requests``.
    """

    def __init__(
        self, *answers: httpx.Response | Exception | Handler, model: dict | None = None
    ) -> None:
        self.answers = list(answers)
        self.model = model
        self.requests: list[httpx.Request] = []
        self.model_requests: list[httpx.Request] = []
        self.times: list[float] = []

    def __call__(self, request: httpx.Request) -> httpx.Response:
        if request.url.path == "/v1/model":
            self.model_requests.append(request)
            if self.model is None:
                return error_response(404, "not_found", "no such route")
            return httpx.Response(200, json=self.model)
        self.requests.append(request)
        self.times.append(time.monotonic())
        index = min(len(self.requests), len(self.answers)) - 1
        answer = self.answers[index]
        if isinstance(answer, Exception):
            raise answer
        if callable(answer) and not isinstance(answer, httpx.Response):
            return answer(request)
        return answer

    def gaps(self) -> list[float]:
        return [b - a for a, b in itertools.pairwise(self.times)]


def make_client(handler: Handler, **kwargs) -> RewardClient:
    kwargs.setdefault("retry", FAST)
    return RewardClient(
        kwargs.pop("base_url", URL), transport=httpx.MockTransport(handler), **kwargs
    )


def refused(message: str = "connection refused") -> httpx.ConnectError:
    return httpx.ConnectError(message)


# --------------------------------------------------------------------------- RetryPolicy


def test_retry_policy_delay_doubles_and_is_capped():
    policy = RetryPolicy(backoff_s=0.001, max_backoff_s=0.01, jitter=0.0)
    assert [policy.delay(a) for a in range(5)] == pytest.approx([0.001, 0.002, 0.004, 0.008, 0.01])


def test_retry_policy_delay_honours_retry_after_up_to_the_cap():
    policy = RetryPolicy(backoff_s=0.001, max_backoff_s=0.01, jitter=0.0)
    assert policy.delay(0, retry_after_s=0.005) == pytest.approx(0.005)
    assert policy.delay(0, retry_after_s=30.0) == pytest.approx(0.01)  # capped
    assert policy.delay(3, retry_after_s=0.0) == pytest.approx(0.008)  # never below backoff


def test_retry_policy_jitter_stays_within_bounds():
    policy = RetryPolicy(backoff_s=0.1, max_backoff_s=1.0, jitter=0.25)
    delays = [policy.delay(0) for _ in range(200)]
    assert min(delays) >= 0.075 and max(delays) <= 0.125


# --------------------------------------------------------------------------- retries


def test_rewards_retries_503_and_honours_retry_after():
    busy = error_response(503, "overloaded", headers={"Retry-After": "0.03"})
    handler = Recorder(busy, busy, ok_response())
    policy = RetryPolicy(max_attempts=4, backoff_s=0.001, max_backoff_s=0.05, jitter=0.0)
    with make_client(handler, retry=policy) as client:
        result = client.rewards(frames(), target="cow")
    assert len(handler.requests) == 3
    assert client.requests_sent == 1 + 3  # /v1/model once, then three tries
    assert result.rewards.tolist() == pytest.approx([0.0, 0.1])
    # Retry-After (30 ms) wins over the 1-2 ms exponential backoff.
    assert all(gap >= 0.029 for gap in handler.gaps()), handler.gaps()


def test_rewards_caps_retry_after_at_max_backoff(monkeypatch: pytest.MonkeyPatch):
    busy = error_response(503, "overloaded", headers={"Retry-After": "5"})
    handler = Recorder(busy, busy, ok_response())
    slept: list[float] = []  # a fake clock: the client's sleeps are recorded, not slept
    monkeypatch.setattr("reward_client._client.time.sleep", slept.append)
    with make_client(handler) as client:  # max_backoff_s=0.01, no jitter
        client.rewards(frames(), target="cow")
    assert len(handler.requests) == 3
    assert slept == [FAST.max_backoff_s] * 2  # not 2 x 5 s, and not the 1-2 ms backoff


def test_rewards_retries_connection_errors():
    handler = Recorder(refused(), refused(), ok_response())
    with make_client(handler) as client:
        result = client.rewards(frames(), target="cow")
    assert len(handler.requests) == 3
    assert result.targets == ["cow", "cow"]


def test_rewards_retries_read_timeouts():
    handler = Recorder(httpx.ReadTimeout("slow"), ok_response())
    with make_client(handler) as client:
        client.rewards(frames(), target="cow")
    assert len(handler.requests) == 2


def test_rewards_gives_up_after_max_attempts_on_503():
    handler = Recorder(error_response(503, "overloaded", headers={"Retry-After": "1"}))
    with make_client(handler) as client, pytest.raises(UnavailableError) as caught:
        client.rewards(frames(), target="cow")
    assert len(handler.requests) == FAST.max_attempts
    assert caught.value.code == "overloaded"
    assert "4 attempts" in caught.value.message


def test_rewards_gives_up_after_max_attempts_on_connection_errors():
    handler = Recorder(refused())
    with make_client(handler) as client, pytest.raises(UnavailableError) as caught:
        client.rewards(frames(), target="cow")
    assert len(handler.requests) == FAST.max_attempts
    assert client.requests_sent == 1 + FAST.max_attempts  # /v1/model once (404), then the tries
    assert caught.value.code == "unreachable"


def test_rewards_max_attempts_one_means_no_retry():
    handler = Recorder(refused(), ok_response())
    client = make_client(handler, retry=RetryPolicy(max_attempts=1))
    with client, pytest.raises(UnavailableError):
        client.rewards(frames(), target="cow")
    assert len(handler.requests) == 1


# --------------------------------------------------------------------------- errors


def test_rewards_422_is_bad_request_without_retry():
    handler = Recorder(error_response(422, "invalid_input", "frames.shape is wrong"), ok_response())
    with make_client(handler) as client, pytest.raises(BadRequestError) as caught:
        client.rewards(frames(), target="cow")
    error = caught.value
    assert type(error) is BadRequestError
    assert len(handler.requests) == 1
    assert (error.status, error.code, error.message) == (
        422,
        "invalid_input",
        "frames.shape is wrong",
    )
    assert error.request_id == "r-1"
    assert error.details == {"why": "invalid_input"}
    assert str(error) == "frames.shape is wrong"


@pytest.mark.parametrize(
    ("status", "code", "expected"),
    [
        (413, "payload_too_large", PayloadTooLargeError),
        (422, "not_object_centric", NotObjectCentricError),
        (401, "unauthorized", UnauthorizedError),
        (500, "internal_error", ServerError),
        (500, "inference_failed", ServerError),
        (404, "not_found", BadRequestError),
    ],
)
def test_rewards_maps_envelope_to_exception(status, code, expected):
    handler = Recorder(error_response(status, code), ok_response(1))
    with make_client(handler) as client, pytest.raises(RewardClientError) as caught:
        client.rewards(frames(1), target="cow")  # one frame: a 413 of several is split
    assert type(caught.value) is expected
    assert (caught.value.status, caught.value.code, caught.value.request_id) == (
        status,
        code,
        "r-1",
    )
    assert len(handler.requests) == 1  # none of these is retried


def test_rewards_exception_tree_matches_documentation():
    for cls in (NotObjectCentricError, PayloadTooLargeError, UnauthorizedError):
        assert issubclass(cls, BadRequestError)
    for cls in (BadRequestError, UnavailableError, ServerError):
        assert issubclass(cls, RewardClientError)
    assert not issubclass(UnavailableError, BadRequestError)
    assert not issubclass(ServerError, UnavailableError)


def test_rewards_500_without_envelope_is_server_error():
    handler = Recorder(httpx.Response(502, text="<html>bad gateway</html>"))
    with make_client(handler) as client, pytest.raises(ServerError) as caught:
        client.rewards(frames(), target="cow")
    assert (caught.value.status, caught.value.code) == (502, "http_error")
    assert len(handler.requests) == 1


# --------------------------------------------------------------------------- failover


def test_rewards_fails_over_from_dead_to_live_url():
    dead, alive = "http://dead.test:1", "http://alive.test:2"
    hosts: list[str] = []

    def handler(request: httpx.Request) -> httpx.Response:
        if request.url.path == "/v1/model":
            return error_response(404, "not_found")
        hosts.append(request.url.host)
        if request.url.host == "dead.test":
            raise refused()
        return ok_response()

    with make_client(handler, base_url=[dead, alive]) as client:
        for _ in range(10):
            client.rewards(frames(), target="cow")  # every call succeeds
    assert hosts.count("alive.test") == 10
    assert 1 <= hosts.count("dead.test") <= 10


def test_rewards_round_robins_across_live_urls():
    hosts: list[str] = []

    def handler(request: httpx.Request) -> httpx.Response:
        if request.url.path == "/v1/model":
            return error_response(404, "not_found")
        hosts.append(request.url.host)
        return ok_response()

    with make_client(handler, base_url=["http://a.test/", "http://b.test"]) as client:
        for _ in range(10):
            client.rewards(frames(), target="cow")
    assert hosts.count("a.test") == 5 and hosts.count("b.test") == 5
    assert all(x != y for x, y in itertools.pairwise(hosts))  # alternates


def test_rewards_all_urls_dead_is_unavailable():
    handler = Recorder(refused())
    client = make_client(handler, base_url=["http://a.test", "http://b.test"])
    with client, pytest.raises(UnavailableError):
        client.rewards(frames(), target="cow")
    assert {r.url.host for r in handler.requests} == {"a.test", "b.test"}


def test_client_rejects_empty_url_list_and_bad_encoding():
    with pytest.raises(ValueError):
        RewardClient([])
    with pytest.raises(ValueError):
        RewardClient(URL, encoding="xml")


# --------------------------------------------------------------------------- request encoding


def test_rewards_sends_api_key_as_bearer_token():
    handler = Recorder(ok_response())
    with make_client(handler, api_key="s3cret") as client:
        client.rewards(frames(), target="cow")
    assert handler.requests[0].headers["Authorization"] == "Bearer s3cret"


def test_rewards_without_api_key_sends_no_authorization():
    handler = Recorder(ok_response())
    with make_client(handler) as client:
        client.rewards(frames(), target="cow")
    assert "authorization" not in handler.requests[0].headers


def test_rewards_msgpack_body_has_documented_layout():
    handler = Recorder(ok_response(3, ["cow", "pig", "sheep"]))
    batch = frames(3)
    with make_client(handler) as client:
        result = client.rewards(batch, targets=["cow", "pig", "sheep"], kernel="linear")
    request = handler.requests[0]
    assert request.method == "POST" and request.url.path == "/v1/rewards"
    assert request.headers["Content-Type"] == MSGPACK
    assert request.headers["Accept"] == MSGPACK
    body = msgpack.unpackb(request.content, raw=False)
    assert set(body) == {"frames", "targets", "options"}
    assert body["frames"]["shape"] == [3, 160, 256, 3]
    decoded = np.frombuffer(body["frames"]["data"], np.uint8).reshape(body["frames"]["shape"])
    np.testing.assert_array_equal(decoded, batch)
    assert body["targets"] == ["cow", "pig", "sheep"]
    assert body["options"] == {"kernel": "linear"}
    assert result.rewards.dtype == np.float32 and result.rewards.shape == (3,)
    assert result.maps is not None and result.maps.shape == (3, 10, 16)
    assert result.targets == ["cow", "pig", "sheep"]
    assert result.synthetic and result.model.weights == "synthetic"


def test_rewards_single_frame_and_instruction():
    handler = Recorder(ok_response(1))
    with make_client(handler) as client:
        client.rewards(frames(1)[0], instruction="hunt a cow", extra_words=("moo",))
    body = msgpack.unpackb(handler.requests[0].content, raw=False)
    assert body["frames"]["shape"] == [1, 160, 256, 3]
    assert body["instruction"] == "hunt a cow" and "targets" not in body
    assert body["options"] == {"extra_words": ["moo"]}


def test_rewards_json_encoding_option():
    batch = frames(2)

    def handler(request: httpx.Request) -> httpx.Response:
        results = [
            {"reward": 0.5 + i, "target": "cow", "map": [[0.1] * 16] * 10, "embedding": None}
            for i in range(2)
        ]
        return httpx.Response(200, json={"results": results, "model": {**MODEL, "synthetic": True}})

    recorder = Recorder(handler)
    with make_client(recorder, encoding="json") as client:
        result = client.rewards(batch, target="cow", return_maps=True)
    request = recorder.requests[0]
    assert request.headers["Content-Type"] == "application/json"
    assert request.headers["Accept"] == "application/json"
    body = json.loads(request.content)
    assert body["target"] == "cow" and body["options"] == {"return_maps": True}
    assert [f["shape"] for f in body["frames"]] == [[160, 256, 3]] * 2
    for frame, sent in zip(batch, body["frames"], strict=True):
        raw = np.frombuffer(base64.b64decode(sent["raw"]), np.uint8).reshape(160, 256, 3)
        np.testing.assert_array_equal(raw, frame)
    assert result.rewards.tolist() == pytest.approx([0.5, 1.5])
    assert result.maps is not None and result.maps.shape == (2, 10, 16)
    assert result.embeddings is None


@pytest.mark.parametrize(
    ("bad", "error"),
    [
        (np.zeros((2, 160, 256, 3), np.float32), TypeError),
        (np.zeros((2, 160, 256, 3), np.int64), TypeError),
        (np.zeros((2, 160, 256, 4), np.uint8), ValueError),
        (np.zeros((160, 256), np.uint8), ValueError),
        (np.zeros((1, 2, 160, 256, 3), np.uint8), ValueError),
    ],
)
def test_rewards_validates_frames_before_sending(bad, error):
    handler = Recorder(ok_response())
    with make_client(handler) as client, pytest.raises(error):
        client.rewards(bad, target="cow")
    assert handler.requests == []


def test_rewards_unknown_option_is_type_error():
    handler = Recorder(ok_response())
    with make_client(handler) as client, pytest.raises(TypeError, match="kernal"):
        client.rewards(frames(), target="cow", kernal="gaussian")
    assert handler.requests == []


@pytest.mark.parametrize(
    "task",
    [{}, {"target": "cow", "instruction": "hunt a cow"}, {"targets": ["a"], "target": "b"}],
)
def test_rewards_needs_exactly_one_task_field(task):
    handler = Recorder(ok_response())
    with make_client(handler) as client, pytest.raises(ValueError):
        client.rewards(frames(), **task)
    assert handler.requests == []


@pytest.mark.parametrize("task", [{"targets": "pig"}, {"instructions": "hunt a pig"}])
def test_rewards_plural_task_given_one_string_is_type_error(task):
    # list("pig") would be ["p", "i", "g"]: with 3 frames that would score the wrong words.
    handler = Recorder(ok_response(3))
    with make_client(handler) as client, pytest.raises(TypeError, match="one string per frame"):
        client.rewards(frames(3), **task)
    assert handler.requests == []


def test_mineclip_rewards_request_and_response():
    def handler(request: httpx.Request) -> httpx.Response:
        payload = {"rewards": block(np.array([0.25, 0.5])), "model": {**MODEL, "synthetic": True}}
        return httpx.Response(
            200, content=msgpack.packb(payload), headers={"Content-Type": MSGPACK}
        )

    recorder = Recorder(handler)
    windows = np.random.default_rng(0).standard_normal((2, 16, 32)).astype(np.float32)
    with make_client(recorder) as client:
        rewards = client.mineclip_rewards(windows, "hunt a cow", negative_prompts=("a", "b"))
    body = msgpack.unpackb(recorder.requests[0].content, raw=False)
    assert recorder.requests[0].url.path == "/v1/mineclip-rewards"
    assert body["embeddings"]["shape"] == [2, 16, 32]
    sent = np.frombuffer(body["embeddings"]["data"], "<f4").reshape(2, 16, 32)
    np.testing.assert_array_equal(sent, windows)
    assert body["prompt"] == "hunt a cow" and body["negative_prompts"] == ["a", "b"]
    assert rewards.tolist() == [0.25, 0.5]


def test_health_is_false_when_unreachable_and_does_not_retry():
    handler = Recorder(refused())
    with make_client(handler) as client:
        assert client.health() is False
    assert len(handler.requests) == 1


# --------------------------------------------------------------------------- async twin


def test_async_rewards_retries_503_and_connection_errors():
    busy = error_response(503, "not_ready", headers={"Retry-After": "0.02"})
    handler = Recorder(busy, refused(), ok_response())
    policy = RetryPolicy(max_attempts=4, backoff_s=0.001, max_backoff_s=0.05, jitter=0.0)

    async def main() -> tuple[np.ndarray, int]:
        transport = httpx.MockTransport(handler)
        async with AsyncRewardClient(URL, transport=transport, retry=policy) as client:
            result = await client.rewards(frames(), target="cow")
            return result.rewards, client.requests_sent

    rewards, sent = asyncio.run(main())
    assert sent == 1 + 3 and len(handler.requests) == 3  # /v1/model once, then three tries
    assert rewards.tolist() == pytest.approx([0.0, 0.1])
    assert handler.gaps()[0] >= 0.019  # the 503's Retry-After


def test_async_rewards_gives_up_and_does_not_retry_4xx():
    async def main() -> None:
        dead = Recorder(refused())
        async with AsyncRewardClient(URL, transport=httpx.MockTransport(dead), retry=FAST) as c:
            with pytest.raises(UnavailableError):
                await c.rewards(frames(), target="cow")
        assert len(dead.requests) == FAST.max_attempts
        bad = Recorder(error_response(413, "payload_too_large"))
        async with AsyncRewardClient(URL, transport=httpx.MockTransport(bad), retry=FAST) as c:
            with pytest.raises(PayloadTooLargeError):
                await c.rewards(frames(1), target="cow")
        assert len(bad.requests) == 1

    asyncio.run(main())


# --------------------------------------------------------------------------- package surface


def test_package_all_is_exactly_the_public_names():
    expected = {
        "AsyncRewardClient",
        "BadRequestError",
        "EmbeddingsResult",
        "FocalConfig",
        "ModelSummary",
        "NotObjectCentricError",
        "PayloadTooLargeError",
        "RequestLimits",
        "RetryPolicy",
        "RewardClient",
        "RewardClientError",
        "RewardResult",
        "ServerError",
        "ServerInfo",
        "TopWords",
        "UnauthorizedError",
        "UnavailableError",
        "__version__",
    }
    assert len(reward_client.__all__) == len(set(reward_client.__all__))
    assert set(reward_client.__all__) == expected
    for name in expected:
        assert hasattr(reward_client, name), name
    public = {
        name
        for name, value in vars(reward_client).items()
        if not name.startswith("_") and not isinstance(value, types.ModuleType)  # .gym, .sb3
    }
    assert public <= expected  # no stray public re-exports


@pytest.mark.slow
def test_package_import_pulls_in_neither_torch_nor_the_service():
    code = (
        "import sys, reward_client; "
        "assert 'torch' not in sys.modules, 'torch'; "
        "assert 'reward_service' not in sys.modules, 'reward_service'; "
        "assert 'gymnasium' not in sys.modules, 'gymnasium'"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False
    )
    assert done.returncode == 0, done.stderr
