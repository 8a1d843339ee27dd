"""The Serve deployment on a real local Ray cluster: 2 replicas of the tiny synthetic model.

The same FastAPI app runs per replica, so the core contract holds through Serve's HTTP proxy;
the handle path (``RayRewardClient``) gives the HTTP path's results; a killed replica costs the
handle client no failed call and Serve replaces it. The replica-killing test runs last.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import httpx
import msgpack
import numpy as np
import pytest

pytest.importorskip("ray", reason="the ray extra is not installed")

from reward_client import (
    BadRequestError,
    NotObjectCentricError,
    RewardClient,
)
from reward_client.ray import RayRewardClient
from tests.ray.conftest import APP_NAME, deployed, ray, tiny_settings

pytestmark = [pytest.mark.ray, pytest.mark.slow]

MAX_FRAMES = 8


def frames(count: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (count, 160, 256, 3), dtype=np.uint8)


@pytest.fixture(scope="module")
def app(serve_url: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """The application, 2 replicas; yields the proxy's URL."""
    cache = tmp_path_factory.mktemp("ray-serve-cache")
    settings = tiny_settings(cache, limits={"max_frames_per_request": MAX_FRAMES})
    with deployed({"num_replicas": 2, "num_cpus": 0.5, "settings": settings}):
        yield serve_url


@pytest.fixture
def http(app: str) -> Iterator[RewardClient]:
    with RewardClient(app) as client:
        yield client


@pytest.fixture
def handle_client(app: str) -> RayRewardClient:
    return RayRewardClient(APP_NAME)


def test_ray_serve_replicas_answer_ready_once_deployed(app: str) -> None:
    """A replica joins only once its weights are loaded and its vocabulary warm: every
    ``/readyz`` answer right after ``serve.run`` is 200, on whichever replica it lands."""
    with httpx.Client(base_url=app, timeout=10) as client:
        answers = [client.get("/readyz").status_code for _ in range(10)]
        assert answers == [200] * 10
        assert client.get("/healthz").json() == {"status": "ok"}
        model = client.get("/v1/model").json()
    assert model["ready"] is True and model["synthetic"] is True


def test_ray_serve_http_msgpack_and_json_agree(http: RewardClient, app: str) -> None:
    batch = frames(3)
    packed = http.rewards(batch, target="cow", return_embeddings=True)
    with RewardClient(app, encoding="json") as json_client:
        plain = json_client.rewards(batch, target="cow", return_embeddings=True)
    assert packed.synthetic and packed.targets == ["cow"] * 3
    assert packed.maps is not None and packed.maps.shape == (3, 10, 16)
    assert np.all(packed.rewards > 0)
    np.testing.assert_allclose(plain.rewards, packed.rewards, atol=1e-6, rtol=0)
    np.testing.assert_allclose(plain.maps, packed.maps, atol=1e-6, rtol=0)
    np.testing.assert_allclose(plain.embeddings, packed.embeddings, atol=1e-6, rtol=0)


def test_ray_serve_http_errors_are_the_services(http: RewardClient, app: str) -> None:
    """One error of each class, with the service's envelope, through Serve's proxy."""
    with pytest.raises(NotObjectCentricError):
        http.rewards(frames(1), instruction="dig a hole")
    with pytest.raises(BadRequestError) as invalid:
        http.rewards(frames(1), target="cow", kernel="no-such-kernel")
    assert invalid.value.status == 422
    with httpx.Client(base_url=app, timeout=10) as client:
        batch = frames(MAX_FRAMES + 1)  # sent as one request (the client would split it)
        body = {"frames": {"data": batch.tobytes(), "shape": list(batch.shape)}, "target": "cow"}
        too_many = client.post(
            "/v1/rewards",
            content=msgpack.packb(body),
            headers={"Content-Type": "application/msgpack"},
        )
        media = client.post("/v1/rewards", content=b"x", headers={"Content-Type": "text/plain"})
        missing = client.get("/v1/nothing")
    assert too_many.status_code == 413 and too_many.json()["error"]["code"] == "payload_too_large"
    assert media.status_code == 415 and media.json()["error"]["code"] == "unsupported_media_type"
    assert missing.status_code == 404 and missing.json()["error"]["code"] == "not_found"


def test_ray_serve_a_frames_result_does_not_depend_on_its_batch(http: RewardClient) -> None:
    batch = frames(4, seed=1)
    together = http.rewards(batch, targets=["cow", "pig", "sheep", "cow"])
    for index, target in enumerate(["cow", "pig", "sheep", "cow"]):
        alone = http.rewards(batch[index], target=target)
        np.testing.assert_allclose(alone.rewards[0], together.rewards[index], atol=1e-6, rtol=0)
        np.testing.assert_allclose(alone.maps[0], together.maps[index], atol=1e-6, rtol=0)


def test_ray_handle_path_equals_http_path(http: RewardClient, handle_client: RayRewardClient):
    batch = frames(5, seed=2)
    options = {"kernel": "gaussian_thin", "return_embeddings": True}
    over_http = http.rewards(batch, instruction="hunt a cow", **options)
    by_handle = handle_client.rewards(batch, instruction="hunt a cow", **options)
    assert by_handle.targets == over_http.targets == ["cow"] * 5
    assert by_handle.model == over_http.model and by_handle.synthetic
    np.testing.assert_array_equal(by_handle.rewards, over_http.rewards)
    np.testing.assert_array_equal(by_handle.maps, over_http.maps)
    np.testing.assert_array_equal(by_handle.embeddings, over_http.embeddings)
    embedded = handle_client.embeddings(batch)
    np.testing.assert_array_equal(embedded.embeddings, http.embeddings(batch).embeddings)
    np.testing.assert_array_equal(embedded.embeddings, by_handle.embeddings)
    no_maps = handle_client.rewards(batch[:1], target="pig", return_maps=False)
    assert no_maps.maps is None and no_maps.rewards.shape == (1,)
    assert handle_client.targets("shear a sheep") == http.targets("shear a sheep")
    assert handle_client.model()["grid"] == http.model()["grid"] == [10, 16]
    embed_dim = over_http.embeddings.shape[1]
    windows = np.random.default_rng(3).standard_normal((2, 4, embed_dim)).astype(np.float32)
    np.testing.assert_allclose(
        handle_client.mineclip_rewards(windows, "hunt a cow"),
        http.mineclip_rewards(windows, "hunt a cow"),
        atol=1e-6,
        rtol=0,
    )


def test_ray_handle_errors_are_the_http_clients(handle_client: RayRewardClient):
    """The handle answers refusals with the envelope: the same exceptions as over HTTP (the
    client splits a call over the frame limit, as the HTTP client does: test_handle_parity)."""
    with pytest.raises(NotObjectCentricError) as not_object:
        handle_client.rewards(frames(1), instruction="dig a hole")
    assert not_object.value.status == 422 and not_object.value.code == "not_object_centric"
    with pytest.raises(BadRequestError, match="kernel"):
        handle_client.rewards(frames(1), target="cow", kernel="no-such-kernel")
    handle = handle_client.handle  # the deployment answers refusals, it does not raise them
    too_many = handle.rewards.remote(frames(MAX_FRAMES + 1), {"target": "cow"}).result(timeout_s=30)
    assert too_many["status"] == 413 and too_many["error"]["code"] == "payload_too_large"
    no_task = handle.rewards.remote(frames(1), {}).result(timeout_s=30)
    assert no_task["status"] == 422 and no_task["error"]["code"] == "invalid_input"
    floats = handle.rewards.remote(frames(1).astype(np.float32), {"target": "cow"})
    refused = floats.result(timeout_s=30)
    assert refused["status"] == 422 and "uint8" in refused["error"]["message"]
    with pytest.raises(BadRequestError):
        handle_client.mineclip_rewards(np.zeros((1, 4, 7), np.float32), "hunt a cow")


def test_ray_client_drives_the_gym_wrapper(handle_client: RayRewardClient, http: RewardClient):
    from reward_client.gym import FocalRewardWrapper
    from tests.e2e.replay import ReplayEnv

    env = FocalRewardWrapper(ReplayEnv(tuple(frames(6, seed=5)), 6), handle_client, target="pig")
    try:
        assert env.observation_space["confidence_map"].shape == (10, 16)
        obs, _ = env.reset(seed=0)
        for _ in range(3):
            obs, _, _, _, info = env.step(0)
            expected = http.rewards(obs["observation"], target="pig")
            assert info["focal_reward"] == pytest.approx(float(expected.rewards[0]), abs=1e-6)
            np.testing.assert_allclose(obs["confidence_map"], expected.maps[0], atol=1e-6)
    finally:
        env.close()


def replica_actors() -> list[str]:
    names = ray.util.list_named_actors(all_namespaces=True)
    return sorted(
        actor["name"]
        for actor in names
        if actor["namespace"] == "serve" and f"SERVE_REPLICA::{APP_NAME}#" in actor["name"]
    )


def test_ray_killed_replica_costs_no_failed_call_and_is_replaced(
    handle_client: RayRewardClient,
) -> None:
    before = replica_actors()
    assert len(before) == 2, before
    batch = frames(2, seed=4)
    expected = handle_client.rewards(batch, target="cow").rewards
    results: list[np.ndarray] = []
    errors: list[BaseException] = []
    stop = threading.Event()

    def rollouts() -> None:
        while not stop.is_set():
            try:
                results.append(handle_client.rewards(batch, target="cow").rewards)
            except BaseException as exc:  # every failure is the test's failure
                errors.append(exc)

    workers = [threading.Thread(target=rollouts) for _ in range(4)]
    for worker in workers:
        worker.start()
    try:
        while len(results) < 10 and not errors:
            time.sleep(0.05)
        ray.kill(ray.get_actor(before[0], namespace="serve"), no_restart=True)
        calls_at_kill = len(results)
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not errors:
            replicas = replica_actors()
            if (
                before[0] not in replicas
                and len(replicas) == 2
                and len(results) > calls_at_kill + 20
            ):
                break
            time.sleep(0.2)
    finally:
        stop.set()
        for worker in workers:
            worker.join(timeout=60)
    assert not errors, errors[:3]
    after = replica_actors()
    assert before[0] not in after and len(after) == 2, (before, after)
    assert len(results) > calls_at_kill + 20
    for rewards in results:
        np.testing.assert_array_equal(rewards, expected)
