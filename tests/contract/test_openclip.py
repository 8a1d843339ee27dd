"""The core of the v1 contract against a real server on the OpenCLIP backend (issue 17).

``reward-service serve --backend openclip:<tiny arch> --input-size 240x320``: a two-layer ViT/16
built by open_clip, on the grid 240×320 frames give (15×20, not MineCLIP's 10×16). A small core
set of the contract, reusing the contract suite's helpers and error cases: both encodings, the
maps and embeddings equal to the in-process engine on the same weights, ``/v1/model``'s backend
fields, and one error case of each class. Fidelity to the reference is the goldens'
(``tests/golden/test_golden_openclip.py``).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2
import gymnasium as gym
import msgpack
import numpy as np
import pytest
from gymnasium import spaces

from reward_client import RewardClient
from reward_client.gym import FocalRewardWrapper
from reward_service.backends.openclip import TINY_ARCH, OpenCLIPBackend, load_openclip
from reward_service.engine import RewardEngine
from reward_service.targets import TargetResolver
from reward_service.testing import ServerProcess

from .conftest import READY_TIMEOUT_S, ServerApi
from .helpers import (
    ATOL,
    assert_error,
    assert_same,
    assert_synthetic,
    block_array,
    frames,
    msgpack_post,
    png_frame,
    raw_block,
    raw_frame,
    rewards_json,
    rewards_msgpack,
)
from .test_rewards_errors import REWARDS_ERRORS

pytestmark = pytest.mark.slow

INPUT_SIZE = (240, 320)
GRID = (15, 20)  # input size / patch size 16
EMBED_DIM = 64  # the tiny arch's joint space
ERROR_CASES = (  # one of each class the contract names, in both encodings
    "undecodable_png",
    "raw_bytes_shape_mismatch_msgpack_block",
    "instruction_and_target",
    "unknown_kernel",
    "not_object_centric_msgpack",
    "huge_raw_shape",
    "text_content_type",
    "invalid_msgpack",
)


@pytest.fixture(scope="module")
def openclip_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("openclip-contract")


@pytest.fixture(scope="module")
def openclip_engine(openclip_cache: Path) -> RewardEngine:
    """The in-process oracle on the server's weights; warming it fills the disk text cache the
    server then warms up from."""
    backend = OpenCLIPBackend(load_openclip(TINY_ARCH, "synthetic:0"), input_size=INPUT_SIZE)
    engine = RewardEngine(
        backend, cache_dir=openclip_cache / "text", resolver=TargetResolver(domain="general")
    )
    engine.warm_up()
    return engine


@pytest.fixture(scope="module")
def openclip_api(openclip_engine: RewardEngine, openclip_cache: Path) -> Iterator[ServerApi]:
    args = ("--backend", f"openclip:{TINY_ARCH}", "--input-size", "240x320")
    server = ServerProcess(openclip_cache, args=args, preset="attn")
    server.start(timeout_s=READY_TIMEOUT_S)
    api = ServerApi(server.url)
    try:
        yield api
    finally:
        api.close()
        server.stop()


@pytest.fixture(scope="module")
def batch() -> list[np.ndarray]:
    """Real frames at the backend's input size (no resize on either side of the comparison)."""
    return [cv2.resize(f, INPUT_SIZE[::-1], interpolation=cv2.INTER_AREA) for f in frames(3)]


def test_openclip_model_reports_the_backend(
    openclip_api: ServerApi, openclip_engine: RewardEngine
) -> None:
    body = openclip_api.get("/v1/model").json()
    assert (body["backend"], body["architecture"]) == ("openclip", TINY_ARCH)
    assert body["name"] == f"openclip:{TINY_ARCH}" == openclip_engine.info.name
    assert (body["grid"], body["input_size"]) == (list(GRID), list(INPUT_SIZE))
    assert (body["templates"], body["embed_dim"]) == (80, EMBED_DIM)
    assert body["synthetic"] is True and "synthetic" in body["warning"].lower()
    assert body["fingerprint"] == openclip_engine.info.fingerprint == "synthetic:0"


@pytest.mark.parametrize("encoding", ["png", "raw"])
def test_openclip_json_rewards_match_the_engine(
    openclip_api: ServerApi, openclip_engine: RewardEngine, batch, encoding: str
) -> None:
    encode = png_frame if encoding == "png" else raw_frame
    response = openclip_api.post(
        "/v1/rewards",
        json={"frames": [encode(f) for f in batch], "instruction": "pick up the blue ball"},
    )
    got = rewards_json(response)
    assert_synthetic(response, got["body"])
    assert got["maps"].shape == (3, *GRID)
    assert_same(got, openclip_engine.rewards(batch, instructions="pick up the blue ball"))
    assert got["targets"] == ["blue ball"] * 3


def test_openclip_msgpack_rewards_and_embeddings_match_the_engine(
    openclip_api: ServerApi, openclip_engine: RewardEngine, batch
) -> None:
    options = {"kernel": "gaussian_thin", "argmax_mask": True, "return_embeddings": True}
    payload = {"frames": raw_block(batch), "targets": ["monster", "door", "monster"]}
    got = rewards_msgpack(
        openclip_api.post("/v1/rewards", **msgpack_post({**payload, "options": options}))
    )
    expected = openclip_engine.rewards(
        batch, targets=payload["targets"], kernel="gaussian_thin", argmax_mask=True,
        return_embeddings=True,
    )  # fmt: skip
    assert got["maps"].shape == (3, *GRID) and got["embeddings"].shape == (3, EMBED_DIM)
    assert_same(got, expected)
    np.testing.assert_allclose(got["embeddings"], expected.embeddings, atol=ATOL, rtol=0)
    reply = openclip_api.post("/v1/embeddings", **msgpack_post({"frames": raw_block(batch)}))
    cls = block_array(msgpack.unpackb(reply.content)["embeddings"])
    np.testing.assert_allclose(cls, expected.embeddings, atol=ATOL, rtol=0)


@pytest.mark.parametrize("name", ERROR_CASES)
def test_openclip_bad_input_is_the_same_envelope(openclip_api: ServerApi, name: str) -> None:
    request, status, code, needles = REWARDS_ERRORS[name]
    assert_error(openclip_api.post("/v1/rewards", **request), status, code, *needles)


class ScreenEnv(gym.Env):
    """A first-person env stand-in: every observation is one of the real frames at 240×320."""

    metadata = {"render_modes": []}  # noqa: RUF012 (gymnasium's convention)

    def __init__(self, screens: list[np.ndarray]) -> None:
        self.screens, self.t = screens, 0
        self.observation_space = spaces.Box(0, 255, (*INPUT_SIZE, 3), np.uint8)
        self.action_space = spaces.Discrete(2)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.t = 0
        return self.screens[0], {}

    def step(self, action):
        self.t += 1
        return self.screens[self.t % len(self.screens)], 0.0, False, False, {}


def test_openclip_client_and_wrapper_take_the_backend_and_grid_from_the_server(
    openclip_api: ServerApi, openclip_engine: RewardEngine, batch
) -> None:
    """The client reports the backend; a wrapper's map space is the server's 15×20, and one
    built with an explicit grid that disagrees fails on the first answer, naming both."""
    with RewardClient(openclip_api.base_url) as client:
        info = client.server_info()
        assert (info.backend, info.architecture) == ("openclip", TINY_ARCH)
        assert (info.grid, info.input_size, info.embed_dim) == (GRID, INPUT_SIZE, EMBED_DIM)
        wrapped = FocalRewardWrapper(
            ScreenEnv(batch), client, target="door", add_map_to_obs=True, close_client=False
        )
        assert wrapped.observation_space["confidence_map"].shape == GRID
        obs, _ = wrapped.reset(seed=0)
        expected = openclip_engine.rewards(np.stack(batch[:1]), targets="door")
        np.testing.assert_allclose(obs["confidence_map"], expected.maps[0], rtol=0, atol=ATOL)
        wrong = FocalRewardWrapper(
            ScreenEnv(batch), client, target="door", grid=(10, 16), close_client=False
        )
        with pytest.raises(ValueError, match=r"maps are 15x20 but this wrapper was given grid"):
            wrong.reset(seed=0)
