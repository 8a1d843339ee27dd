"""Large frames and the service's limits (issue 18 item 8), over ``httpx.MockTransport``.

The mock service advertises an input size and request limits on ``/v1/model`` and enforces
them as the real one does (413 with its envelope). It scores a frame by its brightness, so every
frame's reward differs and a result in the wrong order, or from a wrongly resized frame, shows.
"""

from __future__ import annotations

import asyncio
import base64
import json
import logging
from typing import Any

import httpx
import msgpack
import numpy as np
import pytest

from reward_client import (
    AsyncRewardClient,
    PayloadTooLargeError,
    RetryPolicy,
    RewardClient,
    UnavailableError,
)
from reward_client._resize import resize_frame

MSGPACK = "application/msgpack"
URL = "http://reward.test"
INPUT = (16, 24)
FAST = RetryPolicy(max_attempts=2, backoff_s=0.0, max_backoff_s=0.0, jitter=0.0)


def block(array: np.ndarray) -> dict[str, Any]:
    array = np.ascontiguousarray(array, dtype="<f4")
    return {"data": array.tobytes(), "shape": list(array.shape), "dtype": "<f4"}


class LimitedService:
    """Advertises ``input_size`` and ``limits`` (when given) and refuses what breaks them."""

    def __init__(
        self,
        limits: dict[str, int] | None = None,
        *,
        input_size: tuple[int, int] | None = INPUT,
        advertise: bool = True,
    ) -> None:
        self.limits = limits or {}
        self.input_size, self.advertise = input_size, advertise
        self.batches: list[np.ndarray] = []
        self.bodies: list[int] = []
        self.model_reads = 0

    def __call__(self, request: httpx.Request) -> httpx.Response:
        if request.url.path == "/v1/model":
            self.model_reads += 1
            model: dict[str, Any] = {"grid": [2, 3], "synthetic": False, "embed_dim": 4}
            if self.advertise:
                model["input_size"] = list(self.input_size) if self.input_size else None
                model["limits"] = self.limits
            return httpx.Response(200, json=model)
        self.bodies.append(len(request.content))
        if len(request.content) > self.limits.get("max_body_bytes", 1 << 62):
            return self._too_large(f"body of {len(request.content)} bytes")
        payload = self._payload(request)
        frames = self._frames(request, payload)
        pixels = frames.shape[0] * frames.shape[1] * frames.shape[2]
        if len(frames) > self.limits.get("max_frames_per_request", 1 << 62):
            return self._too_large(f"{len(frames)} frames")
        if pixels > self.limits.get("max_request_pixels", 1 << 62):
            return self._too_large(f"{pixels} pixels")
        self.batches.append(frames.copy())
        brightness = frames.reshape(len(frames), -1).mean(axis=1).astype(np.float32)
        model_stamp = {"name": "m", "fingerprint": "f", "synthetic": False}
        if request.url.path == "/v1/embeddings":
            answer = {
                "embeddings": block(np.repeat(brightness[:, None], 4, 1)),
                "model": model_stamp,
            }
        else:
            targets = payload.get("targets") or [payload["target"]] * len(frames)
            answer = {
                "rewards": block(brightness),
                "maps": block(np.broadcast_to(brightness[:, None, None], (len(frames), 2, 3))),
                "embeddings": None,
                "targets": targets,
                "model": model_stamp,
                "timings_ms": {"total": 1.0},
            }
        return httpx.Response(200, content=msgpack.packb(answer), headers={"Content-Type": MSGPACK})

    @staticmethod
    def _json(request: httpx.Request) -> bool:
        return request.headers["content-type"].startswith("application/json")

    def _payload(self, request: httpx.Request) -> dict[str, Any]:
        if self._json(request):
            return json.loads(request.content)
        return msgpack.unpackb(request.content)

    def _frames(self, request: httpx.Request, payload: dict[str, Any]) -> np.ndarray:
        if self._json(request):
            items = payload["frames"]
            raw = [np.frombuffer(base64.b64decode(f["raw"]), np.uint8) for f in items]
            return np.stack([r.reshape(f["shape"]) for r, f in zip(raw, items, strict=True)])
        value = payload["frames"]
        return np.frombuffer(value["data"], np.uint8).reshape(value["shape"])

    @staticmethod
    def _too_large(what: str) -> httpx.Response:
        error = {"code": "payload_too_large", "message": f"{what} is over the limit"}
        return httpx.Response(413, json={"error": error})


def client_for(service: LimitedService, **kwargs: Any) -> RewardClient:
    return RewardClient(URL, transport=httpx.MockTransport(service), retry=FAST, **kwargs)


class Caller:
    """A sync or an async client over ``handler``, called alike (the async one on its own loop):
    both drive a frames call through the same core, so every case here holds for both."""

    def __init__(self, kind: str, handler: Any, **kwargs: Any) -> None:
        transport = httpx.MockTransport(handler)
        self.loop = asyncio.new_event_loop() if kind == "async" else None
        client_type = AsyncRewardClient if self.loop else RewardClient
        self.client: Any = client_type(URL, transport=transport, retry=FAST, **kwargs)

    def rewards(self, *args: Any, **kwargs: Any) -> Any:
        result = self.client.rewards(*args, **kwargs)
        return self.loop.run_until_complete(result) if self.loop else result

    def __enter__(self) -> Caller:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.loop is None:
            self.client.close()
            return
        self.loop.run_until_complete(self.client.aclose())
        self.loop.close()


CLIENTS = ["sync", "async"]


def ramp_frames(count: int, height: int = 64, width: int = 96) -> np.ndarray:
    """Frames that differ in brightness (frame i: base 8·i) and vary inside (a gradient)."""
    gradient = np.linspace(0, 40, width, dtype=np.float32)[None, :, None]
    frames = [np.broadcast_to(8 * i + gradient, (height, width, 3)) for i in range(count)]
    return np.stack(frames).astype(np.uint8)


# --------------------------------------------------------------------------- downsizing


def test_client_downsizes_frames_to_the_advertised_input_size_with_the_server_filter():
    service = LimitedService()
    frames = ramp_frames(3)
    with client_for(service) as client:
        result = client.rewards(frames, target="cow")
    (sent,) = service.batches
    assert sent.shape == (3, *INPUT, 3)
    np.testing.assert_array_equal(sent, np.stack([resize_frame(f, INPUT) for f in frames]))
    np.testing.assert_allclose(result.rewards, sent.reshape(3, -1).mean(axis=1), rtol=1e-6)
    assert service.model_reads == 1


def test_client_downsize_frames_false_sends_the_frames_as_they_are():
    service = LimitedService()
    frames = ramp_frames(2)
    with client_for(service, downsize_frames=False) as client:
        client.rewards(frames, target="cow")
        assert client.config()["downsize_frames"] is False
    np.testing.assert_array_equal(service.batches[0], frames)


def test_client_sends_frames_no_larger_than_the_input_as_they_are():
    service = LimitedService(input_size=(128, 128))  # more pixels than the 64×96 frames
    frames = ramp_frames(2)
    with client_for(service) as client:
        client.rewards(frames, target="cow")
    np.testing.assert_array_equal(service.batches[0], frames)


def test_client_reads_the_model_once_and_an_old_server_still_works():
    service = LimitedService(advertise=False)  # no input size, no limits
    frames = ramp_frames(2)
    with client_for(service) as client:
        client.rewards(frames, target="cow")
        client.rewards(frames, target="cow")
    assert service.model_reads == 1
    assert [b.shape for b in service.batches] == [frames.shape] * 2


@pytest.mark.parametrize("kind", CLIENTS)
def test_client_does_not_ask_an_unreachable_service_for_its_model_before_every_call(kind):
    service = LimitedService()
    down = True
    paths: list[str] = []

    def handler(request: httpx.Request) -> httpx.Response:
        paths.append(request.url.path)
        if down:
            raise httpx.ConnectError("refused")
        return service(request)

    with Caller(kind, handler) as client:
        for _ in range(3):
            with pytest.raises(UnavailableError, match="failed after 2 attempts"):
                client.rewards(ramp_frames(1), target="cow")
        assert paths.count("/v1/model") == 1  # tried once, then not during the outage
        down = False
        client.rewards(ramp_frames(1), target="cow")  # sent as is: the model is not known yet
        client.rewards(ramp_frames(1), target="cow")  # the service answered: read it, downsize
    assert paths.count("/v1/model") == 2
    assert [b.shape[1:3] for b in service.batches] == [(64, 96), INPUT]


# --------------------------------------------------------------------------- splitting


@pytest.mark.parametrize("kind", CLIENTS)
@pytest.mark.parametrize(
    ("limits", "sizes"),
    [
        ({"max_frames_per_request": 3}, [3, 3, 1]),
        ({"max_request_pixels": 2 * 16 * 24}, [2, 2, 2, 1]),
        ({"max_body_bytes": 3 * 16 * 24 * 3 + 2500}, [3, 3, 1]),
    ],
    ids=["frames", "pixels", "body"],
)
def test_client_splits_a_call_within_the_advertised_limits_without_a_refusal(limits, sizes, kind):
    service = LimitedService(limits)
    frames = ramp_frames(7)
    targets = [f"t{i}" for i in range(7)]
    with Caller(kind, service) as client:
        result = client.rewards(frames, targets=targets)
    assert [len(b) for b in service.batches] == sizes  # planned: nothing was refused
    assert len(service.bodies) == len(sizes)
    expected = [resize_frame(f, INPUT).mean() for f in frames]
    np.testing.assert_allclose(result.rewards, expected, rtol=1e-6)  # in frame order
    assert result.targets == targets and result.maps is not None and result.maps.shape[0] == 7
    assert result.timings_ms["total"] == pytest.approx(len(sizes))  # summed over the requests


def test_client_splits_json_bodies_by_their_base64_size():
    limit = 2 * (4 * 16 * 24 * 3 // 3) + 2500  # two base64 frames and some room
    service = LimitedService({"max_body_bytes": limit})
    with RewardClient(
        URL, transport=httpx.MockTransport(service), retry=FAST, encoding="json"
    ) as client:
        result = client.rewards(ramp_frames(5), target="cow")
    assert [len(b) for b in service.batches] == [2, 2, 1]
    assert max(service.bodies) <= limit and len(result.rewards) == 5


@pytest.mark.parametrize("kind", CLIENTS)
def test_client_splits_in_halves_what_the_service_refuses_unannounced(caplog, kind):
    service = LimitedService(advertise=False)
    service.limits = {"max_frames_per_request": 2}  # enforced, not advertised
    with Caller(kind, service) as client, caplog.at_level(logging.WARNING, "reward_client"):
        first = client.rewards(ramp_frames(5), target="cow")
        client.rewards(ramp_frames(5), target="cow")
    assert [len(b) for b in service.batches] == [2, 1, 2] * 2
    np.testing.assert_allclose(first.rewards, ramp_frames(5).reshape(5, -1).mean(1), rtol=1e-6)
    assert sum("splitting" in r.getMessage() for r in caplog.records) == 1  # once per client


def test_single_frame_over_the_limits_with_downsizing_off_names_the_option():
    service = LimitedService({"max_body_bytes": 4096})
    client = client_for(service, downsize_frames=False)
    with client, pytest.raises(PayloadTooLargeError) as caught:
        client.rewards(ramp_frames(3), target="cow")
    message = caught.value.message
    assert "one 64×96 frame is over the service's limits" in message
    assert "downsize_frames=True" in message and "16×24" in message
    assert caught.value.code == "payload_too_large" and caught.value.details["sent"] is False
    assert service.bodies == []  # the advertised limit says it: nothing was uploaded


@pytest.mark.parametrize("kind", CLIENTS)
def test_single_frame_the_service_refuses_unannounced_keeps_its_answer_and_adds_the_fix(kind):
    service = LimitedService(advertise=False)
    service.limits = {"max_body_bytes": 4096}  # enforced, not advertised
    with Caller(kind, service) as client, pytest.raises(PayloadTooLargeError) as caught:
        client.rewards(ramp_frames(2), target="cow")
    assert caught.value.status == 413 and len(service.bodies) == 2  # 2 refused, then 1 refused
    assert caught.value.message.startswith("body of")  # the service's own message first
    assert "one 64×96 frame is over the service's limits" in caught.value.message
    assert "send smaller frames" in caught.value.message


def test_single_frame_over_the_limits_even_downsized_says_to_raise_the_limits():
    service = LimitedService({"max_body_bytes": 1024})  # not even one 16×24 frame fits
    with client_for(service) as client, pytest.raises(PayloadTooLargeError) as caught:
        client.rewards(ramp_frames(1), target="cow")
    assert "even downsized to the model input (16×24)" in caught.value.message
    assert "limits.max_body_bytes" in caught.value.message


def test_per_frame_targets_must_match_the_frames_before_any_split():
    client = client_for(LimitedService({"max_frames_per_request": 1}))
    with client, pytest.raises(ValueError, match="got 3 targets for 2 frames"):
        client.rewards(ramp_frames(2), targets=["a", "b", "c"])


# --------------------------------------------------------------------------- embeddings


def test_embeddings_are_downsized_split_and_joined_sync_and_async():
    frames = ramp_frames(5)
    expected = np.stack([resize_frame(f, INPUT) for f in frames]).reshape(5, -1).mean(axis=1)

    service = LimitedService({"max_frames_per_request": 2})
    with client_for(service) as client:
        result = client.embeddings(frames)
    assert [b.shape for b in service.batches] == [(2, *INPUT, 3)] * 2 + [(1, *INPUT, 3)]
    assert result.embeddings.shape == (5, 4) and result.embeddings.dtype == np.float32
    np.testing.assert_allclose(result.embeddings[:, 0], expected, rtol=1e-6)

    async def main() -> np.ndarray:
        transport = httpx.MockTransport(LimitedService({"max_frames_per_request": 2}))
        async with AsyncRewardClient(URL, transport=transport, retry=FAST) as client:
            return (await client.embeddings(frames)).embeddings

    np.testing.assert_array_equal(asyncio.run(main()), result.embeddings)
