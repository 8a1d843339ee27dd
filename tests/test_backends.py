"""The backend protocol: the engine runs on any object with its members, and MineCLIP is one.

The backend here is a plain class written in the test (the protocol's point: a new model is a
small class), not a stand-in for MineCLIP: its outputs are chosen so every expected number can
be worked out by hand.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Sequence

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from reward_service.backends import (
    BackendInfo,
    FrameFeatures,
    VideoRewardBackend,
    VisionLanguageBackend,
)
from reward_service.backends.mineclip import MineCLIPBackend
from reward_service.config import Settings
from reward_service.engine import RewardEngine
from reward_service.errors import UnknownOptionError
from reward_service.models.checkpoint import load_model
from reward_service.models.config import TINY
from reward_service.options import RewardOptions
from reward_service.rewards.focal import focal_kernel
from reward_service.serving.service import RewardService

WORDS = ("sky", "grass", "cow")


class ColourBackend:
    """A 2×3-patch backend on 8×12 frames: a patch's feature is one-hot of its dominant colour
    channel (R → "cow", G → "grass", B → "sky"), a word's embedding the one-hot of its channel."""

    grid = (2, 3)
    embed_dim = 3
    input_size = (8, 12)
    logit_scale = 100.0
    prompt_templates = ("{}", "a {}")
    default_vocabulary = WORDS
    max_batch_frames = 32
    info = BackendInfo("colour", "test:colour", "synthetic", "test", "cpu", "float32")

    def __init__(self) -> None:
        self.frame_calls: list[int] = []

    def encode_frames(self, frames: torch.Tensor) -> FrameFeatures:
        assert frames.dtype == torch.uint8 and tuple(frames.shape[1:]) == (8, 12, 3)
        self.frame_calls.append(frames.shape[0])
        patches = frames.float().reshape(-1, 2, 4, 3, 4, 3).mean(dim=(2, 4))  # [n, 2, 3, 3]
        onehot = F.one_hot(patches.argmax(dim=-1), 3).float()
        return FrameFeatures(onehot, frames.float().mean(dim=(1, 2)))

    def encode_texts(self, texts: Sequence[str]) -> torch.Tensor:
        channel = {"cow": 0, "grass": 1, "sky": 2}
        return torch.stack(
            [F.one_hot(torch.tensor(channel[t.split()[-1]]), 3) for t in texts]
        ).float()


def colour_frames() -> np.ndarray:
    """Frame 0 all red (cow everywhere); frame 1 red left column only, rest blue (sky)."""
    frames = np.zeros((2, 8, 12, 3), dtype=np.uint8)
    frames[0, ..., 0] = 255
    frames[1, ..., 2] = 255
    frames[1, :, :4] = (255, 0, 0)
    return frames


@pytest.fixture
def engine() -> RewardEngine:
    return RewardEngine(ColourBackend())


def test_backends_plain_class_satisfies_the_protocol() -> None:
    backend = ColourBackend()
    assert isinstance(backend, VisionLanguageBackend)
    assert not isinstance(backend, VideoRewardBackend)


def test_backends_engine_scores_with_any_backend(engine: RewardEngine) -> None:
    result = engine.rewards(colour_frames(), targets="cow")
    assert result.maps.shape == (2, 2, 3)
    assert result.synthetic and result.targets == ["cow", "cow"]
    # One-hot cosines ×100 through the softmax: the winning word gets 1/(1 + 2e-100) ≈ 1.
    expected = np.zeros((2, 2, 3), dtype=np.float32)
    expected[0] = 1.0
    expected[1, :, 0] = 1.0
    np.testing.assert_allclose(result.maps, expected, atol=1e-6)
    kernel = focal_kernel("gaussian", (2, 3))
    np.testing.assert_allclose(result.rewards, (expected * kernel).mean(axis=(1, 2)), rtol=1e-6)
    info = engine.info
    assert (info.name, info.grid, info.embed_dim, info.vocabulary_size, info.templates) == (
        "colour",
        (2, 3),
        3,
        3,
        2,
    )


def test_backends_engine_resizes_to_the_backends_input_size(engine: RewardEngine) -> None:
    big = np.repeat(np.repeat(colour_frames(), 4, axis=1), 4, axis=2)  # [2, 32, 48, 3]
    assert engine.fit_frame(big[0]).shape == (8, 12, 3)
    np.testing.assert_allclose(
        engine.rewards(big, targets="cow").maps, engine.rewards(colour_frames(), targets="cow").maps
    )


def test_backends_engine_chunks_calls_and_uses_the_backends_vocabulary() -> None:
    backend = ColourBackend()
    backend.max_batch_frames = 1  # the backend's own maximum: the engine keeps to it
    engine = RewardEngine(backend)
    engine.rewards(colour_frames(), targets="sky")
    assert backend.frame_calls == [1, 1]
    assert engine.text.vocabulary_words(["tree"], RewardOptions()) == [*WORDS, "tree"]


def test_backends_maximum_bounds_the_services_batches(caplog: pytest.LogCaptureFixture) -> None:
    """``batching.max_batch_frames`` above the backend's ``max_batch_frames`` is reported in
    one line when the service starts, and no model batch gathers more than the backend takes."""
    backend = ColourBackend()
    backend.max_batch_frames = 2
    frame = colour_frames()[:1]

    async def scenario() -> tuple[RewardService, list[float]]:
        service = RewardService(RewardEngine(backend), Settings(batching={"max_batch_frames": 8}))
        await service.start(warm_up=False)
        try:
            outcomes = await asyncio.gather(*(service.embeddings(frame) for _ in range(6)))
        finally:
            await service.stop()
        return service, [outcome.timings_ms["batch_frames"] for outcome in outcomes]

    with caplog.at_level(logging.WARNING, logger="reward_service.serving.service"):
        service, batch_frames = asyncio.run(scenario())
    assert service.batcher.max_batch_size == 2
    assert max(batch_frames) <= 2 and backend.frame_calls and max(backend.frame_calls) <= 2
    (line,) = [r.getMessage() for r in caplog.records if "max_batch_frames" in r.getMessage()]
    assert "max_batch_frames=8" in line and "colour" in line and "at most 2 frames" in line
    caplog.clear()
    within = RewardService(RewardEngine(backend), Settings(batching={"max_batch_frames": 1}))
    assert within.batcher.max_batch_size == 1 and not caplog.records  # no report: it fits
    within.executor.shutdown()


def test_backends_without_video_reward_refuse_it(engine: RewardEngine) -> None:
    with pytest.raises(UnknownOptionError, match="no video reward"):
        engine.mineclip_rewards(np.zeros((1, 2, 3), dtype=np.float32), "hunt a cow")


def test_backends_mineclip_backend_members() -> None:
    backend = MineCLIPBackend(
        load_model("synthetic:0", config=TINY), torch.device("cpu"), "float32"
    )
    assert isinstance(backend, VideoRewardBackend)
    assert (backend.grid, backend.input_size, backend.embed_dim) == ((10, 16), (160, 256), 32)
    assert len(backend.default_vocabulary) == 66 and len(backend.negative_prompts) == 31
    features = backend.encode_frames(torch.zeros(2, 160, 256, 3, dtype=torch.uint8))
    assert features.patch_features.shape == (2, 10, 16, 32)
    assert features.patch_features.dtype == torch.float32
    norms = features.patch_features.norm(dim=-1)
    torch.testing.assert_close(norms, torch.ones_like(norms))
    texts = backend.encode_texts(["a cow", "a pig"])
    assert texts.shape == (2, 32) and texts.device.type == "cpu"
    assert backend.video_logits(features.cls_embeddings[None], texts).shape == (1, 2)


class BatchSensitiveBackend(ColourBackend):
    """Like a reduced-precision encoder whose kernels depend on the row count: the CLS
    embedding gets a tiny offset that grows with the number of frames in the call."""

    def encode_frames(self, frames: torch.Tensor) -> FrameFeatures:
        features = super().encode_frames(frames)
        return FrameFeatures(features.patch_features, features.cls_embeddings + 1e-3 * len(frames))


def test_backends_batch_invariant_engine_gives_each_frame_its_lone_result() -> None:
    frames = colour_frames()
    default = RewardEngine(BatchSensitiveBackend())
    invariant = RewardEngine(BatchSensitiveBackend(), batch_invariant=True)
    for engine, exact in ((default, False), (invariant, True)):
        batch = engine.encode_frames(frames).cls_embeddings
        alone = torch.cat(
            [engine.encode_frames(frames[i : i + 1]).cls_embeddings for i in range(2)]
        )
        assert torch.equal(batch, alone) is exact
