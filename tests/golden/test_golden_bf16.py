"""Reduced precision stays within its documented bound of the float32 reference.

bfloat16 (the ``auto`` dtype on AMX CPUs) cannot meet the float32 golden tolerances; its bound,
documented in the README: every patch probability within 0.02 of the golden value, focal rewards
within 1e-3 absolute, CLS embeddings with cosine ≥ 0.999.
"""

from __future__ import annotations

import numpy as np
import pytest

from reward_service.engine import RewardEngine, RewardOptions
from reward_service.models.checkpoint import LoadedModel
from reward_service.rewards.confidence import score_vocabulary

PROBABILITY_BOUND = 0.02
REWARD_BOUND = 1e-3
EXTRA = ("mooshroom",)


@pytest.fixture(scope="module")
def bf16_engine(full_model, full_engine):
    loaded = LoadedModel(full_model, "synthetic", "synthetic:0", "synthetic:0")
    engine = RewardEngine(loaded, dtype="bfloat16")
    engine.word_features = full_engine.word_features  # text features are float32 either way
    return engine


def test_golden_bf16_probabilities_and_rewards_within_bound(bf16_engine, golden, golden_meta):
    features = bf16_engine.encode_frames(golden["frames_uint8"].transpose(0, 2, 3, 1))
    vocab = list(golden_meta["vocab"])
    probs = score_vocabulary(
        features.patch_features, bf16_engine.vocabulary_features(vocab), bf16_engine.logit_scale
    ).probs.numpy()
    assert np.abs(probs - golden["patch_probs"]).max() <= PROBABILITY_BOUND
    cls = features.cls_embeddings.numpy()
    expected = golden["image_embeddings"]
    cosine = (
        (cls * expected).sum(-1) / np.linalg.norm(cls, axis=-1) / np.linalg.norm(expected, axis=-1)
    )
    assert cosine.min() >= 0.999
    for row, target in enumerate(golden_meta["targets"]):
        result = bf16_engine.score(features, [target] * 5, RewardOptions(extra_words=EXTRA))
        assert np.abs(result.maps - golden["target_prob_maps"][row]).max() <= PROBABILITY_BOUND
        delta = np.abs(result.rewards - golden["focal_reward_gaussian_plain"][row])
        assert delta.max() <= REWARD_BOUND


def test_golden_bf16_close_to_fp32_on_all_shared_minecraft_frames(bf16_engine, full_engine):
    """The bound on every frame we ship (real MineDojo frames), for the three animal targets."""
    from tests.conftest import FRAMES_DIR, read_frame

    names = sorted(p.relative_to(FRAMES_DIR).as_posix() for p in FRAMES_DIR.rglob("*.png"))
    frames = np.stack([read_frame(name) for name in names])
    worst_probability = worst_reward = 0.0
    for target in ("cow", "pig", "sheep"):
        exact = full_engine.rewards(frames, targets=target)
        reduced = bf16_engine.rewards(frames, targets=target)
        worst_probability = max(worst_probability, float(np.abs(exact.maps - reduced.maps).max()))
        worst_reward = max(worst_reward, float(np.abs(exact.rewards - reduced.rewards).max()))
    print(
        f"\nbf16 vs fp32 on {len(names)} frames x 3 targets: max |dp| {worst_probability:.2e}, "
        f"max |dr| {worst_reward:.2e}"
    )
    assert worst_probability <= PROBABILITY_BOUND
    assert worst_reward <= REWARD_BOUND
