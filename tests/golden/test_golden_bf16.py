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
