"""Focal kernels and rewards, vocabulary scoring with denoising, and the video reward.

Pure functions on small hand-made arrays (reference README §5.7–5.9); the full-size numerical
comparison with COPL lives in ``tests/golden``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from reward_service.errors import UnknownOptionError
from reward_service.rewards.confidence import score_vocabulary
from reward_service.rewards.focal import KERNELS, focal_kernel, focal_rewards
from reward_service.rewards.video import video_reward

GRID = (10, 16)
CENTRE = (slice(4, 6), slice(7, 9))  # the 2×2 cells around the centre of a 10×16 grid


@pytest.fixture
def small_kernel() -> np.ndarray:
    return np.array([[1.0, 0.5], [0.25, 0.0]])


# ------------------------------------------------------------------------------ focal_kernel


@pytest.mark.parametrize("name", KERNELS)
def test_focal_kernel_shape_and_dtype(name):
    kernel = focal_kernel(name)
    assert kernel.shape == GRID
    assert kernel.dtype == np.float64
    assert focal_kernel(name, (4, 6)).shape == (4, 6)


@pytest.mark.parametrize("name", ["gaussian", "gaussian_thin"])
def test_focal_kernel_gaussian_max_one_at_centre_cells(name):
    kernel = focal_kernel(name)
    np.testing.assert_allclose(kernel[CENTRE], 1.0, rtol=0, atol=1e-12)
    assert kernel.max() == pytest.approx(1.0, abs=1e-12)
    outside = np.ones(GRID, dtype=bool)
    outside[CENTRE] = False
    assert kernel[outside].max() < 1.0
    assert kernel.min() > 0.0


def test_focal_kernel_gaussian_corner_value():
    # exp(-((7.5²)/(2·(16/3)²) + (4.5²)/(2·(10/3)²))) / exp(-((0.5²)/(2·(16/3)²) + ...))
    def raw(x: float, y: float) -> float:
        return math.exp(-((x - 8) ** 2 / (2 * (16 / 3) ** 2) + (y - 5) ** 2 / (2 * (10 / 3) ** 2)))

    expected = raw(0.5, 0.5) / raw(7.5, 4.5)
    assert focal_kernel("gaussian")[0, 0] == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("name", KERNELS)
def test_focal_kernel_symmetric(name):
    kernel = focal_kernel(name)
    np.testing.assert_allclose(kernel, kernel[::-1, :], rtol=0, atol=1e-12)
    np.testing.assert_allclose(kernel, kernel[:, ::-1], rtol=0, atol=1e-12)


def test_focal_kernel_thin_narrower_than_gaussian():
    wide, thin = focal_kernel("gaussian"), focal_kernel("gaussian_thin")
    outside = np.ones(GRID, dtype=bool)
    outside[CENTRE] = False
    assert np.all(thin[outside] < wide[outside])
    assert thin.sum() < wide.sum()


def test_focal_kernel_linear_max_not_normalised():
    kernel = focal_kernel("linear")
    expected_max = 1.0 - math.sqrt((0.5 / 16) ** 2 + (0.5 / 10) ** 2)
    assert kernel.max() == pytest.approx(expected_max, abs=1e-12)
    assert kernel.max() == pytest.approx(0.941, abs=5e-4)
    assert kernel.max() < 1.0
    np.testing.assert_allclose(kernel[CENTRE], expected_max, rtol=0, atol=1e-12)
    corner = 1.0 - math.sqrt((0.5 / 16 - 0.5) ** 2 + (0.5 / 10 - 0.5) ** 2)
    assert kernel[0, 0] == pytest.approx(corner, abs=1e-12)


def test_focal_kernel_none_is_ones():
    np.testing.assert_array_equal(focal_kernel("none"), np.ones(GRID))


def test_focal_kernel_unknown_name_raises_with_allowed_list():
    with pytest.raises(UnknownOptionError) as info:
        focal_kernel("box")
    error = info.value
    assert error.code == "unknown_option"
    assert "box" in error.message
    assert error.details["option"] == "kernel"
    assert error.details["value"] == "box"
    assert error.details["allowed"] == ["gaussian", "gaussian_thin", "linear", "none"]


# ----------------------------------------------------------------------------- focal_rewards


def test_focal_rewards_hand_computed(small_kernel):
    maps = np.array(
        [
            [[0.4, 0.2], [0.8, 1.0]],
            [[1.0, 1.0], [1.0, 1.0]],
            [[0.0, 0.0], [0.0, 0.0]],
        ],
        dtype=np.float32,
    )
    rewards = focal_rewards(maps, small_kernel)
    # (0.4·1 + 0.2·0.5 + 0.8·0.25 + 1.0·0) / 4 = 0.175; all ones → mean of the kernel 0.4375
    expected = np.array([0.175, 0.4375, 0.0], dtype=np.float32)
    np.testing.assert_allclose(rewards, expected, rtol=0, atol=1e-7)


def test_focal_rewards_none_kernel_is_plain_mean():
    maps = np.random.default_rng(0).random((3, *GRID)).astype(np.float32)
    rewards = focal_rewards(maps, focal_kernel("none"))
    np.testing.assert_allclose(rewards, maps.astype(np.float64).mean(axis=(1, 2)), atol=1e-7)


def test_focal_rewards_output_float32_shape_n(small_kernel):
    rewards = focal_rewards(np.full((5, 2, 2), 0.5), small_kernel)
    assert rewards.dtype == np.float32
    assert rewards.shape == (5,)


def test_focal_rewards_argmax_mask_zeroes_non_target_patches(small_kernel):
    maps = np.array([[[0.4, 0.2], [0.8, 1.0]]], dtype=np.float32)
    masks = np.array([[[True, False], [False, True]]])
    rewards = focal_rewards(maps, small_kernel, argmax_masks=masks)
    # only (0,0) and (1,1) count: (0.4·1 + 1.0·0) / 4
    assert rewards[0] == pytest.approx(0.1, abs=1e-7)
    all_false = focal_rewards(maps, small_kernel, argmax_masks=np.zeros_like(masks))
    assert all_false[0] == 0.0
    all_true = focal_rewards(maps, small_kernel, argmax_masks=np.ones_like(masks))
    assert all_true[0] == focal_rewards(maps, small_kernel)[0]


def test_focal_rewards_binarize_above_below_equal(small_kernel):
    # b = 0.25 is exact in binary floating point, so "equal" really is equal
    maps = np.array([[[0.3, 0.25], [0.1, 0.9]]], dtype=np.float32)
    rewards = focal_rewards(maps, small_kernel, binarize=0.25)
    # 0.3 → 1, 0.25 stays 0.25, 0.1 → 0, 0.9 → 1: (1·1 + 0.25·0.5 + 0·0.25 + 1·0) / 4
    assert rewards[0] == pytest.approx(1.125 / 4, abs=1e-7)


def test_focal_rewards_binarize_after_argmax_mask(small_kernel):
    maps = np.array([[[0.9, 0.9], [0.9, 0.9]]], dtype=np.float32)
    masks = np.array([[[False, True], [True, True]]])
    rewards = focal_rewards(maps, small_kernel, argmax_masks=masks, binarize=0.2)
    # masked cell becomes 0 (< b → 0), the others 1: (0 + 0.5 + 0.25 + 0) / 4
    assert rewards[0] == pytest.approx(0.1875, abs=1e-7)


@pytest.mark.parametrize("disabled", [None, 0, 0.0])
def test_focal_rewards_binarize_none_or_zero_disables(small_kernel, disabled):
    maps = np.array([[[0.01, 0.02], [0.03, 0.04]]], dtype=np.float32)
    assert focal_rewards(maps, small_kernel, binarize=disabled)[0] == pytest.approx(
        focal_rewards(maps, small_kernel)[0], abs=0
    )
    assert focal_rewards(maps, small_kernel, binarize=disabled)[0] == pytest.approx(
        (0.01 + 0.01 + 0.0075) / 4, abs=1e-8
    )


def test_focal_rewards_input_not_modified(small_kernel):
    maps = np.array([[[0.3, 0.25], [0.1, 0.9]]], dtype=np.float32)
    masks = np.array([[[True, False], [True, True]]])
    maps_before, masks_before = maps.copy(), masks.copy()
    kernel_before = small_kernel.copy()
    focal_rewards(maps, small_kernel, argmax_masks=masks, binarize=0.2)
    np.testing.assert_array_equal(maps, maps_before)
    np.testing.assert_array_equal(masks, masks_before)
    np.testing.assert_array_equal(small_kernel, kernel_before)


def test_focal_rewards_float64_accumulation():
    # values whose float32 sum would drift; the result is the float64 mean cast once
    maps = np.full((1, *GRID), 1 / 3, dtype=np.float32)
    kernel = focal_kernel("gaussian")
    expected = np.float32((np.float64(np.float32(1 / 3)) * kernel).mean())
    assert focal_rewards(maps, kernel)[0] == expected


# -------------------------------------------------------------------------- score_vocabulary


def _unit(index: int, dim: int = 4) -> torch.Tensor:
    vector = torch.zeros(dim)
    vector[index] = 1.0
    return vector


@pytest.fixture
def vocab_features() -> torch.Tensor:
    return torch.stack([_unit(0), _unit(1), _unit(2)])  # V = 3 orthogonal words


def test_score_vocabulary_probs_sum_to_one_and_shapes():
    generator = torch.Generator().manual_seed(0)
    patches = torch.nn.functional.normalize(torch.randn(2, 10, 16, 8, generator=generator), dim=-1)
    vocab = torch.nn.functional.normalize(torch.randn(5, 8, generator=generator), dim=-1)
    scores = score_vocabulary(patches, vocab, 100.0)
    assert scores.logits.shape == scores.probs.shape == (2, 10, 16, 5)
    torch.testing.assert_close(scores.probs.sum(-1), torch.ones(2, 10, 16), rtol=0, atol=1e-6)
    torch.testing.assert_close(scores.logits, patches @ vocab.T, rtol=0, atol=1e-6)
    expected = torch.softmax(100.0 * (patches @ vocab.T), dim=-1)
    torch.testing.assert_close(scores.probs, expected, rtol=0, atol=1e-6)
    assert scores.suppressed.shape == (2, 5)
    assert not scores.suppressed.any()


def test_score_vocabulary_denoise_suppresses_unlikely_words_to_exact_zero(vocab_features):
    # every patch of image 0 is word 0; image 1 is half word 1, half word 2
    image0 = _unit(0).expand(1, 2, 2, 4)
    image1 = torch.stack([_unit(1), _unit(1), _unit(2), _unit(2)]).reshape(1, 2, 2, 4)
    patches = torch.cat([image0, image1])
    scores = score_vocabulary(patches, vocab_features, 100.0, denoise=0.5)
    assert scores.suppressed.shape == (2, 3)
    assert scores.suppressed.tolist() == [[False, True, True], [True, False, False]]
    assert torch.all(scores.probs[0, ..., 1:] == 0.0)
    assert torch.all(scores.probs[1, ..., 0] == 0.0)
    assert torch.all(scores.probs[0, ..., 0] == 1.0)
    torch.testing.assert_close(scores.probs.sum(-1), torch.ones(2, 2, 2), rtol=0, atol=1e-6)
    assert torch.all(scores.logits[0, ..., 1:] == -50.0)


def test_score_vocabulary_denoise_keeps_a_word_likely_in_one_patch_only(vocab_features):
    """The threshold is on a word's *maximum* over the image's patches: word 1 fills one patch
    of four (p ≈ 1 there, mean ≈ 0.25 < 0.5), so it stays; word 2 is nowhere and goes."""
    patches = torch.stack([_unit(1), _unit(0), _unit(0), _unit(0)]).reshape(1, 2, 2, 4)
    scores = score_vocabulary(patches, vocab_features, 100.0, denoise=0.5)
    assert scores.suppressed.tolist() == [[False, False, True]]
    assert scores.probs[0, 0, 0, 1] > 0.99 and torch.all(scores.probs[..., 2] == 0.0)


def test_score_vocabulary_denoise_all_suppressed_gives_uniform(vocab_features):
    # a patch orthogonal to every word: all logits 0 → p = 1/3 < 0.5 → all suppressed
    patches = _unit(3).expand(1, 2, 2, 4)
    scores = score_vocabulary(patches, vocab_features, 100.0, denoise=0.5)
    assert scores.suppressed.all()
    torch.testing.assert_close(scores.probs, torch.full((1, 2, 2, 3), 1 / 3), rtol=0, atol=1e-7)


@pytest.mark.parametrize("disabled", [None, 0.0])
def test_score_vocabulary_denoise_disabled(vocab_features, disabled):
    patches = _unit(3).expand(1, 2, 2, 4)
    scores = score_vocabulary(patches, vocab_features, 100.0, denoise=disabled)
    assert not scores.suppressed.any()
    torch.testing.assert_close(scores.logits, torch.zeros(1, 2, 2, 3))


def test_score_vocabulary_denoise_is_per_image(vocab_features):
    # word 1 is likely in image 1 only: suppressed in image 0, kept in image 1
    patches = torch.stack([_unit(0).expand(2, 2, 4), _unit(1).expand(2, 2, 4)])
    scores = score_vocabulary(patches, vocab_features, 100.0, denoise=0.9)
    assert scores.suppressed[:, 1].tolist() == [True, False]
    assert scores.suppressed[:, 0].tolist() == [False, True]


# ------------------------------------------------------------------------------ video_reward


def test_video_reward_prompt_beats_chance():
    logits = torch.tensor([[2.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [-3.0, 1.0, 0.0, 0.0]])
    rewards = video_reward(logits)
    p0 = math.exp(2.0) / (math.exp(2.0) + 3.0)
    assert rewards.shape == (3,)
    assert rewards.dtype == torch.float32
    assert rewards[0].item() == pytest.approx(p0 - 0.25, abs=1e-6)
    assert rewards[1].item() == pytest.approx(0.0, abs=1e-7)  # exactly chance
    assert rewards[2].item() == 0.0  # below chance → clipped


def test_video_reward_matches_formula_for_32_prompts():
    logits = torch.randn(6, 32, generator=torch.Generator().manual_seed(1)) * 3
    probs = torch.softmax(logits.double(), dim=-1)
    expected = (probs[:, 0] - 1 / 32).clamp(min=0).float()
    torch.testing.assert_close(video_reward(logits), expected, rtol=0, atol=1e-6)
    assert torch.all(video_reward(logits) >= 0)
    assert torch.all(video_reward(logits) <= 1 - 1 / 32)


@pytest.mark.parametrize("prompts", [2, 5, 100])
def test_video_reward_other_prompt_counts(prompts):
    logits = torch.zeros(1, prompts)
    logits[0, 0] = 50.0  # the prompt takes all the probability
    assert video_reward(logits)[0].item() == pytest.approx(1 - 1 / prompts, abs=1e-6)


def test_video_reward_half_precision_logits_computed_in_float32():
    logits = torch.tensor([[4.0, 0.0, 0.0]], dtype=torch.bfloat16)
    reward = video_reward(logits)
    assert reward.dtype == torch.float32
    p0 = math.exp(4.0) / (math.exp(4.0) + 2.0)
    assert reward[0].item() == pytest.approx(p0 - 1 / 3, abs=1e-6)
