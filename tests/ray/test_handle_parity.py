"""The handle client behaves as the HTTP client does, on one real replica of the tiny model.

One replica (so its ``/metrics`` sees every call), API keys on, and limits low enough to bite:
4 frames per request and one model input's worth of pixels per frame. ``RayRewardClient`` must
downsize frames larger than the model input and split calls within the advertised limits
exactly as ``RewardClient`` does; every transport's answer must carry the same fields; a
wrapper re-created from its Gymnasium spec must rebuild the handle client; handle calls must
show in the replica's request metrics.
"""

from __future__ import annotations

from collections.abc import Iterator

import gymnasium as gym
import httpx
import numpy as np
import pytest

pytest.importorskip("ray", reason="the ray extra is not installed")

from reward_client import NotObjectCentricError, PayloadTooLargeError, RewardClient
from reward_client.ray import RayRewardClient
from reward_service.ray import build
from tests.e2e.replay import ReplayEnv
from tests.ray.conftest import serve, tiny_settings
from tests.reliability.helpers import metric
from tests.transports import assert_same_fields, over_http

pytestmark = [pytest.mark.ray, pytest.mark.slow]

APP = "reward-parity"
KEY = "parity-key"
MAX_FRAMES = 4
INPUT = (160, 256)  # the tiny model's input size
ENV_ID = "RayParityReplay-v0"


def frames(count: int, seed: int = 0, size: tuple[int, int] = INPUT) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (count, *size, 3), dtype=np.uint8)


@pytest.fixture(scope="module")
def app(serve_url: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    cache = tmp_path_factory.mktemp("ray-parity-cache")
    settings = tiny_settings(
        cache,
        limits={"max_frames_per_request": MAX_FRAMES, "max_image_pixels": INPUT[0] * INPUT[1]},
        auth={"api_keys": [KEY]},
    )
    serve.run(
        build({"num_replicas": 1, "num_cpus": 0.5, "settings": settings}),
        name=APP,
        route_prefix="/",
    )
    try:
        yield serve_url
    finally:
        serve.delete(APP)


@pytest.fixture
def http(app: str) -> Iterator[RewardClient]:
    with RewardClient(app, api_key=KEY) as client:
        yield client


def metrics_text(app: str) -> str:
    with httpx.Client(base_url=app, timeout=10) as client:
        response = client.get("/metrics", headers={"Authorization": f"Bearer {KEY}"})
    assert response.status_code == 200
    return response.text


def test_ray_client_downsizes_large_frames_exactly_like_the_http_client(http: RewardClient):
    """Frames twice the model input: over the replica's pixel limit as they are, so both
    clients must downsize them (with the same filter) to be answered, and agree exactly."""
    big = frames(3, seed=1, size=(2 * INPUT[0], 2 * INPUT[1]))
    client = RayRewardClient(APP)
    by_handle = client.rewards(big, target="cow", return_embeddings=True)
    over_http = http.rewards(big, target="cow", return_embeddings=True)
    assert by_handle.targets == over_http.targets == ["cow"] * 3
    np.testing.assert_array_equal(by_handle.rewards, over_http.rewards)
    np.testing.assert_array_equal(by_handle.maps, over_http.maps)
    np.testing.assert_array_equal(by_handle.embeddings, over_http.embeddings)
    np.testing.assert_array_equal(client.embeddings(big).embeddings, over_http.embeddings)
    as_they_are = RayRewardClient(APP, downsize_frames=False)
    with pytest.raises(PayloadTooLargeError, match="downsize_frames=True"):
        as_they_are.rewards(big[:1], target="cow")


def test_ray_client_top_words_equal_the_http_clients(http: RewardClient):
    """``top_words=k`` through the handle: the same words, indices and probabilities per frame
    as over HTTP, joined across a split call (6 frames, 4 per request)."""
    batch = frames(6, seed=4)
    by_handle = RayRewardClient(APP).rewards(batch, target="cow", top_words=3)
    over_http = http.rewards(batch, target="cow", top_words=3)
    assert by_handle.top_words is not None and over_http.top_words is not None
    assert len(by_handle.top_words) == len(over_http.top_words) == 6
    for mine, theirs in zip(by_handle.top_words, over_http.top_words, strict=True):
        assert mine.words == theirs.words
        np.testing.assert_array_equal(mine.indices, theirs.indices)
        np.testing.assert_array_equal(mine.probs, theirs.probs)
    assert RayRewardClient(APP).rewards(batch[:1], target="cow").top_words is None


def test_every_transport_answers_with_the_same_fields(app: str, http: RewardClient):
    """One request by HTTP JSON, HTTP msgpack (Serve's proxy: the replica's app) and by
    handle: the raw answers carry the same fields with the same shapes (``tests/transports``),
    and frames of another aspect ratio than the model input's are warned about on all three,
    decoded by both clients alike."""
    squat = frames(2, seed=5, size=(INPUT[0] // 2, INPUT[1]))
    options = {"return_maps": True, "return_embeddings": True, "top_words": 2}
    handle = serve.get_app_handle(APP)
    auth = {"Authorization": f"Bearer {KEY}"}
    with httpx.Client(base_url=app, timeout=60, headers=auth) as client:
        scored = over_http(
            client, "/v1/rewards", {"frames": squat, "target": "cow", "options": options}
        )
        embedded = over_http(client, "/v1/embeddings", {"frames": squat})
    by_handle = handle.rewards.remote(squat, {"target": "cow"}, options).result(timeout_s=60)
    assert_same_fields(**scored, handle=by_handle)
    assert_same_fields(**embedded, handle=handle.embeddings.remote(squat).result(timeout_s=60))
    assert len(by_handle["warnings"]) == 1 and by_handle["warning"] is not None
    decoded = RayRewardClient(APP).rewards(squat, target="cow")
    assert (
        decoded.warnings
        == http.rewards(squat, target="cow").warnings
        == tuple(by_handle["warnings"])
    )


def test_ray_client_splits_a_call_within_the_frame_limit(http: RewardClient, app: str):
    """10 frames with one target each, 4 per request: 3 handle calls (4 + 4 + 2), counted by
    the client and by the replica, and the HTTP client's results in frame order."""
    batch = frames(10, seed=2)
    targets = ["cow", "pig", "sheep", "cow", "pig", "sheep", "cow", "pig", "sheep", "zombie"]
    client = RayRewardClient(APP)
    client.server_info()  # read the limits first: only the call's own requests are counted
    route = {"route": "/v1/rewards", "method": "handle", "status": "200"}
    served_before = metric(metrics_text(app), "reward_http_requests_total", **route)
    sent_before = client.requests_sent
    by_handle = client.rewards(batch, targets=targets)
    assert client.requests_sent - sent_before == 3
    served = metric(metrics_text(app), "reward_http_requests_total", **route)
    assert served - served_before == 3
    over_http = http.rewards(batch, targets=targets)
    assert by_handle.targets == over_http.targets == targets
    np.testing.assert_array_equal(by_handle.rewards, over_http.rewards)
    np.testing.assert_array_equal(by_handle.maps, over_http.maps)
    embedded = client.embeddings(batch)
    assert client.requests_sent - sent_before == 3 + 3
    np.testing.assert_array_equal(embedded.embeddings, http.embeddings(batch).embeddings)


def test_handle_calls_show_in_the_replicas_request_metrics(app: str):
    """Every kind of handle call is counted with its route, ``method="handle"`` and its
    status (a refusal too), in the same counter and histogram as HTTP requests; none is
    counted as an HTTP request. The replica's own-app calls carry its API key (auth is on)."""
    client = RayRewardClient(APP)
    client.server_info()
    before = metrics_text(app)
    client.rewards(frames(2, seed=3), target="cow")
    with pytest.raises(NotObjectCentricError):
        client.rewards(frames(1), instruction="dig a hole")
    client.embeddings(frames(1))
    assert client.targets("shear a sheep")["target"] == "sheep"
    assert client.model()["synthetic"] is True
    after = metrics_text(app)

    def grew(name: str, **labels: str) -> float:
        return metric(after, name, **labels) - metric(before, name, **labels)

    requests = "reward_http_requests_total"
    assert grew(requests, route="/v1/rewards", method="handle", status="200") == 1
    assert grew(requests, route="/v1/rewards", method="handle", status="422") == 1
    assert grew(requests, route="/v1/embeddings", method="handle", status="200") == 1
    assert grew(requests, route="/v1/targets", method="handle", status="200") == 1
    assert grew(requests, route="/v1/model", method="handle", status="200") == 1
    latency = "reward_http_request_seconds_count"
    assert grew(latency, route="/v1/rewards", method="handle") == 2
    assert grew(latency, route="/v1/targets", method="handle") == 1
    assert grew(requests, route="/v1/rewards", method="POST") == 0
    assert grew(requests, route="/v1/targets", method="POST") == 0


def test_a_wrapper_recreated_from_its_spec_rebuilds_the_ray_client(http: RewardClient):
    """``gym.make(wrapper.spec)`` (what vector envs and RLlib's env runners do with a recorded
    env) builds a ``RayRewardClient`` from the recorded config, not an HTTP client."""
    from reward_client.gym import FocalRewardWrapper

    replay = tuple(frames(4, seed=4))
    gym.register(ENV_ID, entry_point=lambda: ReplayEnv(replay, 4))
    try:
        wrapped = FocalRewardWrapper(gym.make(ENV_ID), RayRewardClient(APP), target="pig")
        spec = wrapped.spec
        wrapped.close()
        assert spec is not None
        recorded = spec.additional_wrappers[-1].kwargs["client"]
        assert recorded["app_name"] == APP
        rebuilt = gym.make(spec)
        try:
            assert isinstance(rebuilt, FocalRewardWrapper)
            assert isinstance(rebuilt.focal.client, RayRewardClient)
            assert rebuilt.focal.client.app_name == APP
            rebuilt.reset(seed=0)
            obs, _, _, _, info = rebuilt.step(0)
            expected = http.rewards(obs["observation"], target="pig")
            assert info["focal_reward"] == pytest.approx(float(expected.rewards[0]), abs=1e-6)
        finally:
            rebuilt.close()
    finally:
        gym.registry.pop(ENV_ID, None)
