"""The RewardEngine reproduces COPL's own dense path (goldens from COPL's code, seed 0).

Vocabulary = the 66 COPL keywords + ``mooshroom`` (V = 67), as in the goldens: passing
``extra_words=["mooshroom"]`` gives every target that exact vocabulary.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from reward_service.engine import RewardOptions
from reward_service.rewards.confidence import score_vocabulary
from reward_service.rewards.focal import focal_kernel
from reward_service.text.vocabulary import default_vocabulary, negative_prompts

pytestmark = pytest.mark.slow

EXTRA = ("mooshroom",)


def max_abs(actual, expected) -> float:
    actual = actual.numpy() if isinstance(actual, torch.Tensor) else np.asarray(actual)
    assert actual.shape == expected.shape, (actual.shape, expected.shape)
    return float(np.abs(actual.astype(np.float64) - expected.astype(np.float64)).max())


@pytest.fixture(scope="module")
def vocab(golden_meta) -> list[str]:
    words = list(golden_meta["vocab"])
    assert words == [*default_vocabulary(), *EXTRA]
    return words


@pytest.fixture(scope="module")
def features(full_engine, golden):
    return full_engine.encode_frames(golden["frames_uint8"].transpose(0, 2, 3, 1))


@pytest.fixture(scope="module")
def scores(full_engine, features, vocab):
    return score_vocabulary(
        features.patch_features,
        full_engine.text.vocabulary_features(vocab),
        full_engine.backend.logit_scale,
    )


def test_golden_vocabulary_ensemble_features(full_engine, golden, vocab):
    assert (
        max_abs(full_engine.text.vocabulary_features(vocab), golden["vocab_text_features"]) <= 1e-6
    )


def test_golden_engine_patch_features_and_cls(features, golden):
    assert max_abs(features.patch_features, golden["patch_features"]) <= 2e-6
    assert max_abs(features.cls_embeddings, golden["image_embeddings"]) <= 1e-5


def test_golden_patch_logits_probs_labels(scores, golden):
    assert max_abs(scores.logits, golden["patch_logits"]) <= 2e-6
    assert max_abs(scores.probs, golden["patch_probs"]) <= 2e-5
    top2 = scores.logits.topk(2, dim=-1).values
    assert max_abs(top2[..., 0] - top2[..., 1], golden["patch_top1_top2_gap"]) <= 2e-6
    decisive = golden["patch_top1_top2_gap"] > 1e-5  # README §7: exact only away from ties
    labels = scores.logits.argmax(-1).numpy()
    np.testing.assert_array_equal(labels[decisive], golden["patch_labels"][decisive])


def test_golden_target_maps_and_masks(full_engine, features, golden, golden_meta, vocab):
    for row, target in enumerate(golden_meta["targets"]):
        assert vocab.index(target) == golden["target_index"][row]
        result = full_engine.score(features, [target] * 5, RewardOptions(extra_words=EXTRA))
        assert max_abs(result.maps, golden["target_prob_maps"][row]) <= 2e-5
    for row, target in enumerate(golden_meta["targets"]):
        logits = score_vocabulary(
            features.patch_features, full_engine.text.vocabulary_features(vocab), 100.0
        ).logits
        word = vocab.index(target)
        assert max_abs(logits[..., word], golden["target_logit_maps"][row]) <= 2e-6
        mask = (logits.argmax(-1) == word).numpy()
        np.testing.assert_array_equal(mask, golden["target_argmax_masks"][row])


@pytest.mark.parametrize("name", ["gaussian", "gaussian_thin", "linear"])
def test_golden_kernels(golden, name):
    assert max_abs(focal_kernel(name).astype(np.float32), golden[f"kernel_{name}"]) <= 1e-7


def test_golden_every_focal_variant(full_engine, features, golden, golden_meta):
    for variant in golden_meta["focal_variants"]:
        options = RewardOptions(
            kernel=variant["ir_kernel"],
            argmax_mask=variant["ir_argmax"],
            binarize=variant["ir_binary"] or None,
            extra_words=EXTRA,
        )
        expected = golden[f"focal_reward_{variant['name']}"]  # [targets, frames]
        for row, target in enumerate(golden_meta["targets"]):
            rewards = full_engine.score(features, [target] * 5, options).rewards
            np.testing.assert_allclose(rewards, expected[row], rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("threshold,suffix", [(0.5, ""), (0.1, "_thr0.1")])
def test_golden_prompt_denoising(
    full_engine, features, scores, golden, golden_meta, vocab, threshold, suffix
):
    max_prob = scores.probs.flatten(1, 2).amax(1)
    assert max_abs(max_prob, golden["denoise_max_prob_per_class"]) <= 2e-5
    denoised = score_vocabulary(
        features.patch_features,
        full_engine.text.vocabulary_features(vocab),
        full_engine.backend.logit_scale,
        denoise=threshold,
    )
    np.testing.assert_array_equal(
        denoised.suppressed.numpy(), golden[f"denoise_ignored_classes{suffix}"]
    )
    assert max_abs(denoised.probs, golden[f"denoised_patch_probs{suffix}"]) <= 2e-5
    for row, target in enumerate(golden_meta["targets"]):
        options = RewardOptions(denoise=threshold, extra_words=EXTRA)
        maps = full_engine.score(features, [target] * 5, options).maps
        assert max_abs(maps, golden[f"denoised_target_prob_maps{suffix}"][row]) <= 2e-5


def test_golden_denoised_cow_map_is_zero(full_engine, features, golden):
    options = RewardOptions(denoise=0.5, extra_words=EXTRA)
    maps = full_engine.score(features, ["cow"] * 5, options).maps
    assert max_abs(maps, golden["denoised_prob_map_cow"]) <= 2e-5
    assert not maps.any()


@pytest.mark.parametrize("clip", [0, 1])
def test_golden_mineclip_video_reward(full_engine, golden, golden_meta, clip):
    negatives = golden_meta["negative_prompts"]
    assert list(negatives) == list(negative_prompts())
    prompt = golden_meta["clips"][clip]["prompt"]
    rewards = full_engine.mineclip_rewards(golden[f"clip{clip}_frame_features"], prompt)
    assert max_abs(rewards, golden[f"clip{clip}_reward"]) <= 1e-6


def test_golden_engine_pad_embedding(full_engine, golden):
    assert max_abs(full_engine.pad_embedding(), golden["pad_embedding"]) <= 1e-5


def test_golden_mixed_target_batch_equals_frames_alone(full_engine, golden, golden_meta):
    frames = golden["frames_uint8"].transpose(0, 2, 3, 1)
    targets = ["cow", "pig", "sheep", "mooshroom", "cow"]
    batch = full_engine.rewards(frames, targets=targets, extra_words=EXTRA, return_embeddings=True)
    for index, target in enumerate(targets):
        alone = full_engine.rewards(frames[index : index + 1], targets=target, extra_words=EXTRA)
        assert max_abs(batch.maps[index], alone.maps[0]) <= 2e-5
        np.testing.assert_allclose(batch.rewards[index], alone.rewards[0], rtol=1e-5, atol=1e-7)
    row = golden_meta["targets"].index("pig")
    np.testing.assert_allclose(
        batch.rewards[1], golden["focal_reward_gaussian_plain"][row][1], rtol=1e-5, atol=1e-7
    )
